"""Running a task through ``hydra.main`` in-process, with one-line user errors.

Everything that knows Hydra's internals lives here: its argument parser
(``hydra._internal.utils.get_args_parser``), that it reads ``sys.argv`` and
``HYDRA_FULL_ERROR``, that ``run_job`` catches ``Exception`` and that a failed run of a
multirun is announced on stderr by an "Error executing job with overrides" line. The CLI
(:mod:`torchrl_bv.cli`) and the trials of ``torchrl-bv tune``
(:func:`torchrl_bv.experiment.tune.run_train_trial`) run their tasks with :func:`run_hydra`.

Examples:
    >>> print(hydra_quote("runs/ll/seed=3,profile=smoke"))
    'runs/ll/seed=3,profile=smoke'
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = [
    "PROG",
    "JobLineFilter",
    "UserAbort",
    "check_flags",
    "guard",
    "hydra_quote",
    "run_hydra",
    "user_error_types",
]

PROG = "torchrl-bv"


def user_error_types() -> tuple[type[BaseException], ...]:
    """Exception classes that are the user's doing (printed as one line)."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from torchrl_bv.data import DatasetError
    from torchrl_bv.experiment.errors import ExperimentError
    from torchrl_bv.files import LockHeldError
    from torchrl_bv.trainers import CheckpointError, TrainingError

    # OSError: a path the user named cannot be created or read (permissions, a file in
    # the way, a missing parent, a full disk); HYDRA_FULL_ERROR=1 still shows the traceback.
    return (
        ExperimentError,
        HydraException,
        OmegaConfBaseException,
        OSError,
        LockHeldError,
        DatasetError,
        CheckpointError,
        TrainingError,  # MetaOptimizationError is one
    )


def hydra_quote(value: str, quote: str = "'") -> str:
    r"""``value`` as a quoted Hydra override value (any character allowed inside).

    Hydra escapes only the quote and the backslashes before a quote or at the end.

    Examples:
        >>> hydra_quote("runs/ll/seed=3,profile=smoke")
        "'runs/ll/seed=3,profile=smoke'"
        >>> print(hydra_quote("it's\\"))
        'it\'s\\'
        >>> print(hydra_quote("/my data", '"'))
        "/my data"
    """
    pattern = "(\\\\*)(" + re.escape(quote) + "|\\Z)"
    body = re.sub(pattern, lambda m: m.group(1) * 2 + ("\\" + quote if m.group(2) else ""), value)
    return f"{quote}{body}{quote}"


@contextlib.contextmanager
def _patched_argv_env(argv: list[str]) -> Iterator[None]:
    """Hydra reads ``sys.argv``; ``HYDRA_FULL_ERROR`` makes it raise so we format errors."""
    old_argv, old_env = sys.argv, os.environ.get("HYDRA_FULL_ERROR")
    sys.argv = argv
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        yield
    finally:
        sys.argv = old_argv
        if old_env is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = old_env


class UserAbort(BaseException):
    """Carries a user error of a single run past Hydra's ``run_job`` (which catches Exception).

    Hydra would otherwise print "Error executing job with overrides: ..." before our line.
    ``job`` names the failed run of a sweep.
    """

    def __init__(self, error: BaseException, job: str | None = None) -> None:
        super().__init__(str(error))
        self.error = error
        self.job = job


class JobLineFilter:
    r"""``sys.stderr`` of a sweep without Hydra's "Error executing job with overrides" line.

    A failed run of a multirun is re-raised by Hydra after that line; the CLI prints one
    line instead, naming the run (``job``) and the error.

    Examples:
        >>> import io
        >>> out = io.StringIO()
        >>> jobs = JobLineFilter(out)
        >>> _ = jobs.write("Error executing job with overrides: ['seed=1', 'resume=true']\n")
        >>> _ = jobs.write("kept\n")
        >>> jobs.job, out.getvalue()
        ('seed=1', 'kept\n')
    """

    PREFIX = "Error executing job with overrides: "

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self.job: str | None = None

    def write(self, text: str) -> int:
        """Writes ``text`` unless it is Hydra's line about a failed job (kept in ``job``)."""
        if text.startswith(self.PREFIX):
            overrides = text[len(self.PREFIX) :].strip().strip("[]").replace("'", "")
            kept = [o for o in overrides.split(", ") if not o.startswith("resume=")]
            self.job = " ".join(kept)
            return len(text)
        return self._stream.write(text)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def guard(task: Callable[[Any], Any], cfg: Any) -> Any:
    """Runs a task; in a sweep, a diverged run (exit status 3) is logged and the sweep goes on.

    In a single run a user error is wrapped in :class:`UserAbort`, so that it passes
    Hydra's ``run_job`` unprinted.
    """
    import logging

    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from torchrl_bv.experiment.errors import RunDivergedError

    try:
        return task(cfg)
    except user_error_types() as err:
        if HydraConfig.get().mode == RunMode.RUN:
            raise UserAbort(err) from err
        if getattr(err, "exit_status", None) == RunDivergedError.exit_status:
            logging.getLogger(PROG).warning("%s: %s", HydraConfig.get().runtime.output_dir, err)
            return None
        raise


def check_flags(command: str, args: Sequence[str]) -> None:
    """An unknown ``--option`` gets one line instead of Hydra's whole usage text."""
    from hydra._internal.utils import get_args_parser

    from torchrl_bv.experiment.errors import ConfigError

    _, unknown = get_args_parser().parse_known_args(list(args))
    for arg in unknown:
        if arg.startswith("-"):
            raise ConfigError(
                f"unknown option {arg!r}; settings are key=value overrides "
                f"(`{PROG} {command} --help` lists them)."
            )


def run_hydra(
    command: str,
    config_name: str,
    task: Callable[[Any], Any],
    args: Sequence[str],
    *,
    schemas: Callable[[], None] | None = None,
) -> int:
    """Runs ``task`` as ``hydra.main`` would for ``torchrl-bv COMMAND ARGS`` (in-process).

    The recipes' schemas and resolvers are registered first
    (:func:`~torchrl_bv.experiment.schema.register_schemas`). A user error of a run of a
    sweep is raised as :class:`UserAbort` naming the run; Hydra's own line about it is
    dropped from stderr.

    Args:
        command: the sub-command (the program name Hydra shows is ``torchrl-bv COMMAND``).
        config_name: the primary config of :mod:`torchrl_bv.recipes` (``train``, ...).
        task: the Hydra task, ``f(cfg)``.
        args: Hydra's command line (flags and overrides).
        schemas: registers more structured configs after the standard ones (e.g.
            ``mbrl``'s :func:`~torchrl_bv.experiment.mbrl_schema.register_mbrl_schema`).

    Returns:
        0 (errors are raised).
    """
    import hydra

    from torchrl_bv.experiment.evaluate_schema import register_evaluate_schema
    from torchrl_bv.experiment.rundir import register_resolvers
    from torchrl_bv.experiment.schema import register_schemas
    from torchrl_bv.recipes import SEARCH_PATH

    check_flags(command, args)
    register_schemas()
    register_evaluate_schema()
    register_resolvers()
    if schemas is not None:
        schemas()
    entry = hydra.main(config_path=SEARCH_PATH, config_name=config_name, version_base="1.3")(task)
    jobs = JobLineFilter(sys.stderr)
    with _patched_argv_env([f"{PROG} {command}", *args]), contextlib.redirect_stderr(jobs):
        try:
            entry()
        except user_error_types() as err:
            if jobs.job is None:
                raise
            raise UserAbort(err, job=f"run {jobs.job}") from err
    return 0
