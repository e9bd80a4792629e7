"""Reading finished (or running) runs back from disk: config, CSV logs and results.json."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from torchrl_bv.experiment.errors import RunDirectoryError
from torchrl_bv.experiment.rundir import CONFIG_FILE, LOGS_DIR, RESULTS_FILE

__all__ = ["DEFAULT_META_LR", "RunRecord", "find_runs", "load_run", "read_scalar_csv"]

# The recipes' meta lr (train.yaml): runs at another value form conditions of their own.
DEFAULT_META_LR = 1.0e-4


def read_scalar_csv(path: str | Path) -> dict[int, float]:
    r"""Reads one torchrl ``CSVLogger`` scalar file (``step,value`` lines, no header).

    A resumed run appends to the same file, so a step may appear twice: the last line wins.

    Examples:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "alpha_mean.csv"
        >>> _ = p.write_text("0,0.5\n1,0.4\n1,0.45\n")
        >>> read_scalar_csv(p)
        {0: 0.5, 1: 0.45}
    """
    values: dict[int, float] = {}
    with open(path, newline="") as f:
        for lineno, row in enumerate(csv.reader(f), start=1):
            if not row:
                continue
            try:
                step, value = int(float(row[0])), float(row[1])
            except (ValueError, IndexError):
                raise RunDirectoryError(
                    f"{path}:{lineno}: expected 'step,value', got {','.join(row)!r}."
                ) from None
            values[step] = value
    return dict(sorted(values.items()))


def _setting(meta_objective: dict[str, Any]) -> str:
    """Short label of the meta-objective: ``w=0.5``, ``H=10`` or the class name."""
    target = str(meta_objective.get("_target_", ""))
    if "w" in meta_objective:
        return f"w={float(meta_objective['w']):g}"
    if "horizon" in meta_objective:
        return f"H={int(meta_objective['horizon'])}"
    return target.rsplit(".", 1)[-1] or "-"


@dataclass
class RunRecord:
    """One run as the report sees it.

    Attributes:
        path (Path): the run directory.
        env (str): environment id (``lunar_lander``, ``predator_prey``).
        method (str): the condition's method label: the recipe's (``Mean``, ``SPMO+MO``,
            ...), with the fixed alpha of a fixed-alpha run (``SPMO alpha=0.3``) and a
            meta lr other than the recipes' default (``SPMO+MO frozen`` for 0,
            ``SPMO+MO meta-lr=0.001``), so that such runs form conditions of their own.
        meta (bool): whether alpha was meta-optimised.
        setting (str): meta-objective label (``w=0.5``, ``H=10``).
        meta_objective (dict): the meta-objective node of the config.
        seed (int): the run's seed.
        scalars (dict): metric name -> {epoch: value}.
        results (dict or None): ``results.json`` (None while unfinished).
        family (str): the recipe's method label (``SPMO``, ``SPMO+MO``).
        alpha (float or None): the fixed alpha of a fixed-alpha run of a loss that has one.
        val_objectives (dict): the run's tracked validation objectives (config nodes).
    """

    path: Path
    env: str
    method: str
    meta: bool
    setting: str
    meta_objective: dict[str, Any]
    seed: int
    scalars: dict[str, dict[int, float]] = field(default_factory=dict)
    results: dict[str, Any] | None = None
    family: str = ""
    alpha: float | None = None
    val_objectives: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.family = self.family or self.method

    @property
    def w(self) -> float | None:
        """The weight ``w`` of a weighted meta-objective (None otherwise)."""
        w = self.meta_objective.get("w")
        return None if w is None else float(w)

    def last(self, name: str, last_epochs: int) -> list[float]:
        """The values of ``name`` over the final ``last_epochs`` logged epochs."""
        series = self.scalars.get(name, {})
        return [series[k] for k in sorted(series)[-last_epochs:]]

    @property
    def divergence(self) -> dict[str, Any] | None:
        """The ``divergence`` verdict of ``results.json`` when the run diverged, else None."""
        verdict = (self.results or {}).get("divergence")
        return verdict if isinstance(verdict, dict) and verdict.get("diverged") else None

    def test_metric(self, name: str) -> float:
        """A test-split metric of ``results.json`` (NaN when absent)."""
        if self.results is None:
            return math.nan
        value = self.results.get("test", {}).get(name)
        return math.nan if value is None else float(value)


def load_run(path: str | Path) -> RunRecord:
    """Loads one run directory (its ``config.yaml``, CSV logs and ``results.json``)."""
    path = Path(path)
    cfg_file = path / CONFIG_FILE
    try:
        cfg = OmegaConf.to_container(OmegaConf.load(cfg_file), resolve=False)
    except FileNotFoundError:
        raise RunDirectoryError(f"{path}: not a run directory (no {CONFIG_FILE}).") from None
    except Exception as err:  # yaml errors of every kind
        raise RunDirectoryError(f"{cfg_file}: unreadable ({err}).") from None
    assert isinstance(cfg, dict)
    try:
        method = cfg["method"]
        family, meta = str(method["label"]), bool(method["meta"])
        alpha = (cfg.get("loss") or {}).get("alpha")
        alpha = None if meta or alpha is None else float(alpha)
        meta_lr = float(((cfg.get("meta") or {}).get("optimizer") or {}).get("lr", DEFAULT_META_LR))
        label = family
        if alpha is not None:
            label = f"{family} alpha={alpha:g}"
        elif meta and meta_lr == 0.0:
            label = f"{family} frozen"
        elif meta and meta_lr != DEFAULT_META_LR:
            label = f"{family} meta-lr={meta_lr:g}"
        record = RunRecord(
            path=path,
            env=str(cfg["env"]),
            method=label,
            meta=meta,
            setting=_setting(cfg.get("meta_objective") or {}),
            meta_objective=dict(cfg.get("meta_objective") or {}),
            seed=int(cfg["seed"]),
            family=family,
            alpha=alpha,
            val_objectives={str(k): dict(v) for k, v in (cfg.get("val_objectives") or {}).items()},
        )
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise RunDirectoryError(f"{cfg_file}: not a torchrl-bv run config ({err}).") from None
    for csv_file in sorted((path / LOGS_DIR).rglob("scalars/*.csv")):
        record.scalars[csv_file.stem] = read_scalar_csv(csv_file)
    results_file = path / RESULTS_FILE
    if results_file.is_file():
        try:
            record.results = json.loads(results_file.read_text())
        except json.JSONDecodeError as err:
            raise RunDirectoryError(f"{results_file}: not valid JSON ({err}).") from None
    return record


def find_runs(directory: str | Path) -> list[RunRecord]:
    """Every run below ``directory`` (itself a run, or a sweep holding runs), sorted by path.

    Examples:
        >>> import tempfile
        >>> find_runs(tempfile.mkdtemp())  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_bv.experiment.errors.RunDirectoryError: ...: no torchrl-bv run found ...
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise RunDirectoryError(f"{directory}: no such directory.")
    if (directory / CONFIG_FILE).is_file():
        return [load_run(directory)]
    runs = [
        load_run(p.parent) for p in sorted(directory.rglob(CONFIG_FILE)) if ".hydra" not in p.parts
    ]
    if not runs:
        raise RunDirectoryError(
            f"{directory}: no torchrl-bv run found (no {CONFIG_FILE} in it or below it)."
        )
    return runs
