"""CVaR statistic and losses: hand-computed values, a slow reference, gradients, twins."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from test_losses import FixedNLL, empty_td
from tmomentum.optimizers import TAdam as RefTAdam

from torchrl_bv.meta import BetaMetaPolicy, TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import (
    CVaRIDMOLoss,
    CVaRNLLLoss,
    CVaRSPMOLoss,
    MeanNLLLoss,
    WorstNLLLoss,
)
from torchrl_bv.objectives import functional as F

# Shifted losses l = [0, 1, 3, 6] (N = 4), from the NLLs [1, 2, 4, 7] (u = 1).
NLL = [[1.0], [2.0], [4.0], [7.0]]
L = torch.tensor([[0.0], [1.0], [3.0], [6.0]])


@pytest.mark.parametrize(
    ("q", "expected"),
    [
        (0.0, 6.0),  # below 1/N: the worst sample
        (0.1, 6.0),
        (0.25, 6.0),  # q N = 1
        (0.375, (6.0 + 0.5 * 3.0) / 1.5),  # q N = 1.5: half of the second worst
        (0.5, (6.0 + 3.0) / 2),
        (0.75, (6.0 + 3.0 + 1.0) / 3),
        (1.0, 2.5),  # the mean
    ],
)
def test_column_cvar_equals_hand_computation(q, expected):
    torch.testing.assert_close(F.column_cvar(L, q=q), torch.tensor([expected]))


def slow_cvar(values: list[float], q: float) -> float:
    """Reference: the tail mean by a loop over the sorted values."""
    ordered = sorted(values, reverse=True)
    t = max(q * len(ordered), 1.0)
    total, left = 0.0, t
    for value in ordered:
        take = min(1.0, max(left, 0.0))
        total += take * value
        left -= take
    return total / t


def test_column_cvar_matches_a_slow_reference_with_masks_and_per_column_levels():
    g = torch.Generator().manual_seed(0)
    loss = torch.rand(9, 3, generator=g)
    mask = torch.rand(9, 3, generator=g) > 0.3
    mask[0] = True
    q = torch.tensor([0.2, 0.55, 0.9])
    expected = [slow_cvar(loss[mask[:, m], m].tolist(), float(q[m])) for m in range(3)]
    garbage = torch.where(mask, loss, torch.full_like(loss, torch.nan))
    torch.testing.assert_close(F.column_cvar(garbage, mask, q=q), torch.tensor(expected))


def test_column_cvar_gradient_is_the_tail_weights():
    loss = L.clone().requires_grad_()
    F.column_cvar(loss, q=0.375).sum().backward()
    torch.testing.assert_close(loss.grad, torch.tensor([[0.0], [0.0], [1 / 3], [2 / 3]]))


def test_column_cvar_vmaps_over_levels():
    q = torch.tensor([0.25, 0.5, 1.0])
    out = torch.vmap(lambda level: F.column_cvar(L, q=level))(q)
    torch.testing.assert_close(out, torch.tensor([[6.0], [4.5], [2.5]]))


@pytest.mark.parametrize(
    ("cls", "kwargs", "expected"),
    [
        (CVaRNLLLoss, {"q": 0.5}, 4.5),
        (CVaRIDMOLoss, {"alpha": 0.2, "q": 0.5}, 2.5 + 0.2 * 4.5),
        # 0.5 * 4.5 = 2.25 < 2.5: the mean branch, + beta (2.5 + 2.25)
        (CVaRSPMOLoss, {"alpha": 0.5, "beta": 0.1, "q": 0.5}, 2.5 + 0.1 * 4.75),
        # 0.8 * 4.5 = 3.6 > 2.5: the CVaR branch
        (CVaRSPMOLoss, {"alpha": 0.8, "beta": 0.1, "q": 0.5}, 3.6 + 0.1 * 6.1),
    ],
)
def test_cvar_losses_equal_hand_computation(cls, kwargs, expected):
    out = cls(FixedNLL(NLL), **kwargs)(empty_td(4))
    torch.testing.assert_close(out["loss_nll"], torch.tensor(expected))
    torch.testing.assert_close(out["nll_cvar"], torch.tensor(4.5 + 1.0))
    torch.testing.assert_close(out["q"], torch.tensor(0.5))
    assert not out["nll_cvar"].requires_grad


def test_cvar_interpolates_between_worst_and_mean():
    torch.manual_seed(0)
    model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
    g = torch.Generator().manual_seed(1)
    td = TensorDict(
        observation=torch.randn(20, 3, generator=g),
        action=torch.randn(20, 1, generator=g),
        next={"observation": torch.randn(20, 3, generator=g)},
        batch_size=[20],
    )
    worst, mean = WorstNLLLoss(model)(td)["loss_nll"], MeanNLLLoss(model)(td)["loss_nll"]
    torch.testing.assert_close(CVaRNLLLoss(model, q=1 / 20)(td)["loss_nll"], worst)
    torch.testing.assert_close(CVaRNLLLoss(model, q=1.0)(td)["loss_nll"], mean)
    values = [CVaRNLLLoss(model, q=q)(td)["loss_nll"].detach().item() for q in (0.1, 0.3, 0.6, 0.9)]
    assert values == sorted(values, reverse=True)


def test_q_is_a_validated_settable_coefficient():
    loss = CVaRIDMOLoss(FixedNLL(NLL), q=0.5)
    loss.q = 0.75
    torch.testing.assert_close(loss(empty_td(4))["loss_nll"], torch.tensor(2.5 + 0.5 * 10 / 3))
    with pytest.raises(ValueError, match=r"q must be in \[0, 1\], got 1.5"):
        loss.q = 1.5
    with pytest.raises(ValueError, match="q must be"):
        CVaRNLLLoss(FixedNLL(NLL), q=-0.1)
    assert list(CVaRSPMOLoss.coefficients) == ["alpha", "beta", "q"]


def _data(n, seed):
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 3, generator=g), torch.randn(n, 1, generator=g)
    nxt = 0.9 * obs + 0.2 * act + 0.1 * torch.randn(n, 3, generator=g)
    return TensorDict(observation=obs, action=act, next={"observation": nxt}, batch_size=[n])


@pytest.mark.parametrize(
    ("cls", "ranges", "vectorize"),
    [
        (CVaRNLLLoss, {"q": (0.0, 1.0)}, "auto"),
        (CVaRIDMOLoss, {"alpha": (0.0, 1.0), "q": (0.05, 0.5)}, "auto"),
        (CVaRIDMOLoss, {"alpha": (0.0, 1.0), "q": (0.05, 0.5)}, "vmap"),
    ],
)
def test_twins_meta_optimise_q_like_two_sequential_trainings(cls, ranges, vectorize):
    train, val = _data(96, 0), _data(32, 1)
    torch.manual_seed(0)
    model = GaussianWorldModel(3, 1, hidden_sizes=(16,)).fit_normalizer(train)
    reference = [copy.deepcopy(model), copy.deepcopy(model)]
    policy, meta = BetaMetaPolicy(ranges), WeightedMeanWorst(0.5)
    twins = TwinMetaOptimizer(
        cls(model),
        meta,
        policy=policy,
        lr=3e-3,
        batch_size=32,
        meta_lr=0.0,
        vectorize=vectorize,
    )
    state = twins.generator.get_state()
    stats = twins.train_epoch(train, val)
    gen = torch.Generator().set_state(state)
    values = [policy.mean().detach(), policy.sample(generator=gen)]
    batches = train[torch.randperm(96, generator=gen)].split(32)
    for net, value in zip(reference, values):
        loss, optimizer = cls(net), RefTAdam(net.parameters(), lr=3e-3)
        for batch in batches:
            optimizer.zero_grad()
            nll = -net.agent_log_prob(batch)
            loss.objective(nll, None, **dict(zip(policy.names, value))).backward()
            optimizer.step()
    assert stats["q_sample"] == pytest.approx(float(values[1][list(policy.names).index("q")]))
    assert stats["meta_base"] == pytest.approx(meta(reference[0], val), rel=1e-5)
    assert stats["meta_sample"] == pytest.approx(meta(reference[1], val), rel=1e-5)
    winner = reference[int(stats["winner_sample"])]
    for p, q in zip(model.parameters(), winner.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


def test_twins_refuse_a_name_the_loss_does_not_declare():
    model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
    with pytest.raises(ValueError, match="not a coefficient of CVaRNLLLoss"):
        TwinMetaOptimizer(
            CVaRNLLLoss(model), WeightedMeanWorst(0.5), policy=BetaMetaPolicy({"alpha": (0, 1)})
        )
    twins = TwinMetaOptimizer(CVaRNLLLoss(model), WeightedMeanWorst(0.5))
    assert list(twins.policy.names) == ["q"]


def test_twins_refuse_a_policy_range_outside_the_coefficient_bounds():
    model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
    with pytest.raises(ValueError, match=r"range of 'q' is \[0, 2\].*must be in \[0, 1\]"):
        TwinMetaOptimizer(
            CVaRNLLLoss(model), WeightedMeanWorst(0.5), policy=BetaMetaPolicy({"q": (0, 2)})
        )
    loose = CVaRIDMOLoss(model, allow_alpha_above_one=True)
    policy = BetaMetaPolicy({"alpha": (0, 3), "q": (0.1, 0.5)})
    assert TwinMetaOptimizer(loose, WeightedMeanWorst(0.5), policy=policy).policy is policy


def test_per_agent_levels_through_the_twins():
    g = torch.Generator().manual_seed(0)
    n = 64
    td = TensorDict(
        {
            ("adversary", "observation"): torch.randn(n, 2, 3, generator=g),
            ("adversary", "action"): torch.randint(4, (n, 2), generator=g),
            ("next", "adversary", "observation"): torch.randn(n, 2, 3, generator=g),
        },
        batch_size=[n],
    )
    torch.manual_seed(0)
    model = GaussianWorldModel(
        3, 4, group="adversary", n_agents=2, discrete_actions=True, hidden_sizes=(8,)
    ).fit_normalizer(td)
    loss = CVaRNLLLoss(model)
    twins = TwinMetaOptimizer(loss, WeightedMeanWorst(0.5), per_agent=True, batch_size=32)
    assert list(twins.policy.names) == ["q_adversary_0", "q_adversary_1"]
    stats = twins.train_epoch(td, td)
    # The loss holds the per-agent mean levels the base twin trained with.
    assert loss.q.shape == (2,)
    used = torch.tensor([stats["q_adversary_0_mean"], stats["q_adversary_1_mean"]])
    torch.testing.assert_close(loss.q, used)
    assert 0.0 < stats["q_adversary_0_sample"] < 1.0
