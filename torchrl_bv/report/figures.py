"""The report's figures, drawn with matplotlib's object API on the Agg canvas (no pyplot).

Using :class:`matplotlib.figure.Figure` with :class:`FigureCanvasAgg` writes PNGs on a
headless machine and leaves the global matplotlib backend of the caller untouched.
"""

from __future__ import annotations

import math
import re
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from torchrl_bv.report.stats import mean_ci95
from torchrl_bv.report.summary import Condition

__all__ = ["alpha_curves", "alpha_vs_w", "box_plots", "metric_bars"]

_NLL_UNIT = "NLL (nats)"
_BOX_METRICS = (
    ("val_meta", "validation meta-objective", _NLL_UNIT),
    ("val_nll_mean", "validation mean NLL", _NLL_UNIT),
    ("val_nll_worst", "validation worst NLL", _NLL_UNIT),
)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_").lower()


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return path


def alpha_vs_w(conditions: Sequence[Condition], out_dir: Path, last_epochs: int) -> list[Path]:
    """Learned alpha-bar versus the meta-objective weight ``w``: mean and 95% CI over seeds.

    One figure per environment, one line per meta-optimised method. Nothing is drawn for
    an environment without weighted meta-optimised runs at two values of w or more.
    """
    paths = []
    by_env: dict[str, dict[str, list[tuple[float, Condition]]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for cond in conditions:
        w = cond.runs[0].w
        if w is not None and cond.runs[0].meta and not math.isnan(cond.stats["alpha_mean"][0]):
            by_env[cond.env][cond.method].append((w, cond))
    for env, methods in by_env.items():
        if all(len({w for w, _ in points}) < 2 for points in methods.values()):
            continue  # a single w is no curve
        fig = Figure(figsize=(6.4, 4.4))
        ax = fig.add_subplot()
        for method, points in sorted(methods.items()):
            points.sort(key=lambda p: p[0])
            ws = [w for w, _ in points]
            means = [c.stats["alpha_mean"][0] for _, c in points]
            cis = [c.stats["alpha_mean"][1] for _, c in points]
            line = ax.plot(ws, means, marker="o", label=method)[0]
            lo = [m - (0.0 if math.isnan(h) else h) for m, h in zip(means, cis)]
            hi = [m + (0.0 if math.isnan(h) else h) for m, h in zip(means, cis)]
            ax.fill_between(ws, lo, hi, color=line.get_color(), alpha=0.2)
        ax.set_title(f"{env}: learned alpha-bar vs meta-objective weight w")
        ax.set_xlabel("w, weight of the worst validation NLL (unitless)")
        ax.set_ylabel(f"alpha-bar, mean of final {last_epochs} epochs (unitless)")
        ax.set_xlim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(title="method (band: 95% CI over seeds)")
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"alpha_vs_w_{_slug(env)}.png"))
    return paths


def box_plots(conditions: Sequence[Condition], out_dir: Path, last_epochs: int) -> list[Path]:
    """Box plots of the final epochs' validation metrics, one box per method.

    One figure per (environment, meta-objective setting); each box pools the final
    ``last_epochs`` epochs of every seed.
    """
    paths = []
    panels: dict[tuple[str, str], list[Condition]] = defaultdict(list)
    for cond in conditions:
        panels[(cond.env, cond.setting)].append(cond)
    for (env, setting), conds in panels.items():
        present = [
            m for m in _BOX_METRICS if any(r.scalars.get(m[0]) for c in conds for r in c.runs)
        ]
        if not present:
            continue
        fig = Figure(figsize=(4.2 * len(present), 4.4))
        for k, (name, title, unit) in enumerate(present):
            ax = fig.add_subplot(1, len(present), k + 1)
            data = [[v for r in c.runs for v in r.last(name, last_epochs)] for c in conds]
            keep = [i for i, d in enumerate(data) if d]
            ax.boxplot([data[i] for i in keep])
            ax.set_xticks(range(1, len(keep) + 1))
            ax.set_xticklabels([conds[i].method for i in keep], rotation=20)
            ax.set_title(title)
            ax.set_xlabel("method")
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3, axis="y")
        fig.suptitle(f"{env}, meta-objective {setting}: final {last_epochs} epochs of every seed")
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"boxplots_{_slug(env)}_{_slug(setting)}.png"))
    return paths


def alpha_curves(conditions: Sequence[Condition], out_dir: Path) -> list[Path]:
    """alpha-bar per epoch (mean over seeds, 95% CI band), one panel per meta-optimised method."""
    paths = []
    by_env: dict[str, dict[str, list[Condition]]] = defaultdict(lambda: defaultdict(list))
    for cond in conditions:
        if cond.runs[0].meta and any(r.scalars.get("alpha_mean") for r in cond.runs):
            by_env[cond.env][cond.method].append(cond)
    for env, methods in by_env.items():
        fig = Figure(figsize=(6.0 * len(methods), 4.4))
        for k, (method, conds) in enumerate(sorted(methods.items())):
            ax = fig.add_subplot(1, len(methods), k + 1)
            for cond in conds:
                epochs = sorted({e for r in cond.runs for e in r.scalars.get("alpha_mean", {})})
                stats = [
                    mean_ci95([r.scalars["alpha_mean"].get(e, math.nan) for r in cond.runs])
                    for e in epochs
                ]
                means = [s[0] for s in stats]
                half = [0.0 if math.isnan(s[1]) else s[1] for s in stats]
                line = ax.plot(epochs, means, label=cond.setting)[0]
                ax.fill_between(
                    epochs,
                    [m - h for m, h in zip(means, half)],
                    [m + h for m, h in zip(means, half)],
                    color=line.get_color(),
                    alpha=0.15,
                )
            ax.set_title(f"{env}, {method}: alpha-bar per epoch")
            ax.set_xlabel("epoch")
            ax.set_ylabel("alpha-bar = E[Beta meta-policy] (unitless)")
            ax.set_ylim(0.0, 1.0)
            ax.grid(alpha=0.3)
            ax.legend(title="meta-objective", fontsize="small", ncol=2 if len(conds) > 6 else 1)
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"alpha_curves_{_slug(env)}.png"))
    return paths


def metric_bars(
    conditions: Sequence[Condition], out_dir: Path, metrics: Sequence[tuple[str, str]]
) -> list[Path]:
    """Test-split metrics per condition as bars with 95% CI error bars, one figure per env."""
    paths = []
    by_env: dict[str, list[Condition]] = defaultdict(list)
    for cond in conditions:
        by_env[cond.env].append(cond)
    for env, conds in by_env.items():
        present = [(t, k) for t, k in metrics if any(c.stats[k][2] for c in conds)]
        if not present:
            continue
        fig = Figure(figsize=(min(16.0, max(6.4, 0.35 * len(conds) * len(present) + 2.0)), 4.6))
        ax = fig.add_subplot()
        width = 0.8 / len(conds)
        for i, cond in enumerate(conds):
            xs = [j + (i - (len(conds) - 1) / 2) * width for j in range(len(present))]
            means = [cond.stats[k][0] for _, k in present]
            errs = [0.0 if math.isnan(cond.stats[k][1]) else cond.stats[k][1] for _, k in present]
            ax.bar(xs, means, width=width, yerr=errs, capsize=3, label=cond.label)
        ax.set_xticks(range(len(present)))
        ax.set_xticklabels([t.replace("test ", "") for t, _ in present])
        ax.set_title(f"{env}: test-split metrics of the final models (95% CI over seeds)")
        ax.set_xlabel("metric")
        ax.set_ylabel(_NLL_UNIT)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize="small", ncol=max(1, len(conds) // 8))
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"test_metrics_{_slug(env)}.png"))
    return paths
