import math
from dataclasses import dataclass

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torch.distributions import Independent, Normal

from torchrl_bv.data import sample_windows
from torchrl_bv.data.synthetic import example_transitions
from torchrl_bv.meta import OpenLoopNLL, WeightedMeanWorst, nll_statistics
from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel


@dataclass
class _Keys:
    observation: str = "observation"
    action: str = "action"
    next_observation: tuple = ("next", "observation")
    mask: str = "mask"


class LinearGaussian(nn.Module):
    """Known dynamics s' ~ N(A s + B a, sigma^2 I), implementing the world-model contract."""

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


@pytest.mark.parametrize("horizon", [0, 1, 3])
def test_open_loop_nll_equals_hand_written_loop_on_known_linear_dynamics(horizon):
    model, a, b = _linear_system()
    windows = _windows(7, horizon + 1)
    expected = []
    for k in range(7):
        s = windows["observation"][k, 0]
        for j in range(horizon):
            s = a @ s + b @ windows["action"][k, j]  # the mean prediction, fed back
        mean = a @ s + b @ windows["action"][k, horizon]
        target = windows["next", "observation"][k, horizon]
        nll = 0.5 * (((target - mean) / 0.3) ** 2).sum() + 2 * math.log(
            0.3 * math.sqrt(2 * math.pi)
        )
        expected.append(float(nll))
    score = OpenLoopNLL(horizon=horizon, batch_size=3)(model, windows)
    assert score == pytest.approx(sum(expected) / 7, rel=1e-6)


@torch.no_grad()
def test_open_loop_nll_on_a_gaussian_world_model_and_flat_data():
    data = example_transitions(num_episodes=3, episode_length=[6, 9, 12], seed=0)
    torch.manual_seed(0)
    model = GaussianWorldModel(8, 2, hidden_sizes=(16,)).fit_normalizer(data)
    objective = OpenLoopNLL(horizon=4, num_sequences=5, seed=3)
    windows = objective.windows(data)
    assert windows is objective.windows(data)  # drawn once per data object
    torch.testing.assert_close(
        windows["observation"],
        sample_windows(data, horizon=4, num_windows=5, seed=3)["observation"],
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
    # More windows asked than the data holds (6 + 9 + 12 transitions, H = 4): all of them.
    assert OpenLoopNLL(horizon=4, num_sequences=10_000).windows(data).shape == (2 + 5 + 8, 5)
    # Horizon 0 over every window is the mean one-step NLL of the data.
    assert OpenLoopNLL(horizon=0)(model, data) == pytest.approx(
        WeightedMeanWorst(0.0)(model, data), rel=1e-5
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
    k, length = 4, 3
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
    expected = torch.cat(columns, -1).mean(0).mean()  # per agent over windows, then agents
    assert OpenLoopNLL(horizon=2)(model, windows) == pytest.approx(float(expected), rel=1e-5)


@torch.no_grad()
def test_weighted_mean_worst_matches_hand_computation_with_chunks_and_masks():
    torch.manual_seed(0)
    data = example_transitions(num_episodes=2, episode_length=20, seed=1)
    model = GaussianWorldModel(8, 2, hidden_sizes=(8,)).fit_normalizer(data)
    nll = -model.get_dist(data).log_prob(data["next", "observation"])
    for w in (0.0, 0.3, 1.0):
        expected = (1 - w) * nll.mean() + w * nll.max()
        score = WeightedMeanWorst(w, batch_size=7)(model, data)
        assert score == pytest.approx(float(expected), rel=1e-5)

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
    assert WeightedMeanWorst(0.5, batch_size=2)(Columns(), td) == pytest.approx((4.0 + 3.5) / 2)
    mean, worst = nll_statistics(Columns(), td, batch_size=1)
    torch.testing.assert_close(mean, torch.tensor([3.0, 3.0]))
    torch.testing.assert_close(worst, torch.tensor([5.0, 4.0]))


def test_non_finite_nll_propagates_to_the_score():
    model, _, _ = _linear_system()
    windows = _windows(4, 2)
    windows["next", "observation"][2, 1, 0] = math.nan
    assert math.isnan(OpenLoopNLL(horizon=1)(model, windows))
    flat = windows[:, 1]
    assert math.isnan(WeightedMeanWorst(0.5)(model, flat))


def test_invalid_arguments_and_inputs():
    model, _, _ = _linear_system()
    with pytest.raises(ValueError, match="w must be"):
        WeightedMeanWorst(1.5)
    with pytest.raises(ValueError, match="batch_size"):
        WeightedMeanWorst(0.5, batch_size=0)
    with pytest.raises(ValueError, match="horizon"):
        OpenLoopNLL(horizon=-1)
    with pytest.raises(ValueError, match="num_sequences"):
        OpenLoopNLL(num_sequences=0)
    with pytest.raises(ValueError, match="at least horizon"):
        OpenLoopNLL(horizon=3)(model, _windows(2, 3))
    with pytest.raises(ValueError, match="transitions"):
        OpenLoopNLL(horizon=1)(model, _windows(2, 3).unsqueeze(0))
    with pytest.raises(ValueError, match="empty"):
        WeightedMeanWorst(0.5)(model, _windows(2, 2)[:0, 0])
