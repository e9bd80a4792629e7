"""The study at the paper's scale (issue #20): paired by seed, on the test split, with trends.

Reads the runs of ``benchmarks/study.sh OUT paper`` (nothing is trained here): per
environment the five cells of :data:`CELLS` under ``OUT/paper/<env>/``, every cell on the
same seeds, and the ``evaluation.json`` files of ``torchrl-bv evaluate`` beside the runs'
``results.json``. Writes ``summary.json``, ``report.md`` and the figures into ``--out``
(default ``OUT/paper/report``) and prints the tables. Per environment:

* **Paired by seed, on the test split.** For every meta-optimised cell (method x setting:
  w or H, and the shift) and seed, the grid of the same loss (``SPMO+MO`` against the SPMO
  grid, ``IDMO+MO`` against IDMO's; same model, data and budget:
  ``RunRecord.grid_signature``) and seed is scored under the cell's objective
  (``torchrl_bv.report.grid.score``; a raw eq. 17 from the grid's raw mean and worst NLL,
  :func:`grid_score`). The grid's *choice* is its model of the lowest validation objective
  (mean of the final ``--last`` epochs) and the cell's per-seed difference is
  ``d = J_test(meta) - J_test(grid's choice)`` (lower is better: ``d < 0`` favours the
  meta-optimiser), with its mean and 95% Student-t interval over the seeds
  (``torchrl_bv.report.stats``). The **rank** of ``J_test(meta)`` among the grid's models
  of its seed is 1 + the number of them with a lower test objective (1..12 for 11 models);
  the target is a rank <= 3 in >= 2/3 of the (seed, cell) pairs.
* **P3**, met in a cell when the interval of ``d`` reaches 0 or below (the twins are not
  worse than the grid's choice at 95%; better counts as met) and the twins cost at most
  1/5 of the grid's model-epochs (the twins train 1 + K models per epoch, the grid as one
  population one per member per epoch); both searches' CPU seconds (``train_seconds``)
  beside. Undecided with fewer than 2 paired seeds.
* **Trends** (:data:`TRENDS`, the table "Which of the paper's trends appear here" of
  docs/results.md): each as paired per-seed differences with a 95% CI and a verdict that
  can fail (:func:`verdict`).
* **Closed loop**: per cell and method the rates and scores of :data:`CLOSED_LOOP_COLUMNS`,
  mean ± 95% CI over seeds (``torchrl_bv.report.evaluation``), and the same for the grid's
  choice of every compared cell.

A partial study is fine: the cells, runs, grid members and evaluations that are missing are
listed, the rest computed. Runs flagged as diverged are kept, as ``bench_search_cost.py``
keeps them (a user's search sees them too), and named; a non-finite objective leaves its
seed out of that comparison.

Usage::

    python benchmarks/bench_paper_scale.py OUT [--out DIR] [--last 5]
        [--seeds lunar_lander=5 --seeds predator_prey=3]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from torchrl_bv.experiment.errors import ConfigError, RunDirectoryError
from torchrl_bv.files import atomic_write_text
from torchrl_bv.names import LOG_KEYS
from torchrl_bv.report import find_runs
from torchrl_bv.report.evaluation import (
    CLOSED_LOOP_METRICS,
    EvaluationRecord,
    find_evaluations,
    group_evaluations,
)
from torchrl_bv.report.figures import _save, _slug
from torchrl_bv.report.grid import objective_key, score
from torchrl_bv.report.runs import RunRecord
from torchrl_bv.report.stats import mean_ci95
from torchrl_bv.report.summary import format_stat

Key = tuple[str, float, str, int | None]


@dataclass(frozen=True)
class Cell:
    """One sweep directory of ``study.sh paper`` and the runs it should hold per seed.

    Attributes:
        directory: its name below ``OUT/paper/<env>/``.
        methods: the method labels it trains.
        settings: the meta-objective settings (:func:`setting_label`) of each method; empty
            for the grid (its members are told apart by alpha).
        what: one line on what it is.
    """

    directory: str
    methods: tuple[str, ...]
    settings: tuple[str, ...]
    what: str


#: The cells of ``benchmarks/study.sh OUT paper``, per environment (its header).
CELLS: tuple[Cell, ...] = (
    Cell("weighted", ("IDMO+MO", "SPMO+MO"), ("w=0", "w=0.5", "w=1"), "eq. 17, utopia-shifted"),
    Cell("grid", ("SPMO", "IDMO"), (), "fixed alpha = 0, 0.1, ..., 1, a population per seed"),
    Cell("open_loop", ("Mean", "Worst", "IDMO+MO", "SPMO+MO"), ("H=1", "H=10"), "eq. 18, utopia"),
    Cell("raw_w", ("IDMO+MO", "SPMO+MO"), ("w=0.5 raw",), "eq. 17 on the raw NLL (shift=none)"),
    Cell("raw_h10", ("IDMO+MO", "SPMO+MO"), ("H=10 raw",), "eq. 18 on the raw NLL (shift=none)"),
)
GRID_CELL = "grid"
#: The grid's alphas (``population.alpha`` of the ``*_alpha_grid`` presets).
GRID_ALPHAS: tuple[float, ...] = tuple(round(0.1 * i, 1) for i in range(11))
#: Seeds per environment (``PAPER_LL_SEEDS``, ``PAPER_PP_SEEDS`` of study.sh).
DEFAULT_SEEDS: dict[str, int] = {"lunar_lander": 5, "predator_prey": 3}
P3_COST = 0.2  # P3: at most 1/5 of the grid's model-epochs
TOP = 3  # the rank target: in the top 3 of the grid's models ...
TOP_SHARE = 2 / 3  # ... in at least 2/3 of the (seed, cell) pairs
ALPHA_BAR = LOG_KEYS.mean("alpha")
#: Closed-loop columns per environment: summary keys of evaluation.json.
CLOSED_LOOP_COLUMNS: dict[str, tuple[str, ...]] = {
    "lunar_lander": (
        "success_rate",
        "crashed_rate",
        "out_of_bounds_rate",
        "return_mean",
        "final_distance_mean",
    ),
    "predator_prey": ("capture_rate", "captures_mean", "return_mean"),
}


# ----------------------------------------------------------------------------- trends


@dataclass(frozen=True)
class Side:
    """The runs of one method and setting in one cell (one per seed)."""

    cell: str
    method: str
    setting: str

    def __str__(self) -> str:
        return f"{self.method} {self.setting}"


@dataclass(frozen=True)
class Part:
    """One paired comparison of a trend: ``quantity(minuend) - quantity(subtrahend)`` per seed.

    Attributes:
        quantity: :data:`ALPHA_BAR` (mean of the final epochs) or a test metric of
            ``results.json`` (``nll_mean``, ``nll_worst``).
        minuend, subtrahend: the two sides, paired by seed.
        direction: what the paper says of the difference: ``">"`` (positive), ``"!="``
            (not zero, either sign).
    """

    quantity: str
    minuend: Side
    subtrahend: Side
    direction: str

    @property
    def label(self) -> str:
        """``"nll_mean: Worst H=10 - Mean H=10 > 0"``."""
        name = "alpha-bar" if self.quantity == ALPHA_BAR else f"test {self.quantity}"
        return f"{name}: {self.minuend} - {self.subtrahend} {self.direction} 0"


@dataclass(frozen=True)
class Trend:
    """One of the paper's trends and the criterion that decides it here.

    Attributes:
        name: a short id.
        statement: the paper's trend, one line (docs/results.md, "Which of the paper's
            trends appear here").
        criterion: how it is decided, one line.
        parts: the paired comparisons; empty for the grid trend, whose parts are the P3
            verdicts of the compared cells.
    """

    name: str
    statement: str
    criterion: str
    parts: tuple[Part, ...]


def _h10(method: str) -> Side:
    return Side("open_loop", method, "H=10")


_META = ("IDMO+MO", "SPMO+MO")

#: The paper's trends, each with its criterion (one place; :func:`trend_rows` decides them).
TRENDS: tuple[Trend, ...] = (
    Trend(
        "bias-variance",
        "Mean is best on average and worst in the tail; Worst the opposite; "
        "the meta-optimised losses in between",
        "test mean and worst NLL of the H = 10 models (open_loop cell), paired by seed: "
        "every ordering's 95% CI excludes 0 in the paper's direction",
        (
            Part("nll_mean", _h10("Worst"), _h10("Mean"), ">"),
            Part("nll_worst", _h10("Mean"), _h10("Worst"), ">"),
            *[
                part
                for m in _META
                for part in (
                    Part("nll_mean", _h10(m), _h10("Mean"), ">"),
                    Part("nll_mean", _h10("Worst"), _h10(m), ">"),
                    Part("nll_worst", _h10(m), _h10("Worst"), ">"),
                    Part("nll_worst", _h10("Mean"), _h10(m), ">"),
                )
            ],
        ),
    ),
    Trend(
        "alpha-grows-with-w",
        "the meta-optimised alpha grows with w",
        "alpha-bar(w = 1) - alpha-bar(w = 0) per seed (weighted cell): 95% CI above 0",
        tuple(
            Part(ALPHA_BAR, Side("weighted", m, "w=1"), Side("weighted", m, "w=0"), ">")
            for m in _META
        ),
    ),
    Trend(
        "alpha-changes-with-H",
        "the open-loop meta-objective changes alpha with H",
        "alpha-bar(H = 10) - alpha-bar(H = 1) per seed (open_loop cell): 95% CI excludes 0",
        tuple(
            Part(ALPHA_BAR, Side("open_loop", m, "H=10"), Side("open_loop", m, "H=1"), "!=")
            for m in _META
        ),
    ),
    Trend(
        "matches-the-grid",
        "the meta-optimised alpha matches a grid search at the cost of one run",
        "P3 in every cell with a grid: the 95% CI of test(meta) - test(grid's choice) "
        "reaches 0 or below, at <= 1/5 of the grid's model-epochs",
        (),
    ),
)

REPRODUCED, REFUTED, NOT_SHOWN, TOO_FEW = "reproduced", "refuted", "not shown", "n < 2"


def verdict(mean: float, half: float, n: int, direction: str) -> str:
    """The verdict of one paired difference against what the paper says of it.

    ``">"``: reproduced when the 95% CI lies above 0, refuted when it lies below, else not
    shown; ``"!="``: reproduced when it excludes 0, else not shown; ``"<=0"`` (P3, the
    twins not worse): reproduced when the CI reaches 0 or below, else refuted. Fewer than
    two seeds decide nothing.

    Examples:
        >>> verdict(0.3, 0.2, 5, ">"), verdict(-0.3, 0.2, 5, ">"), verdict(0.1, 0.2, 5, ">")
        ('reproduced', 'refuted', 'not shown')
        >>> verdict(-0.3, 0.2, 5, "!="), verdict(0.5, 0.2, 5, "<=0"), verdict(1.0, 0.1, 1, ">")
        ('reproduced', 'refuted', 'n < 2')
    """
    if n < 2 or math.isnan(half):
        return TOO_FEW
    lo, hi = mean - half, mean + half
    if direction == ">":
        return REPRODUCED if lo > 0 else REFUTED if hi < 0 else NOT_SHOWN
    if direction == "!=":
        return REPRODUCED if lo > 0 or hi < 0 else NOT_SHOWN
    if direction == "<=0":
        return REPRODUCED if lo <= 0 else REFUTED
    raise ValueError(f"direction: expected '>', '!=' or '<=0', got {direction!r}")


def overall(verdicts: Sequence[str]) -> str:
    """A trend's verdict from its parts': refuted if any is; reproduced if all are.

    Else ``not shown`` when a part's CI holds 0, ``incomplete`` when parts lack two seeds,
    ``no data`` without parts.

    Examples:
        >>> overall(["reproduced", "refuted"]), overall(["reproduced", "not shown"])
        ('refuted', 'not shown')
        >>> overall(["reproduced", "n < 2"]), overall(["reproduced"]), overall([])
        ('incomplete', 'reproduced', 'no data')
    """
    if not verdicts:
        return "no data"
    if REFUTED in verdicts:
        return REFUTED
    if NOT_SHOWN in verdicts:
        return NOT_SHOWN
    if TOO_FEW in verdicts:
        return "incomplete"
    return REPRODUCED


# ------------------------------------------------------------------------ reading runs


def setting_label(key: Key | None) -> str:
    """``w=0.5``, ``H=10``, with `` raw`` for the raw NLL (``shift=none``).

    Examples:
        >>> setting_label(("w", 0.5, "utopia", None)), setting_label(("H", 10.0, "none", 256))
        ('w=0.5', 'H=10 raw')
    """
    if key is None:
        return "-"
    kind, value, shift, _ = key
    suffix = "" if shift == "utopia" else (" raw" if shift == "none" else f" {shift}")
    return f"{kind}={value:g}{suffix}"


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


def grid_score(run: RunRecord, key: Key, split: str, last_epochs: int) -> float:
    """:func:`~torchrl_bv.report.grid.score`, and eq. 17 on the raw NLL from the raw statistics.

    A grid tracks the utopia-shifted objectives only; the raw eq. 17 at ``w`` is
    ``(1 - w) nll_mean + w nll_worst`` of the raw mean and worst NLL it logs
    (``val_nll_mean``, ``val_nll_worst``; on the test split ``nll_mean``, ``nll_worst``, which
    are ``WeightedMeanWorst(0 or 1, shift="none")``). NaN when neither gives it.
    """
    value = score(run, key, split, last_epochs)
    if not math.isnan(value) or key[0] != "w" or key[2] != "none":
        return value
    if split == "test":
        mean, worst = run.test_metric("nll_mean"), run.test_metric("nll_worst")
    else:
        mean = _mean(run.last(LOG_KEYS.val_nll_mean, last_epochs))
        worst = _mean(run.last(LOG_KEYS.val_nll_worst, last_epochs))
    w = key[1]
    return mean if w == 0.0 else worst if w == 1.0 else (1.0 - w) * mean + w * worst


@dataclass
class EnvStudy:
    """The runs of one environment of the study.

    Attributes:
        env: the environment.
        root: ``OUT/paper/<env>``.
        runs: cell directory -> its runs (finished or not); absent cells are missing.
        seeds: the seeds expected in every cell.
    """

    env: str
    root: Path
    runs: dict[str, list[RunRecord]]
    seeds: tuple[int, ...]

    def finished(self, cell: str) -> list[RunRecord]:
        """The runs of ``cell`` with a ``results.json``."""
        return [r for r in self.runs.get(cell, []) if r.results is not None]

    def side(self, side: Side) -> dict[int, RunRecord]:
        """Seed -> the finished run of ``side``."""
        out: dict[int, RunRecord] = {}
        for run in self.finished(side.cell):
            if run.method == side.method and setting_label(_key(run)) == side.setting:
                if run.seed in out:
                    raise RunDirectoryError(
                        f"{run.path}: seed {run.seed} of {side} twice in the {side.cell} cell "
                        f"(also {out[run.seed].path})."
                    )
                out[run.seed] = run
        return out

    def grids(self) -> dict[tuple, dict[int, dict[float, RunRecord]]]:
        """Grid signature -> seed -> alpha -> finished member, of the grid cell."""
        out: dict[tuple, dict[int, dict[float, RunRecord]]] = {}
        for run in self.finished(GRID_CELL):
            if run.alpha is None:
                continue
            out.setdefault(run.grid_signature, {}).setdefault(run.seed, {})[run.alpha] = run
        return out


def _key(run: RunRecord) -> Key | None:
    return objective_key(run.meta_objective)


def _load_cell(directory: Path) -> list[RunRecord]:
    try:
        return find_runs(directory)
    except RunDirectoryError:  # absent, or nothing in it yet
        return []


def load_study(root: Path, env: str, seeds: int) -> EnvStudy:
    """The runs of ``root`` (``OUT/paper/<env>``), cell by cell."""
    runs = {cell.directory: _load_cell(root / cell.directory) for cell in CELLS}
    return EnvStudy(env, root, {k: v for k, v in runs.items() if v}, tuple(range(seeds)))


def _seeds(seeds: Sequence[int]) -> str:
    return ", ".join(str(s) for s in sorted(seeds))


def missing(study: EnvStudy) -> list[str]:
    """What the study lacks: cells, runs per seed, grid members, evaluations (one line each)."""
    lines = []
    for cell in CELLS:
        if cell.directory not in study.runs:
            lines.append(f"{cell.directory}: no runs yet ({cell.what})")
            continue
        if cell.directory == GRID_CELL:
            found = {(r.family, r.seed, r.alpha) for r in study.finished(GRID_CELL)}
            for family in cell.methods:
                for seed in study.seeds:
                    absent = [a for a in GRID_ALPHAS if (family, seed, a) not in found]
                    if absent:
                        lines.append(
                            f"grid: {family} seed {seed}: {len(absent)} of {len(GRID_ALPHAS)} "
                            "members not finished"
                        )
            continue
        for method in cell.methods:
            for setting in cell.settings:
                have = study.side(Side(cell.directory, method, setting))
                absent = [s for s in study.seeds if s not in have]
                if absent:
                    lines.append(
                        f"{cell.directory}: {method} {setting}: seeds {_seeds(absent)} not finished"
                    )
    for cell in CELLS:
        runs = study.finished(cell.directory)
        without = [r for r in runs if not (r.path / "evaluation.json").is_file()]
        if without:
            lines.append(
                f"{cell.directory}: {len(without)} of {len(runs)} finished runs have no "
                "evaluation.json (closed loop)"
            )
    return lines


def diverged(study: EnvStudy) -> list[str]:
    """The finished runs flagged as diverged, one line each (they are kept)."""
    return [
        f"{cell.directory}: {r.method} {setting_label(_key(r))} seed {r.seed}: "
        f"{r.divergence['reason']}"
        for cell in CELLS
        for r in study.finished(cell.directory)
        if r.divergence is not None
    ]


# -------------------------------------------------------------------- paired by seed


def _stat(values: Sequence[float]) -> dict[str, Any]:
    mean, half, n = mean_ci95(values)
    return {
        "mean": mean,
        "ci95": half,
        "n": n,
        "low": mean - half if n >= 2 else math.nan,
        "high": mean + half if n >= 2 else math.nan,
    }


def rank_among(value: float, grid_values: Sequence[float]) -> int:
    """1 + the number of grid models with a lower (finite) objective than ``value``.

    Examples:
        >>> rank_among(2.5, [1.0, 2.0, 3.0, float("nan")])  # 1..len + 1
        3
    """
    return 1 + sum(1 for v in grid_values if math.isfinite(v) and v < value)


def _model_epochs(run: RunRecord) -> int:
    """Models trained per epoch (1 + K sample twins when meta-optimised) x epochs."""
    twins = 1 + int(run.settings.get("meta.num_samples", 1)) if run.meta else 1
    return twins * int(run.results["epochs"])


def _paired_seed(
    run: RunRecord, members: dict[float, RunRecord] | None, key: Key, last_epochs: int
) -> dict[str, Any]:
    row: dict[str, Any] = {"seed": run.seed, "alpha_bar": _mean(run.last(ALPHA_BAR, last_epochs))}
    if not members:
        return row | {"unpaired": "no finished grid of this seed"}
    if len(members) < len(GRID_ALPHAS):
        return row | {
            "unpaired": f"its grid has {len(members)} of {len(GRID_ALPHAS)} members finished"
        }
    val = {a: grid_score(r, key, "val", last_epochs) for a, r in members.items()}
    test = {a: grid_score(r, key, "test", last_epochs) for a, r in members.items()}
    finite = {a: v for a, v in val.items() if math.isfinite(v)}
    meta_test = score(run, key, "test", last_epochs)
    if not finite:
        return row | {"unpaired": "no grid member has a finite validation objective"}
    if not math.isfinite(meta_test):
        return row | {"unpaired": "its test objective is not finite"}
    alpha = min(finite, key=finite.get)
    if not math.isfinite(test[alpha]):
        return row | {"unpaired": f"the grid's choice (alpha={alpha:g}) has no finite test value"}
    return row | {
        "meta_test": meta_test,
        "grid_alpha": alpha,
        "grid_val": finite[alpha],
        "grid_test": test[alpha],
        "difference": meta_test - test[alpha],
        "rank": rank_among(meta_test, list(test.values())),
        "grid_models": len(members),
        "meta_model_epochs": _model_epochs(run),
        "grid_model_epochs": sum(_model_epochs(r) for r in members.values()),
        "meta_seconds": float(run.results.get("train_seconds", math.nan)),
        "grid_seconds": sum(
            float(r.results.get("train_seconds", math.nan)) for r in members.values()
        ),
        "grid_members": {f"{a:g}": str(r.path) for a, r in sorted(members.items())},
    }


def paired_cells(study: EnvStudy, last_epochs: int = 5) -> list[dict[str, Any]]:
    """Every meta-optimised cell against its grid's validation-chosen model, seed by seed.

    Returns one entry per (cell, method, setting): its per-seed rows (the difference, the
    grid's choice, the rank, the costs; or why the seed is not paired), the statistics of
    the differences, the ranks and P3; or ``reason``, why it has no comparison.
    """
    grids = study.grids()
    out = []
    for cell in CELLS:
        groups: dict[tuple[str, Key], list[RunRecord]] = {}
        for run in study.finished(cell.directory):
            if run.meta and _key(run) is not None:
                groups.setdefault((run.method, _key(run)), []).append(run)
        for (method, key), runs in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1])):
            entry: dict[str, Any] = {
                "cell": cell.directory,
                "method": method,
                "setting": setting_label(key),
                "key": list(key),
            }
            grid = grids.get(runs[0].grid_signature)
            if grid is None:
                out.append(entry | {"reason": "no finished grid of its loss and settings"})
                continue
            family = next(iter(next(iter(grid.values())).values())).family
            rows = [
                _paired_seed(r, grid.get(r.seed), key, last_epochs)
                for r in sorted(runs, key=lambda r: r.seed)
            ]
            paired = [r for r in rows if "difference" in r]
            if not paired and all("finite validation" in r.get("unpaired", "") for r in rows):
                reason = f"the {family} grid does not score {setting_label(key)}"
                out.append(entry | {"grid": family, "reason": reason})
                continue
            stat = _stat([r["difference"] for r in paired])
            ranks = [r["rank"] for r in paired]
            meta_me = sum(r["meta_model_epochs"] for r in paired)
            grid_me = sum(r["grid_model_epochs"] for r in paired)
            cost = meta_me / grid_me if grid_me else math.nan
            seconds = sum(r["meta_seconds"] for r in paired)
            grid_seconds = sum(r["grid_seconds"] for r in paired)
            quality = verdict(stat["mean"], stat["ci95"], stat["n"], "<=0")
            p3 = quality if quality != REPRODUCED else (REPRODUCED if cost <= P3_COST else REFUTED)
            out.append(
                entry
                | {
                    "grid": family,
                    "seeds": rows,
                    "difference": stat,
                    "ranks": ranks,
                    "top": sum(1 for k in ranks if k <= TOP),
                    "cost": {
                        "meta_model_epochs": meta_me,
                        "grid_model_epochs": grid_me,
                        "model_epoch_ratio": cost,
                        "meta_seconds": seconds,
                        "grid_seconds": grid_seconds,
                        "seconds_ratio": seconds / grid_seconds if grid_seconds else math.nan,
                    },
                    "p3": {"not_worse": quality, "cheap": cost <= P3_COST, "met": p3},
                }
            )
    return out


def top_share(cells: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The (seed, cell) pairs ranked in the top :data:`TOP` and whether the target is met."""
    pairs = sum(len(c.get("ranks", [])) for c in cells)
    top = sum(c.get("top", 0) for c in cells)
    share = top / pairs if pairs else math.nan
    return {"pairs": pairs, "top": top, "share": share, "met": bool(pairs) and share >= TOP_SHARE}


def _side_values(study: EnvStudy, side: Side, quantity: str, last_epochs: int) -> dict[int, float]:
    runs = study.side(side)
    if quantity == ALPHA_BAR:
        return {s: _mean(r.last(ALPHA_BAR, last_epochs)) for s, r in runs.items()}
    return {s: r.test_metric(quantity) for s, r in runs.items()}


def trend_rows(
    study: EnvStudy, cells: Sequence[dict[str, Any]], last_epochs: int = 5
) -> list[dict[str, Any]]:
    """Every trend of :data:`TRENDS` decided on ``study``: its parts' numbers and verdicts."""
    rows = []
    for trend in TRENDS:
        parts = []
        for part in trend.parts:
            a = _side_values(study, part.minuend, part.quantity, last_epochs)
            b = _side_values(study, part.subtrahend, part.quantity, last_epochs)
            diffs = {
                s: a[s] - b[s] for s in sorted(a.keys() & b.keys()) if math.isfinite(a[s] - b[s])
            }
            stat = _stat(list(diffs.values()))
            parts.append(
                {
                    "part": part.label,
                    "per_seed": diffs,
                    **stat,
                    "verdict": verdict(stat["mean"], stat["ci95"], stat["n"], part.direction),
                }
            )
        if not trend.parts:  # the grid trend: P3 of every compared cell
            for cell in cells:
                if "p3" in cell:
                    parts.append(
                        {
                            "part": f"{cell['method']} {cell['setting']}: test - grid's choice "
                            f"<= 0, model-epoch ratio {cell['cost']['model_epoch_ratio']:.3g}",
                            "per_seed": {
                                r["seed"]: r["difference"]
                                for r in cell["seeds"]
                                if "difference" in r
                            },
                            **cell["difference"],
                            "verdict": cell["p3"]["met"],
                        }
                    )
        rows.append(
            {
                "trend": trend.name,
                "statement": trend.statement,
                "criterion": trend.criterion,
                "parts": parts,
                "verdict": overall([p["verdict"] for p in parts]),
            }
        )
    return rows


# ------------------------------------------------------------------------ closed loop


def closed_loop_rows(study: EnvStudy, cells: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per cell: each method's closed-loop statistics, then the grid's choice of each compared cell.

    The statistics are those of ``torchrl_bv.report.evaluation.group_evaluations``: mean of each
    run's episode mean over the seeds, with its 95% CI.
    """
    by_path = {r.path: r for runs in study.runs.values() for r in runs}
    records: dict[str, list[EvaluationRecord]] = {}
    for cell in CELLS:
        if cell.directory in study.runs:
            try:
                found = find_evaluations(study.root / cell.directory)
            except RunDirectoryError:
                found = []
            records[cell.directory] = [
                dataclasses.replace(r, setting=setting_label(_key(by_path[r.path])))
                if r.path in by_path
                else r
                for r in found
            ]
    grid_records = {r.path: r for r in records.get(GRID_CELL, [])}
    rows = []
    for cell in CELLS:
        if cell.directory == GRID_CELL:
            continue
        groups = group_evaluations(
            [r for r in records.get(cell.directory, []) if r.env == study.env]
        )
        chosen = []
        for entry in cells:
            if entry["cell"] != cell.directory or "seeds" not in entry:
                continue
            for row in entry["seeds"]:
                if "grid_alpha" not in row:
                    continue
                path = Path(row["grid_members"][f"{row['grid_alpha']:g}"])
                if path in grid_records:
                    name = f"{entry['grid']} grid's choice for {entry['method']}"
                    chosen.append(
                        dataclasses.replace(
                            grid_records[path], method=name, setting=entry["setting"]
                        )
                    )
        groups += group_evaluations(chosen)
        for group in groups:
            rows.append(
                {
                    "cell": cell.directory,
                    "policy": group.policy,
                    "method": group.method,
                    "setting": group.setting,
                    "seeds": sorted(r.run_seed for r in group.records if r.run_seed is not None),
                    "episodes": sum(len(r.episodes) for r in group.records),
                    "stats": {
                        k: dict(zip(("mean", "ci95", "n"), group.stats[k]))
                        for k in CLOSED_LOOP_COLUMNS.get(study.env, ())
                        if k in group.stats
                    },
                }
            )
    return rows


# ------------------------------------------------------------------------------ figures


def paired_figure(env: str, cells: Sequence[dict[str, Any]], out_dir: Path) -> Path | None:
    """Per compared cell: the per-seed differences and their mean with its 95% CI."""
    shown = [c for c in cells if c.get("ranks")]
    if not shown:
        return None
    cols = min(4, len(shown))
    rows = math.ceil(len(shown) / cols)
    fig = Figure(figsize=(3.6 * cols, 3.0 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.flat[len(shown) :]:
        fig.delaxes(ax)
    for ax, cell in zip(axes.flat, shown):
        paired = [r for r in cell["seeds"] if "difference" in r]
        xs = list(range(len(paired)))
        ax.scatter(xs, [r["difference"] for r in paired], color="C0", zorder=3, label="seed")
        stat = cell["difference"]
        half = 0.0 if math.isnan(stat["ci95"]) else stat["ci95"]
        ax.errorbar(
            [len(paired)], [stat["mean"]], yerr=[half], fmt="D", color="C3", capsize=4,
            label="mean, 95% CI",
        )  # fmt: skip
        ax.axhline(0.0, color="black", linewidth=0.7)
        ax.set_xticks([*xs, len(paired)])
        ax.set_xticklabels([str(r["seed"]) for r in paired] + ["mean"])
        ax.set_title(f"{cell['method']} {cell['setting']} ({cell['cell']})", fontsize="medium")
        ax.set_xlabel("seed")
        ax.set_ylabel("test(meta) - test(grid's choice), nats")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize="small")
    fig.suptitle(
        f"{env}: meta-optimised model minus the grid's validation-chosen model, test split, "
        "paired by seed (below 0: the meta-optimiser is better)"
    )
    fig.tight_layout()
    return _save(fig, out_dir / f"paired_{_slug(env)}.png")


def rank_figure(ranks: dict[str, list[int]], out_dir: Path) -> Path | None:
    """Histogram of the meta-optimised models' ranks among the grid's, per environment."""
    if not any(ranks.values()):
        return None
    fig = Figure(figsize=(7.0, 4.0))
    ax = fig.subplots()
    top = max(len(GRID_ALPHAS) + 1, *(k for v in ranks.values() for k in v))
    bins = list(range(1, top + 1))
    bottom = [0] * len(bins)
    for i, (env, values) in enumerate(sorted((e, v) for e, v in ranks.items() if v)):
        counts = [values.count(k) for k in bins]
        ax.bar(bins, counts, bottom=bottom, color=f"C{i}", label=f"{env} ({len(values)} pairs)")
        bottom = [b + c for b, c in zip(bottom, counts)]
    ax.axvline(TOP + 0.5, color="black", linestyle="--", linewidth=0.8, label=f"top {TOP}")
    ax.set_xticks(bins)
    ax.set_xlabel(f"rank of the meta-optimised model's test objective among the grid's {top - 1}")
    ax.set_ylabel("(seed, cell) pairs")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return _save(fig, out_dir / "ranks.png")


# ------------------------------------------------------------------------------ report


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def _ci(stat: dict[str, Any]) -> str:
    if stat["n"] == 0:
        return "-"
    if stat["n"] < 2:
        return f"{_fmt(stat['mean'])} (n = 1)"
    return f"{_fmt(stat['mean'])} [{_fmt(stat['low'], 3)}, {_fmt(stat['high'], 3)}]"


def _paired_table(cells: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| cell | method | setting | grid | n | grid's choice alpha per seed | d per seed "
        "| mean d [95% CI] | rank per seed | top 3 |",
        "|" + "---|" * 10,
    ]
    notes = []
    for c in cells:
        if "seeds" not in c:
            notes.append(
                f"- {c['cell']}: {c['method']} {c['setting']}: not compared ({c['reason']})"
            )
            continue
        paired = [r for r in c["seeds"] if "difference" in r]
        notes += [
            f"- {c['cell']}: {c['method']} {c['setting']} seed {r['seed']}: not paired "
            f"({r['unpaired']})"
            for r in c["seeds"]
            if "unpaired" in r
        ]
        cells_ = [
            c["cell"],
            c["method"],
            c["setting"],
            c["grid"],
            str(c["difference"]["n"]),
            ", ".join(f"{r['seed']}: {r['grid_alpha']:g}" for r in paired) or "-",
            ", ".join(_fmt(r["difference"], 3) for r in paired) or "-",
            _ci(c["difference"]),
            ", ".join(str(k) for k in c["ranks"]) or "-",
            f"{c['top']}/{len(c['ranks'])}",
        ]
        lines.append("| " + " | ".join(cells_) + " |")
    return [*lines, "", *notes, *([""] if notes else [])]


def _p3_table(cells: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| cell | method | setting | n | d [95% CI] | not worse | model-epochs meta / grid "
        "(ratio) | CPU s meta / grid (ratio) | P3 |",
        "|" + "---|" * 9,
    ]
    for c in cells:
        if "p3" not in c:
            continue
        cost = c["cost"]
        lines.append(
            "| "
            + " | ".join(
                [
                    c["cell"],
                    c["method"],
                    c["setting"],
                    str(c["difference"]["n"]),
                    _ci(c["difference"]),
                    c["p3"]["not_worse"],
                    f"{cost['meta_model_epochs']} / {cost['grid_model_epochs']} "
                    f"({_fmt(cost['model_epoch_ratio'], 3)})",
                    f"{_fmt(cost['meta_seconds'], 4)} / {_fmt(cost['grid_seconds'], 4)} "
                    f"({_fmt(cost['seconds_ratio'], 3)})",
                    "**met**" if c["p3"]["met"] == REPRODUCED else f"not met ({c['p3']['met']})",
                ]
            )
            + " |"
        )
    return [*lines, ""]


def _trend_table(trends: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| trend, criterion | comparison | n | mean [95% CI] | verdict |",
        "|---|---|---|---|---|",
    ]
    for t in trends:
        lines.append(f"| **{t['statement']}**; {t['criterion']} | | | | **{t['verdict']}** |")
        for p in t["parts"]:
            lines.append(f"| | {p['part']} | {p['n']} | {_ci(p)} | {p['verdict']} |")
    return [*lines, ""]


def _closed_loop_table(env: str, rows: Sequence[dict[str, Any]]) -> list[str]:
    columns = CLOSED_LOOP_COLUMNS.get(env, ())
    titles = {key: title for title, key, _ in CLOSED_LOOP_METRICS.get(env, ())}
    lines = [
        "| cell | model | seeds x episodes | "
        + " | ".join(titles.get(k, k) for k in columns)
        + " |",
        "|" + "---|" * (3 + len(columns)),
    ]
    for row in rows:
        n = len(row["seeds"])
        per = f"{n} x {row['episodes'] / n:g}" if n else str(row["episodes"])
        stats = [
            format_stat(
                *(row["stats"][k][f] for f in ("mean", "ci95", "n")),
                bounds=(0.0, 1.0) if k.endswith("_rate") else None,
            )
            if k in row["stats"]
            else "-"
            for k in columns
        ]
        model = f"{row['policy']}: {row['method']} ({row['setting']})"
        lines.append("| " + " | ".join([row["cell"], model, per, *stats]) + " |")
    return [*lines, ""]


def _json_safe(value: Any) -> Any:
    if isinstance(value, float):
        return None if not math.isfinite(value) else value
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def study_root(study: Path) -> Path:
    """``OUT/paper`` (or ``OUT`` itself when it holds the environments' cells)."""
    for root in (study / "paper", study):
        if any((root / env).is_dir() for env in DEFAULT_SEEDS):
            return root
    raise RunDirectoryError(
        f"{study}: no paper/<env>/ directory of `benchmarks/study.sh OUT paper` "
        f"(<env>: {', '.join(DEFAULT_SEEDS)})."
    )


def paper_scale_report(
    study: Path,
    out_dir: Path | None = None,
    *,
    last_epochs: int = 5,
    seeds: dict[str, int] | None = None,
) -> tuple[dict[str, Any], list[str]]:
    """Reads the study, writes ``summary.json``, ``report.md`` and the figures into ``out_dir``.

    Args:
        study: ``OUT`` of ``benchmarks/study.sh OUT paper`` (or its ``paper/``).
        out_dir: where to write; defaults to ``OUT/paper/report``.

    Keyword Args:
        last_epochs: final epochs averaged for the validation objective and alpha-bar.
        seeds: expected seeds per environment (default :data:`DEFAULT_SEEDS`), for the list of
            what is missing; every seed found is used.

    Returns:
        The summary (as written to ``summary.json``) and the lines of ``report.md``.
    """
    root = study_root(Path(study))
    out = Path(out_dir) if out_dir is not None else root / "report"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunDirectoryError(f"{out}: cannot create the output directory ({err}).") from None
    expected = DEFAULT_SEEDS | (seeds or {})
    summary: dict[str, Any] = {"study": str(root), "last_epochs": last_epochs, "envs": {}}
    lines = [
        f"# The study at the paper's scale: {root}",
        "",
        "Paired by seed on the test split (issue #20): d = test objective of the "
        "meta-optimised model minus that of the grid's model chosen on validation (lowest "
        f"objective, mean of the final {last_epochs} epochs), for the grid of the same loss "
        "and seed; lower is better, so d < 0 favours the meta-optimiser. Intervals are 95% "
        "Student-t over seeds, [low, high]. rank: 1 + the grid models with a lower test "
        f"objective. P3: the interval of d reaches 0 or below and the twins cost <= "
        f"{P3_COST:g} of the grid's model-epochs. Trend verdicts: reproduced (the CI excludes "
        "0 in the paper's direction), refuted (in the other), not shown (the CI holds 0), "
        "n < 2 / incomplete (too few paired seeds).",
        "",
    ]
    for p in out.glob("paired_*.png"):
        p.unlink()
    figures: list[Path] = []
    ranks: dict[str, list[int]] = {}
    for env in sorted(DEFAULT_SEEDS):
        if not (root / env).is_dir():
            lines += [f"## {env}", "", f"No runs (no {root / env}).", ""]
            continue
        envstudy = load_study(root / env, env, expected.get(env, DEFAULT_SEEDS[env]))
        cells = paired_cells(envstudy, last_epochs)
        trends = trend_rows(envstudy, cells, last_epochs)
        loop = closed_loop_rows(envstudy, cells)
        lacking, gone = missing(envstudy), diverged(envstudy)
        share = top_share(cells)
        ranks[env] = [k for c in cells for k in c.get("ranks", [])]
        summary["envs"][env] = {
            "seeds_expected": list(envstudy.seeds),
            "missing": lacking,
            "diverged": gone,
            "paired": cells,
            "top": share,
            "trends": trends,
            "closed_loop": loop,
        }
        figure = paired_figure(env, cells, out)
        figures += [figure] if figure is not None else []
        met = [c for c in cells if c.get("p3", {}).get("met") == REPRODUCED]
        decided = [c for c in cells if "p3" in c]
        lines += [
            f"## {env}",
            "",
            f"Expected seeds {_seeds(envstudy.seeds)} in every cell.",
            "",
            "### Missing",
            "",
            *(
                [f"- {m}" for m in lacking]
                or ["Nothing: every cell, seed and evaluation is there."]
            ),
            "",
            *(["Diverged (kept):", "", *[f"- {d}" for d in gone], ""] if gone else []),
            "### Paired by seed, test split: meta-optimised minus the grid's choice",
            "",
            *_paired_table(cells),
            f"Top {TOP} of the grid: {share['top']} of {share['pairs']} (seed, cell) pairs "
            f"({_fmt(share['share'], 3)}; target >= {TOP_SHARE:.3g}: "
            f"{'met' if share['met'] else 'not met'}).",
            "",
            "### P3: the twins against the grid's choice, and the cost of each search",
            "",
            *_p3_table(cells),
            f"P3 met in {len(met)} of {len(decided)} cells with a grid.",
            "",
            "### The paper's trends",
            "",
            *_trend_table(trends),
            "### Closed loop (evaluation.json)",
            "",
            "Mean over the seeds of each run's episode mean ± 95% CI (rates clipped to [0, 1]); "
            "the grid's choice: the member chosen on validation for that cell, per seed.",
            "",
            *(_closed_loop_table(env, loop) if loop else ["No evaluation.json yet.", ""]),
        ]
    rank_fig = rank_figure(ranks, out)
    figures += [rank_fig] if rank_fig is not None else []
    pooled = [c for e in summary["envs"].values() for c in e["paired"]]
    summary["top"] = top_share(pooled)
    lines += [
        "## Targets",
        "",
        f"- Top {TOP} in >= {TOP_SHARE:.3g} of the (seed, cell) pairs, both environments: "
        f"{summary['top']['top']} of {summary['top']['pairs']} "
        f"({_fmt(summary['top']['share'], 3)}): {'met' if summary['top']['met'] else 'not met'}.",
        "",
        "## Figures",
        "",
        *[f"![{p.stem}]({p.name})" for p in figures],
        "",
    ]
    summary["figures"] = [p.name for p in figures]
    atomic_write_text(out / "summary.json", json.dumps(_json_safe(summary), indent=2) + "\n")
    atomic_write_text(out / "report.md", "\n".join(lines))
    return summary, lines


def _seeds_option(text: str) -> tuple[str, int]:
    env, _, n = text.partition("=")
    if env not in DEFAULT_SEEDS or not n.isdigit() or int(n) < 1:
        raise argparse.ArgumentTypeError(
            f"expected ENV=N with ENV one of {', '.join(DEFAULT_SEEDS)} and N >= 1, got {text!r}"
        )
    return env, int(n)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: writes the report and prints its tables; 2 on a user error."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("study", type=Path, help="OUT of `benchmarks/study.sh OUT paper`")
    parser.add_argument("--out", type=Path, default=None, help="default: OUT/paper/report")
    parser.add_argument("--last", type=int, default=5, help="final epochs averaged (5)")
    parser.add_argument(
        "--seeds",
        type=_seeds_option,
        action="append",
        default=[],
        help="ENV=N: seeds expected (lunar_lander=5, predator_prey=3)",
    )
    args = parser.parse_args(argv)
    if args.last < 1:
        parser.error(f"--last: expected an integer >= 1, got {args.last}")
    try:
        _, lines = paper_scale_report(
            args.study, args.out, last_epochs=args.last, seeds=dict(args.seeds)
        )
    except (ConfigError, RunDirectoryError) as err:
        print(f"bench_paper_scale.py: error: {err}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
