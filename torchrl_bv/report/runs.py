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

__all__ = [
    "DEFAULT_META_LR",
    "NOT_THE_EXPERIMENT",
    "RunRecord",
    "experiment_settings",
    "find_runs",
    "load_run",
    "read_scalar_csv",
]

# The recipes' meta lr (train.yaml): runs at another value form conditions of their own.
DEFAULT_META_LR = 1.0e-4

# Keys of a run's config.yaml (dotted, a key covers the node below it) that do not change
# the experiment, so runs that differ only in them are pooled as seeds of one condition.
# Every other key is part of the condition, see :func:`experiment_settings`.
NOT_THE_EXPERIMENT: tuple[str, ...] = (
    "seed",  # what a condition pools over
    "resume",  # continuing a killed run reproduces the uninterrupted one
    "threads",  # torch intra-op threads: speed only
    "train.progress",  # the progress bar
    "train.checkpoint_every",  # how often training state is saved (a resumed run is the same)
    "dataset.cache_dir",  # where a collected dataset is cached: its name holds what made it
    "dataset.keyboard",  # the window of `collect ... operator=keyboard`, unused by train
    "val_objectives",  # extra validation scores, logged only (own seeds, no training effect)
    "population",  # {} in every run (a population's members record their own loss values)
    "logger",  # loggers beside the CSV one, which every run writes: the numbers are the same
)
# ``device`` and ``train.compile`` are part of the experiment (their arithmetic is not
# bitwise the CPU's, eager's). There is no output path: the run directory is Hydra's,
# outside config.yaml. ``split.seed`` follows ``seed`` unless
# overridden: it is left out when equal to the run's seed. Keys the run does not use are
# left out too: ``meta.*`` of a fixed-alpha run, and of a meta-optimised run the loss
# coefficients its meta-policy draws (``loss.alpha``, or the names of ``meta.policy.ranges``).


def _hashable(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_hashable(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((str(k), _hashable(v)) for k, v in value.items()))
    return value


def _flatten(node: Any, prefix: str, out: dict[str, Any]) -> None:
    if isinstance(node, dict) and node:
        for key, value in node.items():
            _flatten(value, f"{prefix}.{key}" if prefix else str(key), out)
    elif prefix:
        out[prefix] = _hashable(node)


def _drawn_coefficients(cfg: dict[str, Any]) -> list[str]:
    """The loss coefficients a meta-optimised run draws from its meta-policy."""
    ranges = ((cfg.get("meta") or {}).get("policy") or {}).get("ranges")
    return [str(k) for k in ranges] if isinstance(ranges, dict) and ranges else ["alpha"]


def experiment_settings(cfg: dict[str, Any]) -> dict[str, Any]:
    """What defines a run's experiment: its config, flattened, minus the seed and the rest.

    Args:
        cfg (dict): the run's resolved ``config.yaml`` as a plain container.

    Returns:
        dotted key -> value (lists as tuples), without the keys of
        :data:`NOT_THE_EXPERIMENT`, ``split.seed`` when it equals ``seed``, and the keys the
        run does not use (``meta.*`` of a fixed-alpha run, the drawn loss coefficients of a
        meta-optimised one). Two runs are seeds of one condition when these are equal.

    Examples:
        >>> cfg = {"seed": 3, "split": {"seed": 3, "by": "episode"}, "train": {"epochs": 5,
        ...        "progress": False}, "method": {"meta": False}, "meta": {"per_agent": True},
        ...        "model": {"hidden_sizes": [200, 200]}}
        >>> for key, value in sorted(experiment_settings(cfg).items()):  # no seed, split.seed,
        ...     print(key, value)  # progress bar nor meta (a fixed-alpha run)
        method.meta False
        model.hidden_sizes (200, 200)
        split.by episode
        train.epochs 5
    """
    flat: dict[str, Any] = {}
    _flatten(cfg, "", flat)
    meta = bool((cfg.get("method") or {}).get("meta"))
    unused = list(NOT_THE_EXPERIMENT)
    if meta:
        unused += [f"loss.{name}" for name in _drawn_coefficients(cfg)]
    else:
        unused.append("meta")
    if "split.seed" in flat and "seed" in flat and flat["split.seed"] == flat["seed"]:
        unused.append("split.seed")
    return {
        k: v for k, v in flat.items() if not any(k == u or k.startswith(u + ".") for u in unused)
    }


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
        settings (dict): :func:`experiment_settings` of its config: runs with equal
            settings (and environment, method and meta-objective) are one condition.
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
    settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.family = self.family or self.method

    def applies(self, key: str) -> bool:
        """Whether a settings key means something for this run (``meta.*`` only with meta)."""
        if key == "meta" or key.startswith("meta."):
            return self.meta
        if self.meta and key.startswith("loss."):
            return key.split(".")[1] not in self.drawn_coefficients
        return True

    @property
    def drawn_coefficients(self) -> list[str]:
        """Loss coefficients drawn by the meta-policy of a meta-optimised run (else [])."""
        names = {k.split(".")[3] for k in self.settings if k.startswith("meta.policy.ranges.")}
        return sorted(names) if names else (["alpha"] if self.meta else [])

    @property
    def grid_signature(self) -> tuple:
        """The settings a fixed-alpha grid and a meta-optimised run must share to be compared.

        Everything but the meta-optimisation (``method.label``, ``method.meta``, ``meta.*``),
        the meta-objective (a grid is scored under any) and the loss coefficients the grid
        varies or the meta-policy draws: the same loss, model, data and training budget.
        """
        skip = ("method.label", "method.meta", "meta.", "meta_objective.")
        drawn = {f"loss.{c}" for c in (self.drawn_coefficients or ["alpha"])}
        return tuple(
            sorted(
                (k, v)
                for k, v in self.settings.items()
                if not k.startswith(skip) and k not in drawn
            )
        )

    @property
    def logged_epochs(self) -> int:
        """The number of epochs the run logged (its longest scalar series)."""
        return max((len(series) for series in self.scalars.values()), default=0)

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
            settings=experiment_settings(cfg),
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
