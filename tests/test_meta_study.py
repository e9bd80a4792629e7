"""The meta-objective steers alpha: w = 1 (worst validation NLL) wants more worst-case weight
than w = 0 (mean validation NLL) on data with heavy-tailed noise.

These runs score the raw NLL (``shift="none"``). With the default utopia shift, w = 0 is
``mean - min`` rather than the mean, which here also rewards the wider predictions of a
larger alpha, and the gap to w = 1 becomes too small to test per seed (measured with the
0.1 policy form: final alpha at w = 0 about 0.70 instead of 0.43, w = 1 about 0.82 in
both)."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_bv.meta import TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import IDMOLoss


def _heavy_tailed(n, seed):
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 2, generator=g), torch.randn(n, 1, generator=g)
    # Gaussian over a uniform scale: a heavy-tailed (slash-distributed) noise.
    noise = torch.randn(n, 2, generator=g) / torch.rand(n, 1, generator=g).clamp_min(0.02)
    nxt = TensorDict(observation=0.8 * obs + 0.3 * act + 0.05 * noise, batch_size=[n])
    return TensorDict(observation=obs, action=act, next=nxt, batch_size=[n])


def _final_alpha(w, seed, train, val, epochs):
    torch.manual_seed(seed)
    model = GaussianWorldModel(2, 1, hidden_sizes=(16,)).fit_normalizer(train)
    twins = TwinMetaOptimizer(
        IDMOLoss(model),
        WeightedMeanWorst(w, shift="none"),
        lr=3e-3,
        meta_lr=3e-4,
        batch_size=32,
        seed=seed,
    )
    for _ in range(epochs):
        twins.train_epoch(train, val)
    return float(twins.policy.mean().detach())


def _study(seeds, n, epochs):
    train, val = _heavy_tailed(n, 0), _heavy_tailed(n // 3, 1)
    return {w: [_final_alpha(w, s, train, val, epochs) for s in seeds] for w in (0.0, 1.0)}


def test_worst_case_meta_objective_raises_alpha_over_mean_objective():
    alphas = _study(seeds=range(3), n=256, epochs=40)
    for low, high in zip(alphas[0.0], alphas[1.0]):
        assert high > low + 0.05, alphas
    assert sum(alphas[1.0]) / 3 > sum(alphas[0.0]) / 3 + 0.15, alphas


@pytest.mark.slow
def test_worst_case_meta_objective_raises_alpha_over_mean_objective_long():
    alphas = _study(seeds=range(10), n=512, epochs=60)
    assert min(alphas[1.0]) > max(alphas[0.0]), alphas
