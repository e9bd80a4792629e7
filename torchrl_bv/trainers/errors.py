"""Errors of the training loop and its checkpoints, each with a one-line message."""

from __future__ import annotations

__all__ = ["CheckpointError"]


class CheckpointError(ValueError):
    """A checkpoint cannot be used: missing keys, corrupt file, or written by another run.

    The message names the file and what is wrong (e.g. which part of the run's fingerprint
    differs).

    Examples:
        >>> str(CheckpointError("run/checkpoints/last.pt: written by another recipe"))
        'run/checkpoints/last.pt: written by another recipe'
    """
