"""A user's own TorchRL model, through DistributionWorldModel, end to end."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import (
    NormalParamExtractor,
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
)
from tmomentum.optimizers import TAdam as RefTAdam
from torch import nn
from torchrl.modules import MLP
from torchrl.modules.distributions import IndependentNormal

from torchrl_bv.meta import BetaMetaPolicy, OpenLoopNLL, TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.modules import (
    DistributionWorldModel,
    GaussianWorldModel,
    ProbabilisticWorldModel,
    check_world_model,
)
from torchrl_bv.objectives import IDMOLoss, MeanNLLLoss, SPMOLoss, WorstNLLLoss

OBS, ACT = 2, 1


def torchrl_model(seed: int = 0) -> DistributionWorldModel:
    """The model of the issue: torchrl MLP + NormalParamExtractor + IndependentNormal."""
    torch.manual_seed(seed)
    mlp = TensorDictModule(
        MLP(in_features=OBS + ACT, out_features=2 * OBS, num_cells=[16]),
        in_keys=["observation", "action"],
        out_keys=["params"],
    )
    split = TensorDictModule(NormalParamExtractor(), in_keys=["params"], out_keys=["loc", "scale"])
    head = ProbabilisticTensorDictModule(
        in_keys=["loc", "scale"],
        out_keys=[("next", "observation")],
        distribution_class=IndependentNormal,
    )
    return DistributionWorldModel(ProbabilisticTensorDictSequential(mlp, split, head))


def transitions(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, OBS, generator=g), torch.randn(n, ACT, generator=g)
    nxt = 0.9 * obs + 0.3 * act + 0.1 * torch.randn(n, OBS, generator=g)
    return TensorDict(observation=obs, action=act, next={"observation": nxt}, batch_size=[n])


def reference_nll(model: DistributionWorldModel, td: TensorDict) -> torch.Tensor:
    """Slow reference: the Gaussian NLL from the module's own loc/scale, by the formula."""
    out = model.module[:-1](td.clone())  # mlp + split write loc/scale
    loc, scale = out["loc"], out["scale"]
    z = (td["next", "observation"] - loc) / scale
    return (0.5 * z**2 + scale.log() + 0.5 * math.log(2 * math.pi)).sum(-1)


def test_the_adapter_implements_the_protocol_and_the_losses_accept_it():
    model = torchrl_model()
    assert isinstance(model, ProbabilisticWorldModel)
    check_world_model(model)
    td = transitions(12)
    torch.testing.assert_close(-model.agent_log_prob(td).squeeze(-1), reference_nll(model, td))


def test_a_bare_torchrl_module_is_refused_in_one_line():
    raw = torchrl_model().module
    with pytest.raises(ValueError, match="DistributionWorldModel") as err:
        MeanNLLLoss(raw)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("cls", "kwargs"),
    [
        (MeanNLLLoss, {}),
        (WorstNLLLoss, {}),
        (IDMOLoss, {"alpha": 0.3}),
        (SPMOLoss, {"alpha": 0.3, "beta": 0.1}),
    ],
)
def test_losses_on_a_torchrl_model_equal_the_formulas(cls, kwargs):
    model, td = torchrl_model(), transitions(16)
    out = cls(model, **kwargs)(td)
    nll = reference_nll(model, td).detach()
    shifted = nll - nll.min()
    mean, worst = shifted.mean(), shifted.max()
    alpha, beta = kwargs.get("alpha", 0.0), kwargs.get("beta", 0.0)
    expected = {
        MeanNLLLoss: mean,
        WorstNLLLoss: worst,
        IDMOLoss: mean + alpha * worst,
        SPMOLoss: max(mean, alpha * worst) + beta * (mean + alpha * worst),
    }[cls]
    torch.testing.assert_close(out["loss_nll"].detach(), expected)
    out["loss_nll"].backward()
    assert all(p.grad is not None for p in model.parameters())


def test_masked_padding_with_nan_does_not_reach_the_gradient():
    model, td = torchrl_model(), transitions(8)
    td["mask"] = torch.tensor([True] * 6 + [False] * 2)
    td["next", "observation"][6:] = torch.nan
    loss = IDMOLoss(model, alpha=0.5)
    loss(td)["loss_nll"].backward()
    reference = copy.deepcopy(model)
    IDMOLoss(reference, alpha=0.5)(td[:6].exclude("mask"))["loss_nll"].backward()
    for p, q in zip(model.parameters(), reference.parameters()):
        torch.testing.assert_close(p.grad, q.grad)


def test_open_loop_nll_rolls_the_torchrl_model_out():
    model = torchrl_model()
    windows = torch.stack([transitions(3, seed=s) for s in range(4)])  # [K=4, L=3]
    # Hand rollout, H = 3: two steps of the distribution mean, then the NLL of the third
    # recorded target.
    with torch.no_grad():
        state = windows[:, 0]["observation"]
        for j in range(2):
            step = windows[:, j].clone()
            step["observation"] = state
            state = model.get_dist(step).mean
        last = windows[:, 2].clone()
        last["observation"] = state
        nll = reference_nll(model, last)
    raw = OpenLoopNLL(horizon=3, shift="none")(model, windows)
    assert raw == pytest.approx(float(nll.mean()), rel=1e-5)
    shifted = OpenLoopNLL(horizon=3)(model, windows)  # the paper's utopia-shifted form
    assert shifted == pytest.approx(float(nll.mean() - nll.min()), rel=1e-4, abs=1e-5)


def test_twins_train_a_torchrl_model_like_two_sequential_trainings():
    train, val = transitions(96), transitions(32, seed=1)
    model = torchrl_model()
    reference = [copy.deepcopy(model), copy.deepcopy(model)]
    policy = BetaMetaPolicy({"alpha": (0.0, 1.0)})
    meta = WeightedMeanWorst(0.5)
    twins = TwinMetaOptimizer(
        IDMOLoss(model), meta, policy=policy, lr=3e-3, batch_size=32, meta_lr=0.0
    )
    assert twins.vectorize == "VmapTwins"
    state = twins.generator.get_state()
    stats = twins.train_epoch(train, val)
    gen = torch.Generator().set_state(state)
    alphas = [policy.mean().detach()[0], policy.sample(generator=gen)[0]]
    batches = train[torch.randperm(96, generator=gen)].split(32)
    for net, alpha in zip(reference, alphas):
        loss, optimizer = IDMOLoss(net), RefTAdam(net.parameters(), lr=3e-3)
        for batch in batches:
            optimizer.zero_grad()
            loss.objective(-net.agent_log_prob(batch), None, alpha).backward()
            optimizer.step()
    assert stats["meta_base"] == pytest.approx(meta(reference[0], val), rel=1e-5)
    assert stats["meta_sample"] == pytest.approx(meta(reference[1], val), rel=1e-5)
    winner = reference[int(stats["winner_sample"])]
    for p, q in zip(model.parameters(), winner.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("vectorize", ["batched", "vmap"])
def test_twins_keep_a_float64_model_in_float64(vectorize):
    torch.manual_seed(0)
    data = transitions(64).to(torch.float64)
    model = GaussianWorldModel(OBS, ACT, hidden_sizes=(8,)).to(torch.float64)
    model.fit_normalizer(data)
    twins = TwinMetaOptimizer(
        IDMOLoss(model), WeightedMeanWorst(0.5), lr=1e-3, batch_size=32, vectorize=vectorize
    )
    stats = twins.train_epoch(data, data)
    assert math.isfinite(stats["meta_base"])
    assert all(p.dtype == torch.float64 for p in twins.twins.parameters())
    assert all(p.dtype == torch.float64 for p in model.parameters())


def test_a_module_without_get_dist_is_refused():
    with pytest.raises(ValueError, match="get_dist"):
        DistributionWorldModel(nn.Linear(2, 2))
