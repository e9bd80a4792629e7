"""Errors of the meta-optimisation loop, each with a one-line message."""

from __future__ import annotations

__all__ = ["MetaOptimizationError"]


class MetaOptimizationError(RuntimeError):
    """Training cannot go on: e.g. both twins produced NaN/inf in the same epoch.

    The message names the epoch and what was non-finite; the caller's last checkpoint is
    left untouched (:func:`torchrl_bv.trainers.fit` writes checkpoints only after a
    finished epoch).

    Examples:
        >>> raise MetaOptimizationError("epoch 3: both twins are non-finite")
        Traceback (most recent call last):
        ...
        torchrl_bv.meta.errors.MetaOptimizationError: epoch 3: both twins are non-finite
    """
