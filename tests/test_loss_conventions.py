"""TorchRL's generic loss-module checks, run against every torchrl_bv loss.

Ported from TorchRL's own objectives tests (``_check_td_steady``, the ``set_keys`` checks,
``reset_parameters_recursive_test``, reductions, keyword calls, stateful nets, loss masks)
and from the conventions of ``torchrl/objectives/common.py``. TorchRL's ``BCLoss`` runs the
checks that apply to any loss, as a reference that the checks themselves are sound.
"""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict, assert_allclose_td
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.modules import MLP, ProbabilisticActor
from torchrl.modules.distributions import IndependentNormal
from torchrl.objectives import BCLoss

from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel
from torchrl_bv.objectives import (
    CVaRIDMOLoss,
    CVaRNLLLoss,
    CVaRSPMOLoss,
    IDMOLoss,
    MeanNLLLoss,
    SPMOLoss,
    WorstNLLLoss,
)

OBS, ACT = 3, 2
LOSSES = {
    "mean": (MeanNLLLoss, {}),
    "worst": (WorstNLLLoss, {}),
    "idmo": (IDMOLoss, {"alpha": 0.4}),
    "spmo": (SPMOLoss, {"alpha": 0.4, "beta": 0.1}),
    "cvar": (CVaRNLLLoss, {"q": 0.3}),
    "cvar_idmo": (CVaRIDMOLoss, {"alpha": 0.4, "q": 0.3}),
    "cvar_spmo": (CVaRSPMOLoss, {"alpha": 0.4, "beta": 0.1, "q": 0.3}),
}
DEFAULT_KEYS = {
    "observation": "observation",
    "action": "action",
    "next_observation": ("next", "observation"),
}


def make_model(seed: int = 0, **kwargs) -> GaussianWorldModel:
    torch.manual_seed(seed)
    return GaussianWorldModel(OBS, ACT, hidden_sizes=(8,), **kwargs)


def make_loss(name: str, model=None, **kwargs):
    cls, defaults = LOSSES[name]
    return cls(make_model() if model is None else model, **{**defaults, **kwargs})


def transitions(*batch: int, seed: int = 0, dtype=torch.float32) -> TensorDict:
    g = torch.Generator().manual_seed(seed)

    def r(*shape):
        return torch.randn(*batch, *shape, generator=g).to(dtype)

    nxt = TensorDict(observation=r(OBS), batch_size=batch)
    return TensorDict(observation=r(OBS), action=r(ACT), next=nxt, batch_size=batch)


def make_bc_loss(**kwargs) -> BCLoss:
    torch.manual_seed(0)
    net = TensorDictModule(
        torch.nn.Sequential(
            MLP(in_features=OBS, out_features=2 * ACT, num_cells=[8]), NormalParamExtractor()
        ),
        in_keys=["observation"],
        out_keys=["loc", "scale"],
    )
    actor = ProbabilisticActor(net, in_keys=["loc", "scale"], distribution_class=IndependentNormal)
    return BCLoss(actor, **kwargs)


ALL = [*LOSSES, "bc"]


def build(name: str, **kwargs):
    return make_bc_loss(**kwargs) if name == "bc" else make_loss(name, **kwargs)


def loss_key(name: str) -> str:
    return "loss_bc" if name == "bc" else "loss_nll"


class CheckTdSteady:  # TorchRL's _check_td_steady
    """The input TensorDict is neither modified nor extended by the loss."""

    def __init__(self, td):
        self.td, self.td_clone = td, td.clone()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        assert_allclose_td(self.td, self.td_clone, intersection=True)
        assert set(self.td.keys(True, True)) == set(self.td_clone.keys(True, True))


# ----------------------------------------------------------------- generic checks
@pytest.mark.parametrize("name", ALL)
def test_td_steady(name):
    loss, td = build(name), transitions(16)
    with CheckTdSteady(td):
        loss(td)


@pytest.mark.parametrize("name", ALL)
def test_unknown_key_raises(name):
    with pytest.raises(ValueError):
        copy.deepcopy(build(name)).set_keys(unknown_key="test2")


@pytest.mark.parametrize("name", LOSSES)
def test_default_keys(name):
    loss = build(name)
    for key, value in DEFAULT_KEYS.items():
        assert getattr(loss.tensor_keys, key) == value


@pytest.mark.parametrize("name", LOSSES)
def test_set_keys_one_at_a_time_and_all_at_once(name):
    loss = copy.deepcopy(build(name))
    for key in DEFAULT_KEYS:
        loss.set_keys(**{key: f"test_{key}"})
        assert getattr(loss.tensor_keys, key) == f"test_{key}"
    loss = copy.deepcopy(build(name))
    loss.set_keys(observation="obs", action="act", next_observation=("nxt", "obs"))
    td = transitions(8)
    renamed = TensorDict(
        obs=td["observation"],
        act=td["action"],
        nxt={"obs": td["next", "observation"]},
        batch_size=[8],
    )
    torch.testing.assert_close(loss(renamed)["loss_nll"], build(name)(td)["loss_nll"])
    assert set(loss.in_keys) >= {"obs", "act", ("nxt", "obs")}


@pytest.mark.parametrize("name", ALL)
def test_reset_parameters_recursive(name):
    loss = build(name)
    params = dict(loss.named_parameters())
    assert params
    with torch.no_grad():
        for p in params.values():
            p += 1000
    old = {k: p.clone() for k, p in params.items()}
    loss.reset_parameters_recursive()
    for k, p in loss.named_parameters():
        assert (p != old[k]).all(), k
        assert p.abs().max() < 100, k  # a fresh initialisation, not a shifted one


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("reduction", [None, "mean", "sum", "none"])
@pytest.mark.parametrize("batch", [(12,), (3, 4)])
def test_reduction_shapes(name, reduction, batch):
    out = build(name, reduction=reduction)(transitions(*batch))[loss_key(name)]
    expected = torch.Size(batch) if reduction == "none" else torch.Size([])
    assert out.shape == expected


@pytest.mark.parametrize("name", ALL)
def test_reduction_none_decomposes_the_mean_loss_and_sum_is_its_sum(name):
    # TorchRL's meaning, which BCLoss checks: "none" holds per-element losses whose mean
    # is the "mean" loss, and "sum" is their sum.
    td = transitions(32)
    per_sample = build(name, reduction="none")(td)[loss_key(name)]
    mean = build(name)(td)[loss_key(name)]
    total = build(name, reduction="sum")(td)[loss_key(name)]
    torch.testing.assert_close(per_sample.mean(), mean)
    torch.testing.assert_close(total, per_sample.sum())
    torch.testing.assert_close(build(name, reduction=None)(td)[loss_key(name)], mean)
    if name == "mean":  # the Mean loss's per-sample terms are the shifted NLLs themselves
        nll = -make_model().agent_log_prob(td).squeeze(-1).detach()
        torch.testing.assert_close(per_sample.detach(), nll - nll.min())


@pytest.mark.parametrize("name", LOSSES)  # BCLoss accepts any string
def test_invalid_reduction_raises(name):
    with pytest.raises(ValueError):
        build(name, reduction="max")(transitions(4))


@pytest.mark.parametrize("name", ALL)
def test_keyword_tensor_call(name):
    loss, td = build(name), transitions(8)
    kwargs = {"observation": td["observation"], "action": td["action"]}
    if name != "bc":
        kwargs["next_observation"] = td["next", "observation"]
    out = loss(**kwargs)
    value = out[0] if isinstance(out, tuple) else out
    torch.testing.assert_close(value, loss(td)[loss_key(name)])


@pytest.mark.parametrize("name", ALL)
def test_get_and_from_stateful_net(name):
    loss = build(name)
    net_name = "actor_network" if name == "bc" else "world_model"
    net = loss.get_stateful_net(net_name)
    assert isinstance(net, torch.nn.Module)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
    loss.from_stateful_net(net_name, net)
    assert all((p == 0).all() for p in loss.parameters())


@pytest.mark.parametrize("name", ALL)
def test_out_keys_and_detached_metrics(name):
    loss = build(name)
    out = loss(transitions(8))
    assert set(out.keys()) == set(loss.out_keys)
    for key, value in out.items():
        assert value.requires_grad == key.startswith("loss_"), key


@pytest.mark.parametrize("name", ALL)
def test_backward_reaches_every_parameter(name):
    loss = build(name)
    loss(transitions(16))[loss_key(name)].backward()
    for pname, p in loss.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, pname


@pytest.mark.parametrize("name", ALL)
def test_deepcopy_and_state_dict_round_trip(name):
    loss, td = build(name), transitions(8)
    clone = copy.deepcopy(loss)
    torch.testing.assert_close(clone(td)[loss_key(name)], loss(td)[loss_key(name)])
    with torch.no_grad():
        for p in clone.parameters():
            p.add_(0.5)
    clone.load_state_dict(loss.state_dict())
    torch.testing.assert_close(clone(td)[loss_key(name)], loss(td)[loss_key(name)])


@pytest.mark.parametrize("name", ALL)
def test_loss_to_double(name):
    loss = build(name).to(torch.float64)
    out = loss(transitions(8, dtype=torch.float64))[loss_key(name)]
    assert out.dtype == torch.float64


# --------------------------------------------------------------------- masks
@pytest.mark.parametrize("name", ALL)
def test_collector_mask_is_honoured(name):
    """Padded rows (``("collector", "mask")`` False) change neither value nor gradient."""
    td = transitions(2, 6)
    mask = torch.ones(2, 6, dtype=torch.bool)
    mask[0, 4:] = False
    mask[1, 3:] = False
    td["collector", "mask"] = mask
    padded = td.clone()
    padded["next", "observation"][~mask] = 1e3  # garbage in the padding
    valid = td[mask]
    loss = build(name)
    torch.testing.assert_close(loss(padded)[loss_key(name)], loss(valid)[loss_key(name)])
    if name != "bc":
        out, ref = loss(padded), loss(valid)
        for key in ("nll_mean", "nll_worst", "utopia"):
            torch.testing.assert_close(out[key], ref[key])
    per_sample = build(name, reduction="none")(padded)[loss_key(name)]
    assert per_sample.shape == (2, 6)
    assert (per_sample[~mask] == 0).all()
    # As TorchRL reduces a loss with the masks read from the input: the mean over the
    # valid positions, the sum over all.
    torch.testing.assert_close(per_sample[mask].mean(), loss(valid)[loss_key(name)])
    total = build(name, reduction="sum")(padded)[loss_key(name)]
    torch.testing.assert_close(total, per_sample.sum())


@pytest.mark.parametrize("name", LOSSES)
def test_loss_mask_key_none_disables_the_collector_mask(name):
    td = transitions(6)
    td["collector", "mask"] = torch.tensor([True] * 4 + [False] * 2)
    loss = build(name)
    loss.loss_mask_key = None
    stripped = td.exclude(("collector", "mask"))
    torch.testing.assert_close(loss(td)["loss_nll"], loss(stripped)["loss_nll"])


def two_groups(seed=0):
    torch.manual_seed(seed)
    return MultiGroupWorldModel(
        {
            "adversary": GaussianWorldModel(
                4, 5, group="adversary", n_agents=2, discrete_actions=True, hidden_sizes=(8,)
            ),
            "agent": GaussianWorldModel(
                3, 5, group="agent", n_agents=1, discrete_actions=True, hidden_sizes=(8,)
            ),
        }
    )


def group_data(n=10, seed=0):
    g = torch.Generator().manual_seed(seed)

    def group(a, d):
        return {
            "observation": torch.randn(n, a, d, generator=g),
            "action": torch.randint(5, (n, a), generator=g),
        }

    td = TensorDict({"adversary": group(2, 4), "agent": group(1, 3)}, batch_size=[n])
    td["next"] = TensorDict(
        {
            "adversary": {"observation": torch.randn(n, 2, 4, generator=g)},
            "agent": {"observation": torch.randn(n, 1, 3, generator=g)},
        },
        batch_size=[n],
    )
    return td


@pytest.mark.parametrize("name", LOSSES)
def test_group_mask_and_collector_mask_combine(name):
    model = two_groups()
    td = group_data(10)
    agent_mask = torch.ones(10, 2, dtype=torch.bool)
    agent_mask[7:, 1] = False
    td["adversary", "mask"] = agent_mask
    td["collector", "mask"] = torch.arange(10) < 8
    loss = make_loss(name, model)
    out = loss(td)
    # Slow reference: every column reduced over its own valid samples, by hand.
    nll = -model.agent_log_prob(td).detach()
    valid = torch.cat([agent_mask, torch.ones(10, 1, dtype=torch.bool)], -1)
    valid &= (torch.arange(10) < 8).unsqueeze(-1)
    means, worsts, cvars = [], [], []
    for m in range(3):
        column = nll[valid[:, m], m]
        column = column - column.min()
        means.append(column.mean())
        worsts.append(column.max())
        tail = column.sort(descending=True).values
        t = max(0.3 * len(tail), 1.0)  # CVaR: floor(t) worst in full, then a fraction
        weights = torch.tensor([min(1.0, max(t - j, 0.0)) for j in range(len(tail))])
        cvars.append((weights * tail).sum() / t)
    mean, worst, cvar = torch.stack(means), torch.stack(worsts), torch.stack(cvars)

    def spmo(risk):
        return (torch.maximum(mean, 0.4 * risk) + 0.1 * (mean + 0.4 * risk)).sum()

    expected = {
        "mean": mean.sum(),
        "worst": worst.sum(),
        "idmo": (mean + 0.4 * worst).sum(),
        "spmo": spmo(worst),
        "cvar": cvar.sum(),
        "cvar_idmo": (mean + 0.4 * cvar).sum(),
        "cvar_spmo": spmo(cvar),
    }[name]
    torch.testing.assert_close(out["loss_nll"].detach(), expected)
    # The per-sample decomposition of the same value: 8 valid positions, each column's
    # terms on its own valid samples.
    per_sample = make_loss(name, model, reduction="none")(td)["loss_nll"]
    assert (per_sample[8:] == 0).all()
    torch.testing.assert_close(per_sample[:8].mean().detach(), expected)
    total = make_loss(name, model, reduction="sum")(td)["loss_nll"]
    torch.testing.assert_close(total, per_sample.sum())


def test_multi_group_filler_mask_follows_the_data_device():
    model = two_groups()
    td = group_data(4).to("meta")
    td = TensorDict(td.to_dict(), batch_size=[4])  # device-less, tensors on "meta"
    td["adversary", "mask"] = torch.ones(4, 2, dtype=torch.bool, device="meta")
    mask = model.agent_mask(td)
    assert mask.device.type == "meta" and mask.shape == (4, 3)


# ------------------------------------------------------------------- actions
def test_integer_one_hot_actions_equal_indices():
    model = two_groups()
    td = group_data(6)
    onehot = td.clone()
    for group in ("adversary", "agent"):
        onehot[group, "action"] = torch.nn.functional.one_hot(td[group, "action"], 5)
    torch.testing.assert_close(model.agent_log_prob(onehot), model.agent_log_prob(td))
    boolean = onehot.clone()
    boolean["adversary", "action"] = boolean["adversary", "action"].bool()
    torch.testing.assert_close(model.agent_log_prob(boolean), model.agent_log_prob(td))


def test_wrong_action_width_fails_in_one_line():
    model = two_groups()
    td = group_data(6)
    td["adversary", "action"] = torch.zeros(6, 2, 3, dtype=torch.long)
    with pytest.raises(ValueError, match=r"indices .* or one-hot of width 5") as err:
        model.agent_log_prob(td)
    assert "\n" not in str(err.value)


def test_meta_objectives_and_trainer_statistics_honour_the_collector_mask():
    from torchrl_bv.meta import OpenLoopNLL, WeightedMeanWorst
    from torchrl_bv.meta._base import column_stats

    model = make_model()
    td = transitions(10)
    padded = td.clone()
    padded["collector", "mask"] = torch.arange(10) < 7
    padded["next", "observation"][7:] = torch.nan  # padding may hold anything
    meta = WeightedMeanWorst(0.5, batch_size=4)  # chunks straddle the padding
    assert meta(model, padded) == pytest.approx(meta(model, td[:7]))
    windows = torch.stack([transitions(3, seed=s) for s in range(4)])
    windows["collector", "mask"] = (
        torch.tensor([True, False, True, True]).unsqueeze(-1).expand(4, 3)
    )
    open_loop = OpenLoopNLL(horizon=1)
    kept = windows[torch.tensor([0, 2, 3])].exclude("collector")
    assert open_loop(model, windows) == pytest.approx(open_loop(model, kept))
    nll = -model.agent_log_prob(padded).detach()
    mean, worst = column_stats(nll, make_loss("mean", model).valid_mask(padded))
    torch.testing.assert_close(mean, nll[:7].mean(0))
    torch.testing.assert_close(worst, nll[:7].amax(0))


def test_fit_normalizer_ignores_collector_padding():
    td = transitions(2, 6)
    mask = torch.ones(2, 6, dtype=torch.bool)
    mask[1, 3:] = False
    padded = td.clone()
    padded["collector", "mask"] = mask
    padded["next", "observation"][~mask] = torch.nan
    fitted = make_model().fit_normalizer(padded)
    reference = make_model().fit_normalizer(td[mask])
    for a, b in zip(fitted.buffers(), reference.buffers()):
        torch.testing.assert_close(a, b)
