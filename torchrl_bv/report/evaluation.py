"""The closed-loop part of a report: ``evaluation.json`` files of ``torchrl-bv evaluate``.

Every ``evaluation.json`` below the report's directory is read: those beside a run's
``results.json`` (a planner on that run's model) and the yardsticks' (``yardsticks/<env>/
<name>/``). Models are grouped by (environment, planner, method, meta-objective setting),
a fixed-alpha run's method being labelled with its alpha (``SPMO alpha=0.3``);
a cell is the mean over the group's runs (training seeds) of each run's episode mean, with
the half-width of its 95% confidence interval. A yardstick has no training seed: its
cell is the mean over its episodes with their 95% CI. Written into the report:

- ``closed_loop_<env>.png``: one panel per metric that the environment registry
  (:mod:`torchrl_bv.environments`, ``Metric.figure``) draws (LunarLander: success, crash,
  out-of-bounds and timeout rates, return, and the graded outcome: final distance to the
  pad, final speed, steps to the first leg contact; predator-prey: capture rate, first
  capture step, return), at most :data:`PANELS_PER_ROW` per row, one bar per group with
  the CI as whiskers and its value written beside it (a rate of 0 is a marker at 0, not
  an empty panel; a metric that older ``evaluation.json`` files lack is ``n/a`` there,
  and a panel whose metric no file has is left out);
- a section of ``report.md`` with the same numbers, the planning cost per real step and the
  model's open-loop NLL along the executed trajectories;
- ``closed_loop.json``: the numbers at full precision.

The columns of an environment are its registry metrics followed by the planning cost and
the model's open-loop error (:data:`CLOSED_LOOP_METRICS`). The module imports no torch.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure
from omegaconf import OmegaConf

from torchrl_bv.environments import ENVIRONMENTS, Environment
from torchrl_bv.experiment.errors import RunDirectoryError
from torchrl_bv.files import atomic_write_text
from torchrl_bv.names import CONFIG_FILE, EVALUATION_FILE
from torchrl_bv.report.figures import _save, _slug
from torchrl_bv.report.stats import ci_interval, mean_ci95
from torchrl_bv.report.summary import format_stat

__all__ = [
    "CLOSED_LOOP_METRICS",
    "PLANNING_COLUMNS",
    "EvaluationGroup",
    "closed_loop_figure",
    "closed_loop_plot",
    "closed_loop_section",
    "find_evaluations",
    "group_evaluations",
]

FIGURE_PREFIX = "closed_loop"

# Columns of every environment after its own metrics: (title, summary key, episode key).
PLANNING_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("plan CPU ms/step", "planning_cpu_ms_per_step", ""),
    ("model calls/step", "model_calls_per_step_mean", "model_calls_per_step"),
    ("open-loop NLL H=10", "model_open_loop_nll_h10_mean", "model_open_loop_nll_h10"),
)


def _columns(env: Environment) -> tuple[tuple[str, str, str], ...]:
    return tuple((m.title, m.summary_key, m.key) for m in env.metrics) + PLANNING_COLUMNS


#: (column title, summary key of evaluation.json, per-episode key), per environment: the
#: registry's metrics of each environment, then :data:`PLANNING_COLUMNS`.
CLOSED_LOOP_METRICS: dict[str, tuple[tuple[str, str, str], ...]] = {
    name: _columns(env) for name, env in ENVIRONMENTS.items()
}
_FIGURE_METRICS: dict[str, tuple[str, ...]] = {
    name: tuple(m.summary_key for m in env.metrics if m.figure)
    for name, env in ENVIRONMENTS.items()
}
_UNITS: dict[str, dict[str, str]] = {
    name: {m.summary_key: m.unit for m in env.metrics if m.unit}
    for name, env in ENVIRONMENTS.items()
}
#: Panels per row of the closed-loop figure (more metrics wrap onto further rows).
PANELS_PER_ROW = 4


@dataclass
class EvaluationRecord:
    """One ``evaluation.json``: a planner on one run's model, or a yardstick."""

    path: Path
    env: str
    policy: str
    method: str
    setting: str
    run_seed: int | None
    summary: dict[str, Any]
    episodes: list[dict[str, Any]]
    diverged: bool = False

    @property
    def is_yardstick(self) -> bool:
        """A policy without a model (``heuristic``, ``random``)."""
        return self.run_seed is None


@dataclass
class EvaluationGroup:
    """The evaluations of one (environment, policy, method, setting)."""

    env: str
    policy: str
    method: str
    setting: str
    records: list[EvaluationRecord] = field(default_factory=list)
    stats: dict[str, tuple[float, float, int]] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """``method (setting)`` for a model, the yardstick's name otherwise."""
        return self.method if self.setting == "-" else f"{self.method} ({self.setting})"


def _number(value: Any) -> float:
    """A JSON value as a float: ``None`` is NaN, a boolean 0 or 1."""
    return math.nan if value is None else float(value)


def _fixed_alpha_label(run_dir: Path, method: str) -> str:
    """``"SPMO alpha=0.3"`` for a fixed-alpha run (its ``config.yaml``), else ``method``.

    The label of the test-split report (:func:`torchrl_bv.report.runs.load_run`), so the
    runs of a grid over fixed alpha are one group per alpha, not one for the whole grid.
    """
    try:
        cfg = OmegaConf.to_container(OmegaConf.load(run_dir / CONFIG_FILE), resolve=False)
        meta = bool(cfg["method"]["meta"])  # type: ignore[index]
        alpha = (cfg.get("loss") or {}).get("alpha")  # type: ignore[union-attr]
    except Exception:  # no config.yaml or not a run's: the label evaluate wrote
        return method
    if meta or alpha is None:
        return method
    return f"{method} alpha={float(alpha):g}"


def _load(path: Path) -> EvaluationRecord:
    try:
        data = json.loads(path.read_text())
        settings = data["settings"]
        record = EvaluationRecord(
            path=path.parent,
            env=str(settings["env"]),
            policy=str(settings["policy"]),
            method=str(data.get("method", settings["policy"])),
            setting=str(data.get("setting", "-")),
            run_seed=None if data.get("run_seed") is None else int(data["run_seed"]),
            summary=dict(data["summary"]),
            episodes=list(data["episodes"]),
        )
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise RunDirectoryError(f"{path}: not a readable evaluation ({err}).") from None
    if record.run_seed is not None:
        record.method = _fixed_alpha_label(path.parent, record.method)
    results = path.parent / "results.json"
    if results.is_file():
        try:
            verdict = json.loads(results.read_text()).get("divergence") or {}
        except json.JSONDecodeError:
            verdict = {}
        record.diverged = bool(verdict.get("diverged"))
    return record


def find_evaluations(directory: Path, *, skip: Path | None = None) -> list[EvaluationRecord]:
    """Every ``evaluation.json`` at or below ``directory`` (``skip``: a folder to ignore)."""
    paths = sorted(Path(directory).rglob(EVALUATION_FILE))
    if skip is not None:
        paths = [p for p in paths if Path(skip).resolve() not in p.resolve().parents]
    return [_load(p) for p in paths]


def _order(group: EvaluationGroup) -> tuple:
    method_order = {"Mean": 0, "Worst": 1, "IDMO": 2, "SPMO": 3, "IDMO+MO": 4, "SPMO+MO": 5}
    yardstick = group.records[0].is_yardstick
    return (group.env, yardstick, group.policy, method_order.get(group.method, 9), group.method)


def _record_value(record: EvaluationRecord, key: str) -> float:
    if key == "planning_cpu_ms_per_step":
        value = record.summary.get("planning_cpu_seconds_per_step")
        return math.nan if value is None else 1e3 * float(value)
    return _number(record.summary.get(key))


def group_evaluations(records: Sequence[EvaluationRecord]) -> list[EvaluationGroup]:
    """Groups and summarises: over runs for models, over episodes for a yardstick."""
    groups: dict[tuple[str, str, str, str], EvaluationGroup] = {}
    for record in records:
        key = (record.env, record.policy, record.method, record.setting)
        groups.setdefault(key, EvaluationGroup(*key)).records.append(record)
    for group in groups.values():
        for _, summary_key, episode_key in CLOSED_LOOP_METRICS.get(group.env, ()):
            if group.records[0].is_yardstick and episode_key:
                values = [_number(e.get(episode_key)) for r in group.records for e in r.episodes]
            else:
                values = [_record_value(r, summary_key) for r in group.records]
            group.stats[summary_key] = mean_ci95(values)
    return sorted(groups.values(), key=_order)


def _table(groups: Sequence[EvaluationGroup], env: str) -> list[str]:
    metrics = CLOSED_LOOP_METRICS[env]
    header = ["policy", "method", "n", *[title for title, _, _ in metrics]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for group in groups:
        yardstick = group.records[0].is_yardstick
        episodes = sum(len(r.episodes) for r in group.records)
        runs = len(group.records)
        n = f"{episodes} episodes" if yardstick else f"{runs} seeds x {episodes / runs:g} episodes"
        cells = [group.policy, "-" if yardstick else group.label, n]
        cells += [
            format_stat(*group.stats[key], bounds=_RATE_BOUNDS if _is_rate(key) else None)
            for _, key, _ in metrics
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


_RATE_BOUNDS = (0.0, 1.0)  # a rate's valid range: its 95% CI is clipped to it


def _is_rate(summary_key: str) -> bool:
    return summary_key.endswith("_rate")


def _value_label(mean: float, rate: bool) -> str:
    if math.isnan(mean):
        return "n/a"
    return f"{mean:.2f}" if rate else f"{mean:.3g}"


def closed_loop_plot(groups: Sequence[EvaluationGroup], env: str) -> Figure | None:
    """The figure of :func:`closed_loop_figure` (``None`` when no drawn metric has a value).

    Every bar has its mean written beside it and a marker at its end, so that a rate of 0
    (no episode crashed, none timed out) reads as 0 instead of an empty panel.
    """
    keys = [k for k in _FIGURE_METRICS[env] if any(g.stats[k][2] for g in groups)]
    if not keys:
        return None
    titles = {key: title for title, key, _ in CLOSED_LOOP_METRICS[env]}
    cols = min(len(keys), PANELS_PER_ROW)
    rows = math.ceil(len(keys) / cols)
    height = max(3.0, 0.36 * len(groups) + 1.8)
    fig = Figure(figsize=(3.4 * cols + 2.0, height * rows))
    grid = fig.subplots(rows, cols, sharey=True, squeeze=False)
    for ax in grid.flat[len(keys) :]:
        fig.delaxes(ax)
    axes = list(grid.flat[: len(keys)])
    ys = list(range(len(groups)))
    colors = ["0.6" if g.records[0].is_yardstick else f"C{i % 10}" for i, g in enumerate(groups)]
    for ax, key in zip(axes, keys):
        rate = _is_rate(key)
        means = [g.stats[key][0] for g in groups]
        # whiskers of the interval clipped to a rate's range (ci_interval), asymmetric
        spans = [
            ci_interval(g.stats[key][0], g.stats[key][1], _RATE_BOUNDS if rate else None)
            for g in groups
        ]
        errs = [
            [max(m - lo, 0.0) for m, (lo, _) in zip(means, spans)],
            [max(hi - m, 0.0) for m, (_, hi) in zip(means, spans)],
        ]
        errs = [[0.0 if math.isnan(e) else e for e in side] for side in errs]
        ax.barh(ys, means, xerr=errs, capsize=3, color=colors, height=0.7)
        ax.scatter(means, ys, marker="|", s=160, c=colors, zorder=3)
        for y, mean, low, high in zip(ys, means, errs[0], errs[1]):
            end = 0.0 if math.isnan(mean) else mean + (high if mean >= 0 else -low)
            ax.annotate(
                _value_label(mean, rate),
                (end, y),
                xytext=(4 if mean >= 0 or math.isnan(mean) else -4, 0),
                textcoords="offset points",
                ha="left" if mean >= 0 or math.isnan(mean) else "right",
                va="center",
                fontsize=8,
            )
        ax.axvline(0.0, color="black", linewidth=0.6)
        unit = _UNITS.get(env, {}).get(key) or (
            "fraction of episodes" if rate else ("steps" if "step" in key else "summed reward")
        )
        ax.set_title(titles[key])
        ax.set_xlabel(unit)
        if rate:
            ax.set_xlim(0.0, 1.2)  # room for the labels of a rate of 1
            ax.set_xticks([0.0, 0.25, 0.5, 0.75, 1.0])
        else:
            ax.margins(x=0.25)
        ax.grid(alpha=0.3, axis="x")
    labels = [
        f"{g.policy} (no model)" if g.records[0].is_yardstick else f"{g.policy}: {g.label}"
        for g in groups
    ]
    for row in grid:  # the y axis is shared: label the first panel of every row
        row[0].set_yticks(ys)
        row[0].set_yticklabels(labels)
    axes[0].invert_yaxis()
    fig.suptitle(
        f"{env}: closed-loop episodes (bars: mean; whiskers: 95% CI over training seeds, "
        "over episodes for the grey yardsticks)"
    )
    fig.tight_layout()
    return fig


def closed_loop_figure(groups: Sequence[EvaluationGroup], env: str, out_dir: Path) -> Path | None:
    """Bars of the drawn closed-loop metrics of ``env`` (module docstring), one per group."""
    fig = closed_loop_plot(groups, env)
    if fig is None:
        return None
    return _save(fig, out_dir / f"{FIGURE_PREFIX}_{_slug(env)}.png")


def _json_number(x: float) -> float | None:
    return None if math.isnan(x) else x


def closed_loop_section(directory: Path, out_dir: Path) -> list[str]:
    """The report's closed-loop section (Markdown lines), its figures and ``closed_loop.json``.

    Returns no lines when no ``evaluation.json`` is found below ``directory``.
    """
    for stale in Path(out_dir).glob(f"{FIGURE_PREFIX}_*.png"):
        stale.unlink()
    records = find_evaluations(directory, skip=out_dir)
    if not records:
        return []
    groups = group_evaluations(records)
    lines = [
        "## Closed loop (torchrl-bv evaluate, evaluation.json)",
        "",
        "Model-predictive control in the real environment with each trained model. Model rows: "
        "mean over the runs (training seeds) of each run's episode mean ± the half-width of its "
        "95% CI; yardstick rows (no model): mean over the episodes ± 95% CI. Rates are "
        "fractions of episodes (timeout: the episode reached the step limit, max_steps, "
        "without terminating); plan CPU ms/step is the process CPU time of planning per real "
        "step; open-loop NLL H=10 is the model's raw NLL 10 steps ahead along the executed "
        "trajectories (nats).",
        "",
    ]
    for env in sorted({g.env for g in groups}):
        env_groups = [g for g in groups if g.env == env]
        if env not in CLOSED_LOOP_METRICS:
            continue
        lines += [f"### {env}", "", *_table(env_groups, env), ""]
        figure = closed_loop_figure(env_groups, env, Path(out_dir))
        if figure is not None:
            lines += [f"![{figure.stem}]({figure.name})", ""]
    diverged = [r for r in records if r.diverged]
    if diverged:
        lines += [
            "Included although their training was flagged as diverged (results.json; "
            "evaluated with include_diverged=true): "
            + ", ".join(f"{r.method} seed {r.run_seed}" for r in diverged)
            + ".",
            "",
        ]
    summary = [
        {
            "env": g.env,
            "policy": g.policy,
            "method": g.method,
            "setting": g.setting,
            "evaluations": [str(r.path) for r in g.records],
            "stats": {
                k: {"mean": _json_number(m), "ci95": _json_number(h), "n": n}
                for k, (m, h, n) in g.stats.items()
            },
        }
        for g in groups
    ]
    atomic_write_text(Path(out_dir) / "closed_loop.json", json.dumps(summary, indent=2) + "\n")
    return lines
