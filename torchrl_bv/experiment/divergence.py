"""Detection of a diverged run: a final model worse than a predictor that knows nothing.

**The reference.** The world model's target normaliser is the diagonal Gaussian of the
training targets (their per-feature mean and standard deviation). Predicting it for every
state and action is the best a model can do that ignores its inputs; its validation NLL
``R`` (:meth:`~torchrl_bv.modules.GaussianWorldModel.marginal_log_prob`) is what a model
that learned nothing reaches. An untrained network starts near it too, because its output
is read in the normalised target space, where mean 0 and log-std 0 are that Gaussian.

**The bound.** A run has diverged when the final validation mean NLL (the last epoch's
``val_nll_mean``) is not finite, or is above ``R + 10 nats x D`` (``D`` target dimensions
per agent), or when a test metric is not finite. Being 10 nats per dimension worse than
``R`` means, for example, predicting every target about 4.5 standard deviations off
(``z**2 / 2 = 10``) or with a standard deviation ``e**10`` (22,000) times too small: no
model that trained normally is that bad, and a blown-up one is far beyond it. Measured on
the small datasets of the tests (2 epochs, ``profile=smoke``): LunarLander ``R = -18.8``
(bound 61), models at ``optimizer.lr=1e-4`` -17.9 (not yet better than ``R``, and still 79
nats below the bound); predator-prey ``R = -15.9`` (bound 144), models -14.1. With
``optimizer.lr=1e2`` the final validation NLL is 1e3 to 3e10; from ``1e3`` on the loss
usually turns NaN during training, which stops it with the same exit status.

The verdict is stored in ``results.json`` as ``divergence``; a diverged single run then
ends with one line and exit status 3 (:class:`~torchrl_bv.experiment.errors.RunDivergedError`),
and ``torchrl-bv report`` lists it apart.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from torchrl_bv.experiment.errors import RunDivergedError
from torchrl_bv.meta import LOG_KEYS, nll_statistics

__all__ = ["MARGIN_NATS_PER_DIM", "check_divergence", "reference_nll", "report_divergence"]

MARGIN_NATS_PER_DIM = 10.0


class _Marginal(nn.Module):
    """A "model" whose log-likelihood is the world model's target-normaliser Gaussian."""

    def __init__(self, world_model: nn.Module) -> None:
        super().__init__()
        self.world_model = world_model

    def agent_log_prob(self, tensordict: TensorDictBase) -> torch.Tensor:
        return self.world_model.marginal_log_prob(tensordict)

    def agent_mask(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        return self.world_model.agent_mask(tensordict)


def reference_nll(world_model: nn.Module, data: TensorDictBase) -> float:
    """Mean raw NLL of ``data`` under the training targets' Gaussian (module docstring).

    Per agent, then averaged over agents, like ``val_nll_mean``
    (:func:`~torchrl_bv.meta.nll_statistics`; no utopia shift).
    """
    with torch.no_grad():
        mean, _ = nll_statistics(_Marginal(world_model), data)
    return float(mean.mean())


def _finite_or_none(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def check_divergence(
    world_model: nn.Module,
    validation: TensorDictBase,
    history: Sequence[Mapping[str, float]],
    test: Mapping[str, float | None],
) -> dict[str, Any]:
    """The divergence verdict of a finished run, as stored in ``results.json``.

    Args:
        world_model: the trained model (a :class:`~torchrl_bv.modules.GaussianWorldModel`
            or :class:`~torchrl_bv.modules.MultiGroupWorldModel`).
        validation: the validation split.
        history: the per-epoch statistics :func:`~torchrl_bv.trainers.fit` returned.
        test: the test metrics of the final model.

    Returns:
        ``diverged`` (bool), ``reason`` (str or None), ``epoch`` and ``val_nll_mean`` of the
        last epoch, ``reference_nll``, ``margin_nats_per_dim``, ``target_dim`` and ``bound``.
    """
    target_dim = max(m.observation_dim for m in world_model.submodels())
    reference = reference_nll(world_model, validation)
    bound = reference + MARGIN_NATS_PER_DIM * target_dim
    last = history[-1]
    val = float(last.get(LOG_KEYS.val_nll_mean, math.nan))
    epoch = int(last.get(LOG_KEYS.epoch, len(history) - 1))
    reason = None
    if not math.isfinite(val):
        reason = f"the validation NLL of epoch {epoch} is {val}"
    elif val > bound:
        reason = (
            f"the validation NLL of epoch {epoch} is {val:.4g}, above the bound {bound:.4g} "
            f"(reference {reference:.4g} + {MARGIN_NATS_PER_DIM:g} nats x {target_dim} "
            "target dims)"
        )
    else:
        bad = sorted(k for k, v in test.items() if v is not None and not math.isfinite(v))
        if bad:
            reason = f"the test metric {bad[0]} is {test[bad[0]]}"
    return {
        "diverged": reason is not None,
        "reason": reason,
        "epoch": epoch,
        "val_nll_mean": _finite_or_none(val),
        "reference_nll": reference,
        "margin_nats_per_dim": MARGIN_NATS_PER_DIM,
        "target_dim": target_dim,
        "bound": bound,
    }


def report_divergence(run_dir: Any, results: Mapping[str, Any]) -> None:
    """Raises :class:`RunDivergedError` when ``results`` records a diverged run.

    Raises:
        RunDivergedError: one line naming the run directory, the reason and a remedy.
    """
    divergence = results.get("divergence") or {}
    if divergence.get("diverged"):
        raise RunDivergedError(
            f"{run_dir.path}: training diverged: {divergence.get('reason')}; results.json "
            "records it (divergence.diverged); try a smaller optimizer.lr."
        )
