"""Errors caused by what a user typed or pointed at, reported by the CLI as one line."""

from __future__ import annotations

__all__ = ["ConfigError", "ExperimentError", "RunDirectoryError", "RunDivergedError"]


class ExperimentError(Exception):
    """Base class of the user errors of ``torchrl-bv`` (bad value, wrong directory, ...).

    The CLI prints ``str(error)`` on one line and exits with status 2, without a traceback.

    Examples:
        >>> err = ConfigError("meta_objective.w must be in [0, 1], got 1.5")
        >>> isinstance(err, ExperimentError), isinstance(err, ValueError)
        (True, True)
    """


class ConfigError(ExperimentError, ValueError):
    """A configuration value is invalid (the message names the key and what was expected)."""


class RunDirectoryError(ExperimentError):
    """A run or sweep directory cannot be used as asked (finished, foreign, unreadable)."""


class RunDivergedError(ExperimentError):
    """Training diverged: the run finished, but its model is worse than knowing nothing.

    ``results.json`` is written (with ``divergence.diverged: true``) before this is raised;
    the CLI prints the message on one line and exits with status :attr:`exit_status` (3),
    so scripts can tell a diverged run (3) from a user error (2) and a success (0). In a
    sweep it is only logged, and the other runs go on.
    """

    exit_status = 3
