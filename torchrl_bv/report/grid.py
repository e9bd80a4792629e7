"""The grid view: fixed-alpha runs scored under a meta-objective, next to the learned alpha-bar.

A fixed-alpha run is trained once but can be scored under several meta-objectives: its
own (``val_meta``, and ``meta_objective`` on the test split of ``results.json``) and the
ones it tracked (``val_objectives`` in its config, logged as ``val_<name>``, tested as
``meta_objective_<name>``). The weighted objective (eq. 17) is linear in ``w`` for a given
model, so two tracked values of ``w`` give every ``w`` exactly:
``J(w) = J(a) + (w - a) / (b - a) * (J(b) - J(a))``.

For every meta-objective setting that meta-optimised runs used (``w=0.5``, ``H=10``, ...),
:func:`grid_panels` collects the fixed-alpha conditions that can be scored under it and
the meta-optimised conditions trained for it; :func:`grid_figure` draws validation and test
objective against the fixed alpha with the learned alpha-bar and its objective marked, and
:func:`grid_table` writes the same numbers as Markdown.

A meta-optimised condition is compared only with the grid of its own loss and settings
(:attr:`~torchrl_bv.report.runs.RunRecord.grid_signature`: SPMO+MO with the SPMO grid of
the same model, data and budget, IDMO+MO with an IDMO grid); without one it is not drawn,
and the figure and table say so.
"""

from __future__ import annotations

import math
import textwrap
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from torchrl_bv.names import LOG_KEYS, TEST_META_OBJECTIVE
from torchrl_bv.report.figures import _save, _slug
from torchrl_bv.report.runs import RunRecord
from torchrl_bv.report.stats import ci_interval, mean_ci95
from torchrl_bv.report.summary import Condition, final_epochs, format_stat

_UNIT = (0.0, 1.0)  # alpha and alpha-bar: their intervals are clipped to it

__all__ = ["GridPanel", "grid_figure", "grid_panels", "grid_table", "objective_key", "score"]

Key = tuple[str, float, str, int | None]


def objective_key(node: dict[str, Any]) -> Key | None:
    """What a meta-objective node computes, the key runs are compared under (or None).

    ``("w", w, shift, None)`` or ``("H", horizon, shift, num_sequences)``: an
    open-loop NLL over 256 sampled windows is another estimate than over all of them (its
    utopia point, the minimum, differs), so ``num_sequences`` is part of the key.

    Examples:
        >>> objective_key({"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": 0.25})
        ('w', 0.25, 'utopia', None)
        >>> objective_key({"_target_": "torchrl_bv.meta.OpenLoopNLL", "horizon": 10,
        ...                "num_sequences": 256})
        ('H', 10.0, 'utopia', 256)
    """
    target = str(node.get("_target_", ""))
    shift = str(node.get("shift", "utopia"))
    if target.endswith("WeightedMeanWorst"):
        return ("w", float(node.get("w", 0.5)), shift, None)
    if target.endswith("OpenLoopNLL"):
        windows = node.get("num_sequences")
        return (
            "H",
            float(node.get("horizon", 10)),
            shift,
            None if windows is None else int(windows),
        )
    return None


def _sources(run: RunRecord) -> list[tuple[Key, str, str]]:
    """``(key, logged scalar, results.json test entry)`` of every objective the run scored."""
    out = []
    own = objective_key(run.meta_objective)
    if own is not None:
        out.append((own, LOG_KEYS.val_meta, TEST_META_OBJECTIVE))
    for name, node in run.val_objectives.items():
        key = objective_key(node)
        if key is not None:
            out.append((key, LOG_KEYS.tracked(name), f"{TEST_META_OBJECTIVE}_{name}"))
    return out


def _value(run: RunRecord, scalar: str, test_entry: str, split: str, last_epochs: int) -> float:
    if split == "test":
        return run.test_metric(test_entry)
    values = run.last(scalar, last_epochs)
    return sum(values) / len(values) if values else math.nan


def score(run: RunRecord, key: Key, split: str, last_epochs: int = 5) -> float:
    """The run's objective ``key`` on ``split`` (``"val"``: mean of the final epochs; ``"test"``).

    NaN when the run did not score it (directly, or as two weighted ``w`` of the same shift).
    """
    sources = _sources(run)
    for k, scalar, entry in sources:
        if k == key:
            return _value(run, scalar, entry, split, last_epochs)
    if key[0] != "w":
        return math.nan
    weighted = {
        k[1]: (scalar, entry) for k, scalar, entry in sources if k[0] == "w" and k[2] == key[2]
    }
    if len(weighted) < 2:
        return math.nan
    (a, src_a), (b, src_b) = sorted(weighted.items())[0], sorted(weighted.items())[-1]
    ja = _value(run, *src_a, split, last_epochs)
    jb = _value(run, *src_b, split, last_epochs)
    return ja + (key[1] - a) / (b - a) * (jb - ja)


@dataclass
class GridPanel:
    """One environment and meta-objective: the fixed-alpha grid and the meta-optimised runs.

    Attributes:
        env: environment id.
        setting: the meta-objective label (``w=0.5``, ``H=10``).
        key: its :func:`objective_key`.
        grid: fixed-alpha grid name (the family, with its variant: ``SPMO``) ->
            ``[(alpha, val stats, test stats, runs)]`` sorted by alpha, stats being
            ``(mean, ci95, n)`` over seeds.
        meta: ``[(condition, alpha-bar stats, val stats, test stats)]``.
        own_grid: for each entry of ``meta``, the name of the grid of its own loss and
            settings, or None when the panel has none (then it is not compared).
    """

    env: str
    setting: str
    key: Key
    grid: dict[str, list[tuple[float, tuple, tuple, list[RunRecord]]]] = field(default_factory=dict)
    meta: list[tuple[Condition, tuple, tuple, tuple]] = field(default_factory=list)
    own_grid: list[str | None] = field(default_factory=list)

    @property
    def compared(self) -> list[tuple[str, tuple[Condition, tuple, tuple, tuple]]]:
        """``(grid name, meta entry)`` of the meta-optimised conditions that have a grid."""
        return [(g, m) for g, m in zip(self.own_grid, self.meta) if g is not None]

    @property
    def not_compared(self) -> list[Condition]:
        """The meta-optimised conditions without a grid of their own loss and settings."""
        return [m[0] for g, m in zip(self.own_grid, self.meta) if g is None]


def _alpha_bar(run: RunRecord, last_epochs: int) -> float:
    values = run.last(LOG_KEYS.mean("alpha"), last_epochs)
    return sum(values) / len(values) if values else math.nan


def grid_panels(conditions: Sequence[Condition], last_epochs: int = 5) -> list[GridPanel]:
    """Panels for every (env, setting) of a meta-optimised condition with a scorable grid."""
    panels: dict[tuple[str, Key], GridPanel] = {}
    for cond in conditions:
        key = objective_key(cond.runs[0].meta_objective)
        if cond.runs[0].meta and key is not None:
            panel = panels.setdefault((cond.env, key), GridPanel(cond.env, cond.setting, key))
            runs = cond.runs
            panel.meta.append(
                (
                    cond,
                    mean_ci95([_alpha_bar(r, last_epochs) for r in runs]),
                    mean_ci95([score(r, key, "val", last_epochs) for r in runs]),
                    mean_ci95([score(r, key, "test", last_epochs) for r in runs]),
                )
            )
    for (env, key), panel in panels.items():
        families: dict[str, list] = defaultdict(list)
        signatures: dict[tuple, str] = {}
        for cond in conditions:
            if cond.env != env or cond.alpha is None:
                continue
            val = [score(r, key, "val", last_epochs) for r in cond.runs]
            if all(math.isnan(v) for v in val):
                continue
            test = [score(r, key, "test", last_epochs) for r in cond.runs]
            name = signatures.setdefault(cond.runs[0].grid_signature, cond.grid_name)
            families[name].append((cond.alpha, mean_ci95(val), mean_ci95(test), cond.runs))
        panel.grid = {f: sorted(points, key=lambda p: p[0]) for f, points in families.items()}
        panel.own_grid = [signatures.get(cond.runs[0].grid_signature) for cond, *_ in panel.meta]
    return [p for _, p in sorted(panels.items(), key=lambda kv: kv[0]) if p.grid]


def best_alpha_per_seed(
    points: list[tuple[float, tuple, tuple, list[RunRecord]]], key: Key, last_epochs: int = 5
) -> dict[int, tuple[float, float]]:
    """Seed -> (alpha of the lowest validation objective, that objective) over a grid."""
    best: dict[int, tuple[float, float]] = {}
    for alpha, _, _, runs in points:
        for run in runs:
            value = score(run, key, "val", last_epochs)
            if math.isfinite(value) and (run.seed not in best or value < best[run.seed][1]):
                best[run.seed] = (alpha, value)
    return dict(sorted(best.items()))


def _not_compared_text(panel: GridPanel, what: str) -> str:
    names = ", ".join(c.method for c in panel.not_compared)
    return f"{what} (no fixed-alpha grid of their own loss and settings in this report): {names}"


def _seeds(counts: Sequence[int]) -> str:
    lo, hi = min(counts), max(counts)
    n = f"{lo}" if lo == hi else f"{lo}-{hi}"
    return f"{n} seed" if n == "1" else f"{n} seeds"


def grid_figure(panel: GridPanel, out_dir: Path, last_epochs: int) -> Path:
    """Validation and test objective against fixed alpha, the learned alpha-bar marked.

    Each meta-optimised condition is marked in the colour of the grid of its own loss and
    settings; one without such a grid is not drawn (the caption names it).
    """
    fig = Figure(figsize=(11.0, 4.8))
    axes = fig.subplots(1, 2)
    colours = {name: f"C{i % 10}" for i, name in enumerate(sorted(panel.grid))}
    used = final_epochs(
        [r for points in panel.grid.values() for p in points for r in p[3]]
        + [r for _, (cond, *_) in panel.compared for r in cond.runs],
        last_epochs,
    )
    for ax, split, idx in ((axes[0], "validation", 1), (axes[1], "test", 2)):
        values = []
        for family, points in sorted(panel.grid.items()):
            xs = [p[0] for p in points]
            means = [p[idx][0] for p in points]
            half = [0.0 if math.isnan(p[idx][1]) else p[idx][1] for p in points]
            n = sorted({p[idx][2] for p in points})
            line = ax.plot(
                xs,
                means,
                marker="o",
                color=colours[family],
                label=f"{family}, fixed alpha ({_seeds(n)})",
            )[0]
            ax.fill_between(
                xs,
                [m - h for m, h in zip(means, half)],
                [m + h for m, h in zip(means, half)],
                color=line.get_color(),
                alpha=0.2,
            )
            values += [m for m in means if math.isfinite(m)]
        for k, (family, (cond, alpha_bar, val, test)) in enumerate(panel.compared):
            stat = val if idx == 1 else test
            if not (math.isfinite(alpha_bar[0]) and math.isfinite(stat[0])):
                continue
            lo, hi = ci_interval(alpha_bar[0], alpha_bar[1], _UNIT)
            ax.errorbar(
                alpha_bar[0],
                stat[0],
                xerr=[[alpha_bar[0] - lo], [hi - alpha_bar[0]]],
                yerr=0.0 if math.isnan(stat[1]) else stat[1],
                fmt="*^sDvP"[k % 6],
                markersize=11,
                capsize=4,
                color=colours[family],
                markeredgecolor="black",
                label=f"{cond.method}: alpha-bar, {_seeds([len(cond.runs)])}",
            )
            values.append(stat[0])
        ax.set_xlim(-0.05, 1.05)
        ax.set_xlabel("alpha (fixed) or alpha-bar (learned, final epochs), unitless")
        ax.set_ylabel(f"{split} meta-objective {panel.setting}, NLL (nats)")
        ax.set_title(f"{split} split" + (f" (mean of {used})" if idx == 1 else " (final model)"))
        if values and min(values) > 0 and max(values) / min(values) > 30:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(
            fontsize="small",
            title="lines/bands, bars: mean, 95% CI over seeds",
            title_fontsize="small",
        )
    title = (
        f"{panel.env}: grid search over alpha against the meta-optimiser, "
        f"meta-objective {panel.setting} (lower is better)"
    )
    if panel.not_compared:
        title += "\n" + textwrap.fill(_not_compared_text(panel, "Not drawn"), 110)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, out_dir / f"grid_{_slug(panel.env)}_{_slug(panel.setting)}.png")


def grid_table(panel: GridPanel, last_epochs: int) -> str:
    """The panel as Markdown: one row per fixed alpha and per meta-optimised condition.

    Each grid is followed by the meta-optimised conditions of its loss and settings; those
    without a grid are named below the table.
    """
    lines = [
        f"### {panel.env}, meta-objective {panel.setting}",
        "",
        "| condition | seeds | alpha / alpha-bar | validation objective | test objective |",
        "|---|---|---|---|---|",
    ]
    for family, points in sorted(panel.grid.items()):
        for alpha, val, test, _ in points:
            cells = [f"{family} alpha={alpha:g}", str(val[2]), f"{alpha:g}"]
            lines.append("| " + " | ".join([*cells, format_stat(*val), format_stat(*test)]) + " |")
        best = best_alpha_per_seed(points, panel.key, last_epochs)
        if best:
            per_seed = ", ".join(f"{s}: {a:g}" for s, (a, _) in best.items())
            lines.append(
                f"| {family} grid's best alpha per seed | {len(best)} | {per_seed} | "
                f"{format_stat(*mean_ci95([v for _, v in best.values()]))} | |"
            )
        for own, (cond, alpha_bar, val, test) in panel.compared:
            if own != family:
                continue
            cells = [
                cond.method,
                str(val[2]),
                format_stat(*alpha_bar, bounds=_UNIT),
                format_stat(*val),
            ]
            lines.append("| " + " | ".join([*cells, format_stat(*test)]) + " |")
    if panel.not_compared:
        lines += ["", _not_compared_text(panel, "Not compared") + "."]
    return "\n".join(lines) + "\n"
