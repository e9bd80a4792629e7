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

from torchrl_bv.files import atomic_write
from torchrl_bv.names import LOG_KEYS
from torchrl_bv.report.stats import mean_ci95
from torchrl_bv.report.summary import Condition

__all__ = ["alpha_curves", "alpha_vs_w", "box_plots", "branch_shares", "metric_bars"]

_NLL_UNIT = "NLL (nats)"
_BOX_METRICS = (
    (LOG_KEYS.val_meta, "validation meta-objective", _NLL_UNIT),
    ("val_nll_mean", "validation mean NLL", _NLL_UNIT),
    ("val_nll_worst", "validation worst NLL", _NLL_UNIT),
)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_").lower()


def _save(fig: Figure, path: Path) -> Path:
    """Writes the PNG under a temporary name, then renames it (never a half-written figure)."""
    FigureCanvasAgg(fig)
    return atomic_write(path, lambda f: fig.savefig(f, dpi=110, format="png"))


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
        if (
            w is not None
            and cond.runs[0].meta
            and not math.isnan(cond.stats[LOG_KEYS.mean("alpha")][0])
        ):
            by_env[cond.env][cond.method].append((w, cond))
    for env, methods in by_env.items():
        if all(len({w for w, _ in points}) < 2 for points in methods.values()):
            continue  # a single w is no curve
        fig = Figure(figsize=(6.4, 4.4))
        ax = fig.add_subplot()
        for method, points in sorted(methods.items()):
            points.sort(key=lambda p: p[0])
            ws = [w for w, _ in points]
            means = [c.stats[LOG_KEYS.mean("alpha")][0] for _, c in points]
            cis = [c.stats[LOG_KEYS.mean("alpha")][1] for _, c in points]
            line = ax.plot(ws, means, marker="o", label=method)[0]
            lo = [m - (0.0 if math.isnan(h) else h) for m, h in zip(means, cis)]
            hi = [m + (0.0 if math.isnan(h) else h) for m, h in zip(means, cis)]
            ax.fill_between(ws, lo, hi, color=line.get_color(), alpha=0.2)
        seeds = sorted(
            {c.stats[LOG_KEYS.mean("alpha")][2] for pts in methods.values() for _, c in pts}
        )
        n = f"{seeds[0]}" if len(seeds) == 1 else f"{seeds[0]}-{seeds[-1]}"
        ax.set_title(f"{env}: learned alpha-bar vs meta-objective weight w ({n} seeds)")
        ax.set_xlabel("w, weight of the worst validation NLL (unitless)")
        ax.set_ylabel(f"alpha-bar, mean of final {last_epochs} epochs (unitless)")
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(0.0, 1.0)  # alpha lives in [0, 1]; a wide CI band is clipped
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
        fig.suptitle(
            f"{env}, meta-objective {setting}: final {last_epochs} epochs of every seed "
            "(box: quartiles, line: median, whiskers: 1.5 IQR; lower is better)"
        )
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"boxplots_{_slug(env)}_{_slug(setting)}.png"))
    return paths


def alpha_curves(conditions: Sequence[Condition], out_dir: Path) -> list[Path]:
    """alpha-bar per epoch (mean over seeds, 95% CI band), one panel per meta-optimised method."""
    paths = []
    by_env: dict[str, dict[str, list[Condition]]] = defaultdict(lambda: defaultdict(list))
    for cond in conditions:
        if cond.runs[0].meta and any(r.scalars.get(LOG_KEYS.mean("alpha")) for r in cond.runs):
            by_env[cond.env][cond.method].append(cond)
    for env, methods in by_env.items():
        fig = Figure(figsize=(6.0 * len(methods), 4.4))
        for k, (method, conds) in enumerate(sorted(methods.items())):
            ax = fig.add_subplot(1, len(methods), k + 1)
            for cond in conds:
                epochs = sorted(
                    {e for r in cond.runs for e in r.scalars.get(LOG_KEYS.mean("alpha"), {})}
                )
                stats = [
                    mean_ci95(
                        [r.scalars[LOG_KEYS.mean("alpha")].get(e, math.nan) for r in cond.runs]
                    )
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
            ax.legend(
                title="meta-objective (line: mean, band: 95% CI over seeds)",
                title_fontsize="small",
                fontsize="small",
                ncol=2 if len(conds) > 6 else 1,
            )
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"alpha_curves_{_slug(env)}.png"))
    return paths


def metric_bars(
    conditions: Sequence[Condition], out_dir: Path, metrics: Sequence[tuple[str, str]]
) -> list[Path]:
    """Test-split metrics per condition, one panel per metric, with 95% CI error bars.

    Each metric gets its own horizontal axis (mean NLL and a 10-step open-loop NLL differ by
    orders of magnitude); the conditions share the vertical axis, labelled once.
    """
    paths = []
    by_env: dict[str, list[Condition]] = defaultdict(list)
    for cond in conditions:
        by_env[cond.env].append(cond)
    for env, conds in by_env.items():
        present = [(t, k) for t, k in metrics if any(c.stats[k][2] for c in conds)]
        if not present:
            continue
        fig = Figure(figsize=(3.6 * len(present) + 1.6, max(3.0, 0.32 * len(conds) + 1.8)))
        axes = fig.subplots(1, len(present), sharey=True, squeeze=False)[0]
        ys = list(range(len(conds)))
        colors = [f"C{i % 10}" for i in ys]
        for ax, (title, key) in zip(axes, present):
            means = [c.stats[key][0] for c in conds]
            errs = [0.0 if math.isnan(c.stats[key][1]) else c.stats[key][1] for c in conds]
            ax.barh(ys, means, xerr=errs, capsize=3, color=colors, height=0.7)
            ax.axvline(0.0, color="black", linewidth=0.6)
            ax.set_title(title.replace("test ", ""))
            ax.set_xlabel(_NLL_UNIT)
            ax.grid(alpha=0.3, axis="x")
        axes[0].set_yticks(ys)
        axes[0].set_yticklabels([c.label for c in conds])
        axes[0].invert_yaxis()  # first condition on top, as in the table
        n = sorted({c.stats[k][2] for c in conds for _, k in present} - {0})
        spread = (
            "one seed each, no CI"
            if n == [1]
            else f"bars: mean over {n[0] if len(n) == 1 else f'{n[0]}-{n[-1]}'} seeds, "
            "whiskers: 95% CI"
        )
        fig.suptitle(f"{env}: test-split NLL of the final models ({spread}; lower is better)")
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"test_metrics_{_slug(env)}.png"))
    return paths


def branch_shares(conditions: Sequence[Condition], out_dir: Path, last_epochs: int) -> list[Path]:
    """SPMO's mean-branch share of the training mini-batches against the fixed alpha.

    One figure per environment with fixed-alpha conditions that logged
    ``train_mean_branch``: the share of mini-batches (and model columns) where
    ``L_mean >= alpha L_worst``, in the first epoch and in the final ``last_epochs``;
    one minus it is the share on the worst branch.
    """
    paths = []
    by_env: dict[str, dict[str, list[Condition]]] = defaultdict(lambda: defaultdict(list))
    for cond in conditions:
        if cond.alpha is not None and any(r.scalars.get("train_mean_branch") for r in cond.runs):
            by_env[cond.env][cond.family].append(cond)
    for env, families in by_env.items():
        fig = Figure(figsize=(6.4, 4.4))
        ax = fig.add_subplot()
        for family, conds in sorted(families.items()):
            conds.sort(key=lambda c: c.alpha)
            alphas = [c.alpha for c in conds]
            for which, label, style in (("first", "first epoch", "--"), ("last", "final", "-")):
                stats = []
                for c in conds:
                    per_run = []
                    for r in c.runs:
                        series = r.scalars.get("train_mean_branch", {})
                        if not series:
                            continue
                        if which == "first":
                            per_run.append(series[min(series)])
                        else:
                            tail = r.last("train_mean_branch", last_epochs)
                            per_run.append(sum(tail) / len(tail))
                    stats.append(mean_ci95(per_run))
                means = [s[0] for s in stats]
                half = [0.0 if math.isnan(s[1]) else s[1] for s in stats]
                name = f"{family}, {label}" + (f" {last_epochs} epochs" if which == "last" else "")
                ax.errorbar(
                    alphas, means, yerr=half, linestyle=style, marker="o", capsize=3, label=name
                )
        ax.set_title(f"{env}: SPMO mini-batches on the mean branch")
        ax.set_xlabel("fixed alpha (unitless)")
        ax.set_ylabel("share with L_mean >= alpha L_worst (0-1)")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.legend(
            title="mean, 95% CI over seeds; 1 - share: worst branch",
            title_fontsize="small",
            fontsize="small",
        )
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"branch_share_{_slug(env)}.png"))
    return paths
