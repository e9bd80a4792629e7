"""The online part of a report: ``mbrl.json`` files of ``torchrl-bv mbrl``.

Every ``mbrl.json`` below the report's directory is read with the ``config.yaml`` beside
it (environment, method, seed). Runs are grouped by (environment, method); a fixed-alpha
run's method is labelled with its alpha (``SPMO alpha=0.3``). Iteration ``i`` of a group
is the mean over its runs (seeds) of their iteration-``i`` records, with the half-width of
the 95% CI over seeds (Student t); its x position is the mean over the seeds of the real
environment steps flown by then (``env_steps``). Written into the report:

- ``online_<env>.png``: one panel per metric the environment registry draws
  (``Metric.figure``: LunarLander success, crash, out-of-bounds and timeout rates, return,
  the graded outcome; predator-prey capture rate, first capture step, return) against the
  environment steps, one curve per method with its 95% CI band;
- a section of ``report.md``: per method, the last iteration that every seed reached
  (those metrics, the planning model's NLL along its episodes, alpha-bar);
- ``online.json``: every iteration's numbers at full precision.

The module imports no torch.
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

from torchrl_bv.environments import ENVIRONMENTS
from torchrl_bv.experiment.errors import RunDirectoryError
from torchrl_bv.files import atomic_write_text
from torchrl_bv.names import CONFIG_FILE, MBRL_FILE, ONLINE_KEYS
from torchrl_bv.report.figures import _save, _slug
from torchrl_bv.report.stats import ci_interval, mean_ci95
from torchrl_bv.report.summary import format_stat

__all__ = ["OnlineGroup", "OnlineRun", "find_online_runs", "group_online_runs", "online_section"]

FIGURE_PREFIX = "online"
PANELS_PER_ROW = 4
#: Columns of the table after the registry's metrics: (title, record key).
EXTRA_COLUMNS: tuple[tuple[str, str], ...] = (
    ("model NLL along episodes", ONLINE_KEYS.model_nll_mean),
    ("alpha-bar", ONLINE_KEYS.alpha_mean),
)
_UNIT = (0.0, 1.0)


@dataclass
class OnlineRun:
    """One ``mbrl.json`` and what its ``config.yaml`` says of the run."""

    path: Path
    env: str
    method: str
    seed: int
    records: list[dict[str, Any]]


@dataclass
class OnlineGroup:
    """The runs (seeds) of one (environment, method) and their statistics per iteration.

    ``stats[i][key]`` is ``(mean, ci95 half-width, n)`` over the runs that reached
    iteration ``i``.
    """

    env: str
    method: str
    runs: list[OnlineRun] = field(default_factory=list)
    stats: list[dict[str, tuple[float, float, int]]] = field(default_factory=list)

    @property
    def common_iterations(self) -> int:
        """Iterations every run of the group finished."""
        return min(len(r.records) for r in self.runs)


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def _label(cfg: dict[str, Any]) -> str:
    method = cfg.get("method") or {}
    label = str(method.get("label", "-"))
    alpha = (cfg.get("loss") or {}).get("alpha")
    if not method.get("meta") and alpha is not None:
        return f"{label} alpha={float(alpha):g}"
    return label


def _load(path: Path) -> OnlineRun:
    try:
        records = json.loads(path.read_text())
        cfg = OmegaConf.to_container(OmegaConf.load(path.parent / CONFIG_FILE), resolve=False)
        assert isinstance(cfg, dict) and isinstance(records, list)
        return OnlineRun(path.parent, str(cfg["env"]), _label(cfg), int(cfg["seed"]), records)
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError, AssertionError) as err:
        raise RunDirectoryError(f"{path}: not a readable mbrl run ({err}).") from None


def find_online_runs(directory: str | Path, *, skip: Path | None = None) -> list[OnlineRun]:
    """Every ``mbrl.json`` at or below ``directory`` (``skip``: a folder to ignore)."""
    paths = sorted(Path(directory).rglob(MBRL_FILE))
    if skip is not None:
        paths = [p for p in paths if Path(skip).resolve() not in p.resolve().parents]
    return [_load(p) for p in paths]


def _keys(env: str) -> list[str]:
    metrics = [m.summary_key for m in ENVIRONMENTS[env].metrics] if env in ENVIRONMENTS else []
    return [ONLINE_KEYS.env_steps, *metrics, *(key for _, key in EXTRA_COLUMNS)]


def group_online_runs(runs: Sequence[OnlineRun]) -> list[OnlineGroup]:
    """Groups by (environment, method) and summarises every iteration over the seeds.

    Raises:
        RunDirectoryError: a seed twice in a group (the same run copied, or two settings).

    Examples:
        >>> runs = [OnlineRun(Path(f"r{s}"), "predator_prey", "Mean", s,
        ...                   [{"env_steps": 10 + s, "capture_rate": c}])
        ...         for s, c in ((0, 0.0), (1, 1.0))]
        >>> group = group_online_runs(runs)[0]
        >>> group.stats[0]["env_steps"][0], group.stats[0]["capture_rate"][:2]
        (10.5, (0.5, 6.353))
    """
    groups: dict[tuple[str, str], OnlineGroup] = {}
    for run in runs:
        group = groups.setdefault((run.env, run.method), OnlineGroup(run.env, run.method))
        if any(other.seed == run.seed for other in group.runs):
            raise RunDirectoryError(
                f"{run.path}: seed {run.seed} of {run.env} {run.method} twice in the report "
                "(two runs with other settings? report their directories separately)."
            )
        group.runs.append(run)
    for group in groups.values():
        longest = max(len(r.records) for r in group.runs)
        for i in range(longest):
            reached = [r.records[i] for r in group.runs if len(r.records) > i]
            group.stats.append(
                {k: mean_ci95([_number(rec.get(k)) for rec in reached]) for k in _keys(group.env)}
            )
    return sorted(groups.values(), key=lambda g: (g.env, g.method))


def online_plot(groups: Sequence[OnlineGroup], env: str) -> Figure | None:
    """The figure of :func:`online_section` for ``env`` (``None``: nothing to draw)."""
    metrics = [m for m in ENVIRONMENTS[env].metrics if m.figure]
    keys = [m for m in metrics if any(s[m.summary_key][2] for g in groups for s in g.stats)]
    if not keys or not groups:
        return None
    cols = min(len(keys), PANELS_PER_ROW)
    rows = math.ceil(len(keys) / cols)
    fig = Figure(figsize=(4.2 * cols, 3.4 * rows))
    grid = fig.subplots(rows, cols, squeeze=False)
    for ax in grid.flat[len(keys) :]:
        fig.delaxes(ax)
    for ax, metric in zip(grid.flat, keys):
        key = metric.summary_key
        for i, group in enumerate(groups):
            xs = [s[ONLINE_KEYS.env_steps][0] for s in group.stats]
            means = [s[key][0] for s in group.stats]
            bounds = _UNIT if metric.rate else None
            band = [
                ci_interval(m, h, bounds) if not math.isnan(m) else (math.nan, math.nan)
                for m, h, _ in (s[key] for s in group.stats)
            ]
            color = f"C{i % 10}"
            ax.plot(xs, means, marker="o", markersize=3, color=color, label=group.method)
            ax.fill_between(xs, [b[0] for b in band], [b[1] for b in band], color=color, alpha=0.2)
        ax.set_title(metric.title)
        ax.set_xlabel("real environment steps")
        ax.set_ylabel("fraction of episodes" if metric.rate else (metric.unit or metric.title))
        if metric.rate:
            ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    grid.flat[0].legend(fontsize=8)
    fig.suptitle(f"{env}: online model-based RL (mean over seeds, band: 95% CI)")
    fig.tight_layout()
    return fig


def _table(groups: Sequence[OnlineGroup], env: str) -> list[str]:
    metrics = ENVIRONMENTS[env].metrics
    columns = [(m.title, m.summary_key, m.rate) for m in metrics]
    columns += [(title, key, key == ONLINE_KEYS.alpha_mean) for title, key in EXTRA_COLUMNS]
    header = ["method", "seeds", "iteration", "env steps", *(title for title, _, _ in columns)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for group in groups:
        last = group.common_iterations - 1
        if last < 0:
            continue
        stats = group.stats[last]
        cells = [group.method, str(len(group.runs)), str(last)]
        cells.append(format_stat(*stats[ONLINE_KEYS.env_steps]))
        cells += [
            format_stat(*stats[key], bounds=_UNIT if bounded else None)
            for _, key, bounded in columns
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _json_number(x: float) -> float | None:
    return None if math.isnan(x) else x


def online_section(directory: str | Path, out_dir: str | Path) -> list[str]:
    """The report's online section (Markdown lines), its figures and ``online.json``.

    Returns no lines when no ``mbrl.json`` is found below ``directory``.
    """
    out_dir = Path(out_dir)
    for stale in out_dir.glob(f"{FIGURE_PREFIX}_*.png"):
        stale.unlink()
    runs = find_online_runs(directory, skip=out_dir)
    if not runs:
        return []
    groups = group_online_runs(runs)
    lines = [
        "## Online model-based RL (torchrl-bv mbrl, mbrl.json)",
        "",
        "Each iteration flies MPC episodes with the current model, appends them to the "
        "run's dataset and trains the model on. Per method, the last iteration every seed "
        "finished: mean over the seeds ± the half-width of its 95% CI; env steps are the "
        "real steps flown by the loop (the starting dataset not counted); the model NLL is "
        "the raw one-step NLL of the model that planned the iteration's episodes, along "
        "them (nats); alpha-bar is after the iteration's training. The figure draws every "
        "iteration against the environment steps.",
        "",
    ]
    for env in sorted({g.env for g in groups}):
        if env not in ENVIRONMENTS:
            continue
        env_groups = [g for g in groups if g.env == env]
        lines += [f"### {env}", "", *_table(env_groups, env), ""]
        fig = online_plot(env_groups, env)
        if fig is not None:
            path = _save(fig, out_dir / f"{FIGURE_PREFIX}_{_slug(env)}.png")
            lines += [f"![{path.stem}]({path.name})", ""]
    summary = [
        {
            "env": g.env,
            "method": g.method,
            "runs": [str(r.path) for r in g.runs],
            "iterations": [
                {
                    k: {"mean": _json_number(m), "ci95": _json_number(h), "n": n}
                    for k, (m, h, n) in stats.items()
                }
                for stats in g.stats
            ],
        }
        for g in groups
    ]
    atomic_write_text(out_dir / "online.json", json.dumps(summary, indent=2) + "\n")
    return lines
