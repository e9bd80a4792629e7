"""Layout of a run directory, its lock, and the run-name resolver of the recipes.

A run directory holds::

    config.yaml          resolved configuration (written once the run has started training)
    .hydra/              Hydra's record (overrides.yaml, config.yaml, hydra.yaml), written by
                         the run once it holds the lock
    logs/                torchrl CSVLogger scalars, one CSV per metric (step = epoch)
    checkpoints/         training state of the last completed epoch(s)
    results.json         test-split metrics, written last: its presence marks a finished run
    .lock                held (``flock``) by the process training here, naming it

Only the holder of :meth:`RunDirectory.lock` writes to a run directory, so two ``train``
commands (or a ``resume=true`` while the run is still going) cannot interleave their logs;
temporary files a killed holder left are removed by the next one
(:meth:`RunDirectory.remove_leftovers`).

Examples:
    >>> import tempfile
    >>> rd = RunDirectory(tempfile.mkdtemp())
    >>> rd.is_finished()
    False
    >>> rd.write_results({"test_nll_mean": 1.5})
    >>> rd.is_finished(), rd.read_results()["test_nll_mean"]
    (True, 1.5)
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchrl_bv.experiment.errors import RunDirectoryError
from torchrl_bv.files import atomic_write_text, exclusive_lock, remove_temp_files
from torchrl_bv.names import (  # noqa: F401  (re-exported: the run directory's layout)
    CHECKPOINTS_DIR,
    CONFIG_FILE,
    LOGS_DIR,
    RESULTS_FILE,
    TEST_META_OBJECTIVE,
)

__all__ = ["RunDirectory", "register_resolvers", "run_name"]

LOCK_FILE = ".lock"
HYDRA_RECORD = ".hydra"


def run_name(override_dirname: str) -> str:
    """Directory name of a run from Hydra's ``override_dirname`` (``"default"`` when empty).

    Path separators and characters that shells or file systems dislike become ``_``.

    Examples:
        >>> run_name("")
        'default'
        >>> run_name("meta_objective.w=0.5,seed=3")
        'meta_objective.w=0.5,seed=3'
        >>> run_name("dataset.path=/data/ll")
        'dataset.path=_data_ll'
    """
    if not override_dirname:
        return "default"
    return re.sub(r"[^A-Za-z0-9=,._+\-]", "_", override_dirname)


def register_resolvers() -> None:
    """Registers the ``bv_run_name`` OmegaConf resolver used by ``train.yaml`` (idempotent).

    Examples:
        >>> register_resolvers()
        >>> from omegaconf import OmegaConf
        >>> OmegaConf.create({"d": "${bv_run_name:''}"}).d
        'default'
    """
    if not OmegaConf.has_resolver("bv_run_name"):
        OmegaConf.register_new_resolver("bv_run_name", run_name)


def _finite(obj: Any, where: str) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _finite(v, f"{where}.{k}" if where else str(k))
    elif isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"results entry {where} is not finite ({obj}).")


class RunDirectory:
    """Paths and state of one run directory.

    Args:
        path (str or PathLike): the run directory (need not exist yet).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)

    @property
    def config_path(self) -> Path:
        """The resolved configuration of the run."""
        return self.path / CONFIG_FILE

    @property
    def results_path(self) -> Path:
        """The test-split metrics; present only in a finished run."""
        return self.path / RESULTS_FILE

    @property
    def logs_dir(self) -> Path:
        """Where the CSV logger writes (``logs/<exp_name>/scalars/*.csv``)."""
        return self.path / LOGS_DIR

    @property
    def checkpoint_dir(self) -> Path:
        """Training checkpoints."""
        return self.path / CHECKPOINTS_DIR

    def is_finished(self) -> bool:
        """Whether ``results.json`` exists."""
        return self.results_path.is_file()

    def has_started(self) -> bool:
        """Whether training began here (a resolved config, logs or checkpoints exist)."""
        return (
            self.config_path.is_file()
            or self.checkpoint_dir.is_dir()
            and any(self.checkpoint_dir.iterdir())
        )

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Holds the run directory's exclusive lock (created with the directory if needed).

        Raises:
            LockHeldError: another live process trains in this directory (the message
                names its pid, host and start time).
        """
        self.path.mkdir(parents=True, exist_ok=True)
        with exclusive_lock(self.path / LOCK_FILE, what=f"run directory {self.path}"):
            yield

    def remove_leftovers(self) -> list[Path]:
        """Removes the temporary files of writes a killed run did not finish.

        Call it while holding :meth:`lock`. Returns the removed paths.
        """
        folders = [
            self.path,
            self.path / HYDRA_RECORD,
            self.checkpoint_dir,
            *self.logs_dir.glob("*/scalars"),
        ]
        return [p for folder in folders for p in remove_temp_files(folder)]

    def write_config(self, cfg: Any) -> None:
        """Saves the resolved configuration (a DictConfig or a plain dict)."""
        atomic_write_text(self.config_path, OmegaConf.to_yaml(cfg, resolve=True))

    def read_config(self) -> Any:
        """Loads the saved resolved configuration as a DictConfig."""
        try:
            cfg = OmegaConf.load(self.config_path)
        except FileNotFoundError:
            raise RunDirectoryError(
                f"{self.path}: not a torchrl-bv run directory (no {CONFIG_FILE})."
            ) from None
        except Exception as err:  # the YAML parser's errors of every kind
            reason = " ".join(str(err).split())
            raise RunDirectoryError(
                f"{self.config_path}: not readable YAML ({reason}); restore it or start the "
                "run afresh in another directory."
            ) from None
        if not isinstance(cfg, DictConfig):
            raise RunDirectoryError(
                f"{self.config_path}: expected a mapping of the run's settings, got "
                f"{type(cfg).__name__}; restore it or start the run afresh in another directory."
            )
        return cfg

    def write_results(self, results: dict[str, Any]) -> None:
        """Writes ``results.json`` atomically; refuses non-finite numbers."""
        _finite(results, "")
        atomic_write_text(self.results_path, json.dumps(results, indent=2, sort_keys=True) + "\n")

    def read_results(self) -> dict[str, Any]:
        """Loads ``results.json``."""
        try:
            return json.loads(self.results_path.read_text())
        except FileNotFoundError:
            raise RunDirectoryError(f"{self.path}: unfinished run (no {RESULTS_FILE}).") from None
        except json.JSONDecodeError as err:
            raise RunDirectoryError(f"{self.results_path}: not valid JSON ({err}).") from None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r})"
