import math
from dataclasses import dataclass

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torch.distributions import Independent, Normal

from torchrl_bv.data import sample_windows
from torchrl_bv.data.synthetic import example_transitions
from torchrl_bv.meta import (
    SHIFTS,
    ColumnMetaObjective,
    MetaObjective,
    OpenLoopError,
    OpenLoopNLL,
    WeightedMeanWorst,
    nll_statistics,
)
from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel


@dataclass
class _Keys:
    observation: str = "observation"
    action: str = "action"
    next_observation: tuple = ("next", "observation")
    mask: str = "mask"


class LinearGaussian(nn.Module):
    """Known dynamics s' ~ N(A s + B a, sigma^2 I), implementing the world-model contract."""

    num_columns = 1

    def __init__(self, a, b, sigma):
        super().__init__()
        self.a, self.b, self.sigma = a, b, sigma
        self.tensor_keys = _Keys()

    def get_dist(self, td):
        loc = td["observation"] @ self.a.T + td["action"] @ self.b.T
        return Independent(Normal(loc, torch.full_like(loc, self.sigma)), 1)

    def agent_log_prob(self, td):
        return self.get_dist(td).log_prob(td["next", "observation"]).unsqueeze(-1)

    def agent_mask(self, td):
        return None

    def submodels(self):
        return [self]


def _linear_system():
    a = torch.tensor([[0.9, 0.1], [-0.2, 0.8]])
    b = torch.tensor([[0.5], [0.1]])
    return LinearGaussian(a, b, 0.3), a, b


def _windows(k, length, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(k, length, 2, generator=g)
    return TensorDict(
        observation=obs,
        action=torch.randn(k, length, 1, generator=g),
        next=TensorDict(observation=obs + 0.1, batch_size=[k, length]),
        batch_size=[k, length],
    )


def _gaussian_nll(target, mean, sigma=0.3):
    return float(
        0.5 * (((target - mean) / sigma) ** 2).sum() + 2 * math.log(sigma * math.sqrt(2 * math.pi))
    )


@pytest.mark.parametrize("horizon", [1, 2, 4])
def test_open_loop_nll_equals_hand_written_loop_on_known_linear_dynamics(horizon):
    model, a, b = _linear_system()
    windows = _windows(7, horizon)  # H transitions suffice
    expected = []
    for k in range(7):
        s = windows["observation"][k, 0]
        for j in range(horizon - 1):
            s = a @ s + b @ windows["action"][k, j]  # the mean prediction, fed back
        mean = a @ s + b @ windows["action"][k, horizon - 1]  # H steps ahead of s_0
        expected.append(_gaussian_nll(windows["next", "observation"][k, horizon - 1], mean))
    raw = OpenLoopNLL(horizon=horizon, shift="none", batch_size=3)(model, windows)
    assert raw == pytest.approx(sum(expected) / 7, rel=1e-6)
    shifted = OpenLoopNLL(horizon=horizon, batch_size=3)(model, windows)  # eq. 18
    assert shifted == pytest.approx(sum(expected) / 7 - min(expected), rel=1e-6)


def test_open_loop_horizon_one_is_the_one_step_nll_and_two_rolls_one_step():
    model, a, b = _linear_system()
    windows = _windows(5, 3)
    one_step = -model.agent_log_prob(windows[:, 0])  # [K, 1], the training loss's NLL
    objective = OpenLoopNLL(horizon=1, shift="none")
    torch.testing.assert_close(objective.column_nll(model, windows), one_step, rtol=0, atol=0)
    assert objective(model, windows) == float(one_step.mean())
    # H = 2: one open-loop mean step from s_0, then the NLL of the recorded s_2.
    s1 = windows["observation"][:, 0] @ a.T + windows["action"][:, 0] @ b.T
    mean = s1 @ a.T + windows["action"][:, 1] @ b.T
    target = windows["next", "observation"][:, 1]
    expected = [_gaussian_nll(target[k], mean[k]) for k in range(5)]
    nll = OpenLoopNLL(horizon=2).column_nll(model, windows)
    torch.testing.assert_close(nll[:, 0], torch.tensor(expected), rtol=1e-6, atol=1e-6)
    # The recorded s_1 is not used at H = 2 (only the open-loop prediction of it).
    changed = windows.clone()
    changed["observation"][:, 1] += 100.0
    changed["next", "observation"][:, 0] += 100.0
    torch.testing.assert_close(OpenLoopNLL(horizon=2).column_nll(model, changed), nll)


@torch.no_grad()
def test_open_loop_nll_on_a_gaussian_world_model_and_flat_data():
    data = example_transitions(num_episodes=3, episode_length=[6, 9, 12], seed=0)
    torch.manual_seed(0)
    model = GaussianWorldModel(8, 2, hidden_sizes=(16,)).fit_normalizer(data)
    objective = OpenLoopNLL(horizon=5, shift="none", num_sequences=5, seed=3)
    windows = objective.windows(data)
    assert windows is objective.windows(data)  # drawn once per data object
    torch.testing.assert_close(
        windows["observation"],
        sample_windows(data, horizon=5, num_windows=5, seed=3)["observation"],
    )
    expected = []
    for k in range(5):
        s = windows["observation"][k, 0]
        for j in range(4):
            s, _ = model.predict(s, windows["action"][k, j])
        loc, scale = model.predict(s, windows["action"][k, 4])
        target = windows["next", "observation"][k, 4]
        expected.append(-float(Normal(loc, scale).log_prob(target).sum()))
    assert objective(model, data) == pytest.approx(sum(expected) / 5, rel=1e-5)
    # More windows asked than the data holds (6 + 9 + 12 transitions, H = 5): all of them.
    assert OpenLoopNLL(horizon=5, num_sequences=10_000).windows(data).shape == (2 + 5 + 8, 5)
    # Horizon 1 over every window is the one-step NLL of the data, in both forms.
    for shift in ("none", "utopia"):
        assert OpenLoopNLL(horizon=1, shift=shift)(model, data) == pytest.approx(
            WeightedMeanWorst(0.0, shift=shift)(model, data), rel=1e-5
        )


@torch.no_grad()
def test_open_loop_nll_rolls_every_group_with_its_own_model():
    torch.manual_seed(0)
    groups = {
        "adversary": GaussianWorldModel(
            4, 5, group="adversary", n_agents=2, discrete_actions=True, hidden_sizes=(8,)
        ),
        "agent": GaussianWorldModel(
            3, 5, group="agent", n_agents=1, discrete_actions=True, hidden_sizes=(8,)
        ),
    }
    model = MultiGroupWorldModel(groups)
    k, length = 4, 3  # H = 3: two open-loop steps, then the scored third
    g = torch.Generator().manual_seed(0)

    def group(agents, dim):
        return TensorDict(
            observation=torch.randn(k, length, agents, dim, generator=g),
            action=torch.randint(5, (k, length, agents), generator=g),
            batch_size=[k, length],
        )

    windows = TensorDict(adversary=group(2, 4), agent=group(1, 3), batch_size=[k, length])
    windows["next"] = TensorDict(
        adversary=TensorDict(
            observation=torch.randn(k, length, 2, 4, generator=g), batch_size=[k, length]
        ),
        agent=TensorDict(
            observation=torch.randn(k, length, 1, 3, generator=g), batch_size=[k, length]
        ),
        batch_size=[k, length],
    )
    columns = []
    for name, sub in groups.items():
        s = windows[name, "observation"][:, 0]
        for j in range(2):
            s, _ = sub.predict(s, windows[name, "action"][:, j])
        loc, scale = sub.predict(s, windows[name, "action"][:, 2])
        columns.append(
            -Normal(loc, scale).log_prob(windows["next", name, "observation"][:, 2]).sum(-1)
        )
    nll = torch.cat(columns, -1)  # [K, 3 agents]
    expected = nll.mean(0).mean()  # per agent over windows, then agents
    raw = OpenLoopNLL(horizon=3, shift="none")
    assert raw(model, windows) == pytest.approx(float(expected), rel=1e-5)
    torch.testing.assert_close(raw.column_values(model, windows), nll.mean(0))
    # eq. 18 per agent: its own utopia point over the windows
    shifted = OpenLoopNLL(horizon=3).column_values(model, windows)
    torch.testing.assert_close(shifted, nll.mean(0) - nll.amin(0))


@torch.no_grad()
def test_weighted_mean_worst_matches_hand_computation_with_chunks_and_masks():
    torch.manual_seed(0)
    data = example_transitions(num_episodes=2, episode_length=20, seed=1)
    model = GaussianWorldModel(8, 2, hidden_sizes=(8,)).fit_normalizer(data)
    nll = -model.get_dist(data).log_prob(data["next", "observation"])
    for w in (0.0, 0.3, 1.0):
        expected = (1 - w) * nll.mean() + w * nll.max()
        score = WeightedMeanWorst(w, shift="none", batch_size=7)(model, data)
        assert score == pytest.approx(float(expected), rel=1e-5)
        shifted = WeightedMeanWorst(w, batch_size=7)(model, data)  # eq. 17: minus min NLL
        assert shifted == pytest.approx(float(expected - nll.min()), rel=1e-5)

    class Columns(nn.Module):  # two columns with a mask, to check per-column averaging
        def agent_log_prob(self, td):
            return -td["nll"]

        def agent_mask(self, td):
            return td["mask"]

    td = TensorDict(
        nll=torch.tensor([[1.0, 9.0], [3.0, 2.0], [5.0, 4.0]]),
        mask=torch.tensor([[True, False], [True, True], [True, True]]),
        batch_size=[3],
    )
    # column 0: mean 3, max 5; column 1 (9.0 masked out): mean 3, max 4
    raw = WeightedMeanWorst(0.5, shift="none", batch_size=2)
    assert raw(Columns(), td) == pytest.approx((4.0 + 3.5) / 2)
    mean, worst = nll_statistics(Columns(), td, batch_size=1)
    torch.testing.assert_close(mean, torch.tensor([3.0, 3.0]))
    torch.testing.assert_close(worst, torch.tensor([5.0, 4.0]))


def test_non_finite_nll_propagates_to_the_score():
    model, _, _ = _linear_system()
    windows = _windows(4, 2)
    windows["next", "observation"][2, 1, 0] = math.nan
    for shift in SHIFTS:
        assert math.isnan(OpenLoopNLL(horizon=2, shift=shift)(model, windows))
        assert not math.isnan(OpenLoopNLL(horizon=1, shift=shift)(model, windows))  # not scored
        flat = windows[:, 1]
        for w in (0.0, 0.5, 1.0):
            assert math.isnan(WeightedMeanWorst(w, shift=shift)(model, flat))


def test_invalid_arguments_and_inputs():
    model, _, _ = _linear_system()
    with pytest.raises(ValueError, match="w must be"):
        WeightedMeanWorst(1.5)
    with pytest.raises(ValueError, match="batch_size"):
        WeightedMeanWorst(0.5, batch_size=0)
    for bad in (-1, 0, True, 1.0):
        with pytest.raises(ValueError, match="horizon must be an int >= 1"):
            OpenLoopNLL(horizon=bad)
    for cls in (WeightedMeanWorst, OpenLoopNLL):
        for bad in ("Utopia", "min", None, 0):
            with pytest.raises(ValueError, match="shift must be one of 'utopia', 'none'"):
                cls(shift=bad)
    with pytest.raises(ValueError, match="num_sequences"):
        OpenLoopNLL(num_sequences=0)
    with pytest.raises(ValueError, match="at least horizon = 4 transitions"):
        OpenLoopNLL(horizon=4)(model, _windows(2, 3))
    with pytest.raises(ValueError, match="transitions"):
        OpenLoopNLL(horizon=1)(model, _windows(2, 3).unsqueeze(0))
    with pytest.raises(ValueError, match="empty"):
        WeightedMeanWorst(0.5)(model, _windows(2, 2)[:0, 0])
    with pytest.raises(ValueError, match="empty"):
        OpenLoopNLL(horizon=1).column_values(model, _windows(2, 2)[:0])


class _Fixed(nn.Module):
    """A "model" whose per-column NLL is the data's ``nll`` entry, with the data's mask.

    For ``OpenLoopNLL`` with ``H = 1`` (nothing rolled) the NLL of window k is its entry.
    """

    tensor_keys = _Keys()

    def submodels(self):
        return [self]

    def agent_log_prob(self, td):
        return -td["nll"]

    def agent_mask(self, td):
        return td.get("mask", None)


def _columns():
    # Two columns (agents); in column 1 the first sample (-50) is masked out.
    return TensorDict(
        nll=torch.tensor([[1.0, -50.0], [4.0, 2.0], [-2.0, 6.0], [3.0, 3.0], [5.0, 1.0]]),
        mask=torch.tensor([[True, False], [True, True], [True, True], [True, True], [True, True]]),
        observation=torch.zeros(5, 1),
        batch_size=[5],
    )


@pytest.mark.parametrize("batch_size", [1, 2, 16384])
def test_weighted_eq17_utopia_shift_against_hand_computed_values(batch_size):
    data = _columns()
    # column 0: NLL 1, 4, -2, 3, 5 -> u = -2, l = 3, 6, 0, 5, 7: mean 21/5 = 4.2, max 7
    # column 1: NLL 2, 6, 3, 1 (-50 masked) -> u = 1, l = 1, 5, 2, 0: mean 2, max 5
    cases = {0.0: (4.2, 2.0), 0.25: (0.75 * 4.2 + 0.25 * 7, 0.75 * 2 + 0.25 * 5), 1.0: (7.0, 5.0)}
    for w, (c0, c1) in cases.items():
        objective = WeightedMeanWorst(w, batch_size=batch_size)
        values = objective.column_values(_Fixed(), data)
        assert values.shape == (2,)
        torch.testing.assert_close(values, torch.tensor([c0, c1]))
        assert objective(_Fixed(), data) == pytest.approx((c0 + c1) / 2, rel=1e-6)
    # The raw form (no shift) is unchanged: column 0 mean 2.2, max 5; column 1 mean 3, max 6.
    raw = WeightedMeanWorst(0.25, shift="none", batch_size=batch_size)
    expected = torch.tensor([0.75 * 2.2 + 0.25 * 5, 0.75 * 3 + 0.25 * 6])
    torch.testing.assert_close(raw.column_values(_Fixed(), data), expected)
    assert raw(_Fixed(), data) == pytest.approx(float(expected.mean()), rel=1e-6)


def test_open_loop_eq18_utopia_shift_against_hand_computed_values():
    # K = 5 windows of one transition with H = 1: the per-window NLL is the data entry.
    data = _columns().unsqueeze(1)  # [K, 1]
    shifted = OpenLoopNLL(horizon=1, batch_size=2)
    # column 0: mean 2.2 - u (-2) = 4.2; column 1 (window 0 masked): mean 3 - u (1) = 2
    torch.testing.assert_close(shifted.column_values(_Fixed(), data), torch.tensor([4.2, 2.0]))
    assert shifted(_Fixed(), data) == pytest.approx(3.1, rel=1e-6)
    raw = OpenLoopNLL(horizon=1, shift="none", batch_size=2)
    torch.testing.assert_close(raw.column_values(_Fixed(), data), torch.tensor([2.2, 3.0]))
    assert raw(_Fixed(), data) == pytest.approx(2.6, rel=1e-6)


def test_a_column_without_valid_samples_is_nan_and_left_out_of_the_mean():
    data = _columns()
    data["mask"][:, 1] = False
    for objective, td in ((WeightedMeanWorst(0.5), data), (OpenLoopNLL(1), data.unsqueeze(1))):
        values = objective.column_values(_Fixed(), td)
        assert math.isnan(values[1]) and not math.isnan(values[0])
        assert objective(_Fixed(), td) == pytest.approx(float(values[0]))


def test_the_utopia_shift_can_flip_which_of_two_models_is_better():
    # Model a: NLL 1, 2, 2, 3 (mean 2, best 1); model b: NLL 0, 2, 2, 3.5 (mean 1.875, best 0).
    obs = torch.zeros(4, 1)
    a = TensorDict(nll=torch.tensor([[1.0], [2.0], [2.0], [3.0]]), observation=obs, batch_size=[4])
    b = TensorDict(nll=torch.tensor([[0.0], [2.0], [2.0], [3.5]]), observation=obs, batch_size=[4])
    for objective, unsqueeze in ((WeightedMeanWorst, False), (OpenLoopNLL, True)):
        kwargs = {"w": 0.0} if objective is WeightedMeanWorst else {"horizon": 1}

        def score(data, shift, objective=objective, kwargs=kwargs, unsqueeze=unsqueeze):
            return objective(shift=shift, **kwargs)(
                _Fixed(), data.unsqueeze(1) if unsqueeze else data
            )

        assert score(b, "none") < score(a, "none")  # raw NLL: b wins (1.875 < 2)
        assert score(a, "utopia") < score(b, "utopia")  # shifted: a wins (1 < 1.875)
        assert (score(a, "utopia"), score(b, "utopia")) == (1.0, 1.875)


def test_column_values_is_an_optional_capability_of_the_protocol():
    assert isinstance(WeightedMeanWorst(), ColumnMetaObjective)
    assert isinstance(OpenLoopNLL(), ColumnMetaObjective)

    def plain(world_model, data):
        return 0.0

    assert isinstance(plain, MetaObjective) and not isinstance(plain, ColumnMetaObjective)
    assert repr(WeightedMeanWorst(0.5)) == "WeightedMeanWorst(w=0.5, shift='utopia')"


@torch.no_grad()
def test_test_split_horizons_count_steps_ahead_on_the_raw_nll():
    from torchrl_bv.experiment.evaluate import evaluate_test_split

    data = example_transitions(num_episodes=3, episode_length=[6, 9, 12], seed=0)
    torch.manual_seed(0)
    model = GaussianWorldModel(8, 2, hidden_sizes=(16,)).fit_normalizer(data)
    res = evaluate_test_split(model, data, horizons=[1, 12, 13], num_sequences=10_000)
    # h1 over every window is the raw one-step NLL; h12 fits the 12-transition episode only.
    assert res["open_loop_nll_h1"] == pytest.approx(res["nll_mean"], rel=1e-5)
    assert res["nll_mean"] == pytest.approx(WeightedMeanWorst(0.0, shift="none")(model, data))
    expected = OpenLoopNLL(horizon=12, shift="none").column_nll(model, data[15:].unsqueeze(0))
    assert res["open_loop_nll_h12"] == pytest.approx(float(expected.mean()), rel=1e-5)
    assert res["open_loop_nll_h13"] is None


# ---------------------------------------------------------------- OpenLoopError
def _diagonal_system():
    # mean s' = diag(0.5, 1) s + (a, 0): the rollouts below are computed by hand
    return LinearGaussian(torch.diag(torch.tensor([0.5, 1.0])), torch.tensor([[1.0], [0.0]]), 0.3)


def _hand_windows():
    # window 0: s0 = (2, 1), a = 1, 0, 2 -> mean states (2, 1), (1, 1), (2.5, 1);
    #           recorded s1 = (2, 2), s2 = (0, 1), s3 = (3, 1)
    # window 1: s0 = (0, 0), a = 0, 0, 0 -> mean states 0; recorded s1 = (1, 0), s3 = (0, 2)
    nxt = torch.tensor([[[2.0, 2.0], [0.0, 1.0], [3.0, 1.0]], [[1.0, 0.0], [5.0, 5.0], [0.0, 2.0]]])
    obs = torch.cat([torch.tensor([[[2.0, 1.0]], [[0.0, 0.0]]]), nxt[:, :-1]], 1)
    action = torch.tensor([[[1.0], [0.0], [2.0]], [[0.0], [0.0], [0.0]]])
    return TensorDict(
        observation=obs,
        action=action,
        next=TensorDict(observation=nxt, batch_size=[2, 3]),
        batch_size=[2, 3],
    )


@pytest.mark.parametrize("batch_size", [1, 4096])
def test_open_loop_error_against_hand_computed_values(batch_size):
    model, windows = _diagonal_system(), _hand_windows()
    # H = 1: window 0 ((2-2)^2 + (1-2)^2) / 2 = 0.5; window 1 ((0-1)^2 + 0) / 2 = 0.5
    h1 = OpenLoopError(horizon=1, batch_size=batch_size)
    torch.testing.assert_close(h1.column_values(model, windows), torch.tensor([0.5]))
    assert h1(model, windows) == pytest.approx(0.5)
    # H = 3: window 0 ((2.5-3)^2 + 0) / 2 = 0.125; window 1 (0 + (0-2)^2) / 2 = 2
    h3 = OpenLoopError(horizon=3, batch_size=batch_size)
    torch.testing.assert_close(h3.column_error(model, windows), torch.tensor([[0.125], [2.0]]))
    assert h3(model, windows) == pytest.approx((0.125 + 2.0) / 2)
    # H = 2 scores s2 after two mean steps: ((1-0)^2 + 0) / 2, ((0-5)^2 + (0-5)^2) / 2
    assert OpenLoopError(horizon=2)(model, windows) == pytest.approx((0.5 + 25.0) / 2)


class _LinearGroup(nn.Module):
    """``A`` agents with known mean dynamics s' = s + a (per agent), masks from the data."""

    def __init__(self, agents):
        super().__init__()
        self.num_columns = agents
        self.tensor_keys = _Keys()

    def get_dist(self, td):
        loc = td["observation"] + td["action"]
        return Independent(Normal(loc, torch.ones_like(loc)), 1)

    def agent_log_prob(self, td):
        return self.get_dist(td).log_prob(td["next", "observation"])

    def agent_mask(self, td):
        return td.get("mask", None)

    def submodels(self):
        return [self]


def test_open_loop_error_per_agent_with_masks_at_the_scored_step():
    # K = 3 windows of H = 2 steps, 2 agents with 1-D states, actions 1 each step:
    # the mean state after 2 steps is s0 + 2, the error (s0 + 2 - s2)^2.
    s0 = torch.tensor([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]).unsqueeze(-1)  # [K, A, 1]
    s2 = torch.tensor([[3.0, 2.0], [3.0, 1.0], [4.0, float("nan")]]).unsqueeze(-1)
    # errors: agent 0: 1, 0, 0; agent 1: 0, 4, NaN (padded slot)
    mask = torch.ones(3, 2, 2, dtype=torch.bool)
    mask[2, 1, 1] = False  # agent 1 padded at the scored step of window 2
    mask[1, 0, 0] = False  # invalid at the start only: still scored (the mask of step H-1)
    windows = TensorDict(
        observation=torch.stack([s0, s0 + 1], 1),
        action=torch.ones(3, 2, 2, 1),
        mask=mask,
        next=TensorDict(observation=torch.stack([s0 + 1, s2], 1), batch_size=[3, 2]),
        batch_size=[3, 2],
    )
    objective = OpenLoopError(horizon=2, batch_size=2)
    torch.testing.assert_close(
        objective.column_values(_LinearGroup(2), windows), torch.tensor([1 / 3, 2.0])
    )
    assert objective(_LinearGroup(2), windows) == pytest.approx((1 / 3 + 2.0) / 2)
    windows["mask"][:, 1, 1] = False  # agent 1 has no valid window: NaN, left out of the mean
    values = objective.column_values(_LinearGroup(2), windows)
    assert math.isnan(values[1]) and values[0] == pytest.approx(1 / 3)
    assert objective(_LinearGroup(2), windows) == pytest.approx(1 / 3)
    assert isinstance(objective, ColumnMetaObjective)


@torch.no_grad()
def test_open_loop_error_rolls_every_group_with_its_own_model():
    torch.manual_seed(0)
    groups = {
        "adversary": GaussianWorldModel(
            4, 5, group="adversary", n_agents=2, discrete_actions=True, hidden_sizes=(8,)
        ),
        "agent": GaussianWorldModel(
            3, 5, group="agent", n_agents=1, discrete_actions=True, hidden_sizes=(8,)
        ),
    }
    model = MultiGroupWorldModel(groups)
    k, length, g = 4, 3, torch.Generator().manual_seed(0)

    def group(agents, dim, *, actions=True):
        entries = {"observation": torch.randn(k, length, agents, dim, generator=g)}
        if actions:
            entries["action"] = torch.randint(5, (k, length, agents), generator=g)
        return TensorDict(entries, batch_size=[k, length])

    windows = TensorDict(adversary=group(2, 4), agent=group(1, 3), batch_size=[k, length])
    windows["next"] = TensorDict(
        adversary=group(2, 4, actions=False),
        agent=group(1, 3, actions=False),
        batch_size=[k, length],
    )
    columns = []
    for name, sub in groups.items():
        s = windows[name, "observation"][:, 0]
        for j in range(3):
            s, _ = sub.predict(s, windows[name, "action"][:, j])
        columns.append((s - windows["next", name, "observation"][:, 2]).square().mean(-1))
    error = torch.cat(columns, -1)  # [K, 3 agents]
    objective = OpenLoopError(horizon=3)
    torch.testing.assert_close(objective.column_error(model, windows), error)
    torch.testing.assert_close(objective.column_values(model, windows), error.mean(0))
    assert objective(model, windows) == pytest.approx(float(error.mean(0).mean()), rel=1e-6)


@torch.no_grad()
def test_open_loop_error_scores_the_windows_of_open_loop_nll_deterministically():
    data = example_transitions(num_episodes=3, episode_length=20, seed=2)
    model = GaussianWorldModel(8, 2, hidden_sizes=(8,)).fit_normalizer(data)
    error = OpenLoopError(horizon=4, num_sequences=6, seed=3)
    nll = OpenLoopNLL(horizon=4, num_sequences=6, seed=3)
    windows = error.windows(data)
    assert windows.batch_size == (6, 4)
    for key in ("episode", "step"):
        assert torch.equal(windows[key], nll.windows(data)[key])
        assert torch.equal(
            windows[key], sample_windows(data, horizon=4, num_windows=6, seed=3)[key]
        )
    assert error.windows(data) is windows  # cached for the data object
    value = error(model, data)
    assert value == error(model, data) == OpenLoopError(4, num_sequences=6, seed=3)(model, data)
    assert value == pytest.approx(error(model, windows))
    other = OpenLoopError(horizon=4, num_sequences=6, seed=4)
    assert not torch.equal(other.windows(data)["step"], windows["step"])
    # every distinct window when num_sequences is None
    assert OpenLoopError(horizon=4).windows(data).shape[0] == 3 * (20 - 4 + 1)


def test_open_loop_error_refuses_bad_arguments_and_inputs():
    model = _diagonal_system()
    for bad in (-1, 0, True, 1.0):
        with pytest.raises(ValueError, match="horizon must be an int >= 1"):
            OpenLoopError(horizon=bad)
    with pytest.raises(ValueError, match="num_sequences"):
        OpenLoopError(num_sequences=0)
    with pytest.raises(ValueError, match="batch_size"):
        OpenLoopError(batch_size=0)
    with pytest.raises(TypeError):
        OpenLoopError(shift="none")  # no utopia shift: 0 is a perfect prediction
    with pytest.raises(ValueError, match="at least horizon = 4 transitions"):
        OpenLoopError(horizon=4)(model, _hand_windows())
    with pytest.raises(ValueError, match="empty"):
        OpenLoopError(horizon=1).column_values(model, _hand_windows()[:0])
    assert repr(OpenLoopError(3, num_sequences=8)) == "OpenLoopError(horizon=3, num_sequences=8)"
