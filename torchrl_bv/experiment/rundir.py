"""Layout of a run directory, atomic writes and the run-name resolver of the recipes.

A run directory holds::

    config.yaml          resolved configuration (written once the run has started training)
    .hydra/              Hydra's own record (overrides.yaml, config.yaml, hydra.yaml)
    logs/                torchrl CSVLogger scalars, one CSV per metric (step = epoch)
    checkpoints/         training state of the last completed epoch(s)
    results.json         test-split metrics, written last: its presence marks a finished run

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

import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from torchrl_bv.experiment.errors import RunDirectoryError

__all__ = ["RunDirectory", "atomic_write_text", "register_resolvers", "run_name"]

CONFIG_FILE = "config.yaml"
RESULTS_FILE = "results.json"
LOGS_DIR = "logs"
CHECKPOINTS_DIR = "checkpoints"


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Writes ``text`` to ``path`` through a temporary file and a rename (never half-written).

    Examples:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.txt"
        >>> atomic_write_text(p, "hello")
        >>> p.read_text()
        'hello'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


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

    def write_config(self, cfg: Any) -> None:
        """Saves the resolved configuration (a DictConfig or a plain dict)."""
        atomic_write_text(self.config_path, OmegaConf.to_yaml(cfg, resolve=True))

    def read_config(self) -> Any:
        """Loads the saved resolved configuration as a DictConfig."""
        try:
            return OmegaConf.load(self.config_path)
        except FileNotFoundError:
            raise RunDirectoryError(
                f"{self.path}: not a torchrl-bv run directory (no {CONFIG_FILE})."
            ) from None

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
