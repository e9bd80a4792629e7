"""Errors of the meta-optimisation loop, each with a one-line message."""

from __future__ import annotations

from torchrl_bv.trainers.errors import TrainingError

__all__ = ["MetaOptimizationError"]


class MetaOptimizationError(TrainingError):
    """Meta-optimisation cannot go on: e.g. every twin produced NaN/inf in the same round.

    A :class:`~torchrl_bv.trainers.TrainingError` (catch that one for any trainer). The
    message names the epoch and what was non-finite; the caller's last checkpoint is left
    untouched (:func:`torchrl_bv.trainers.fit` writes checkpoints only after a finished
    epoch). Training has diverged, so the CLI exits with :attr:`exit_status` (3), the
    status of a run whose finished model diverged.

    Examples:
        >>> raise MetaOptimizationError("epoch 3: every twin is non-finite")
        Traceback (most recent call last):
        ...
        torchrl_bv.meta.errors.MetaOptimizationError: epoch 3: every twin is non-finite
    """
