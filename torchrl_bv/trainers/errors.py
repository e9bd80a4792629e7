"""Errors of the training loop and its checkpoints, each with a one-line message."""

from __future__ import annotations

__all__ = ["CheckpointError", "TrainingError"]


class CheckpointError(ValueError):
    """A checkpoint cannot be used: missing keys, corrupt file, or written by another run.

    The message names the file and what is wrong (e.g. which part of the run's fingerprint
    differs).

    Examples:
        >>> str(CheckpointError("run/checkpoints/last.pt: written by another recipe"))
        'run/checkpoints/last.pt: written by another recipe'
    """


class TrainingError(RuntimeError):
    """Training cannot go on: e.g. the training loss became NaN/inf.

    Raised by any :class:`~torchrl_bv.trainers.EpochTrainer` (the fixed-alpha trainer
    raises it directly, the twins its subclass
    :class:`~torchrl_bv.meta.MetaOptimizationError`). The message names the epoch and what
    was non-finite; the caller's last checkpoint is left untouched
    (:func:`torchrl_bv.trainers.fit` writes checkpoints only after a finished epoch).
    Training has diverged, so the CLI exits with :attr:`exit_status` (3), the status of a
    run whose finished model diverged.

    Examples:
        >>> raise TrainingError("epoch 3: the training loss became NaN/inf")
        Traceback (most recent call last):
        ...
        torchrl_bv.trainers.errors.TrainingError: epoch 3: the training loss became NaN/inf
    """

    exit_status = 3
