"""Errors caused by what a user typed or pointed at, reported by the CLI as one line."""

from __future__ import annotations

__all__ = ["ConfigError", "ExperimentError", "RunDirectoryError"]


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
