"""The report's figures, drawn with matplotlib's object API on the Agg canvas (no pyplot).

Using :class:`matplotlib.figure.Figure` with :class:`FigureCanvasAgg` writes PNGs on a
headless machine and leaves the global matplotlib backend of the caller untouched.
"""

from __future__ import annotations

import math
import re
import textwrap
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.scale import SymmetricalLogTransform

from torchrl_bv.files import atomic_write
from torchrl_bv.names import LOG_KEYS
from torchrl_bv.report.stats import ci_interval, mean_ci95
from torchrl_bv.report.summary import BOUNDS, Condition, final_epochs

__all__ = ["alpha_curves", "alpha_vs_w", "box_plots", "branch_shares", "metric_bars"]

_NLL_UNIT = "NLL (nats)"
_UNIT = (0.0, 1.0)  # alpha-bar and shares: their CI bands are clipped to it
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
            lo, hi = zip(*(ci_interval(m, h, _UNIT) for m, h in zip(means, cis)))
            ax.fill_between(ws, lo, hi, color=line.get_color(), alpha=0.2)
        seeds = sorted(
            {c.stats[LOG_KEYS.mean("alpha")][2] for pts in methods.values() for _, c in pts}
        )
        n = f"{seeds[0]}" if len(seeds) == 1 else f"{seeds[0]}-{seeds[-1]}"
        ax.set_title(f"{env}: learned alpha-bar vs meta-objective weight w ({n} seeds)")
        ax.set_xlabel("w, weight of the worst validation NLL (unitless)")
        used = final_epochs(
            (r for pts in methods.values() for _, c in pts for r in c.runs), last_epochs
        )
        ax.set_ylabel(f"alpha-bar, mean of {used} (unitless)")
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(0.0, 1.0)  # alpha lives in [0, 1], and so does its clipped CI band
        ax.grid(alpha=0.3)
        ax.legend(title="method (band: 95% CI over seeds)")
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"alpha_vs_w_{_slug(env)}.png"))
    return paths


def box_plots(conditions: Sequence[Condition], out_dir: Path, last_epochs: int) -> list[Path]:
    """Box plots of the final epochs' validation metrics, one horizontal box per condition.

    One figure per (environment, meta-objective setting); each box pools the final
    ``last_epochs`` epochs (or fewer, when fewer were logged) of every seed. The conditions
    share the vertical axis, labelled once, one colour per method family; an axis whose
    values span orders of magnitude is symmetric-log (every value stays visible).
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
        colours = _family_colours(conds)
        fig = Figure(figsize=(3.6 * len(present) + 2.4, max(3.0, 0.3 * len(conds) + 1.8)))
        axes = fig.subplots(1, len(present), sharey=True, squeeze=False)[0]
        ys = list(range(len(conds)))
        breaks = [y - 0.5 for y in ys[1:] if conds[y].family != conds[y - 1].family]
        for ax, (name, title, unit) in zip(axes, present):
            data = [[v for r in c.runs for v in r.last(name, last_epochs)] for c in conds]
            keep = [i for i, d in enumerate(data) if d]
            for i in keep:
                colour = colours[conds[i].family]
                ax.boxplot(
                    [data[i]],
                    positions=[i],
                    orientation="horizontal",
                    widths=0.6,
                    boxprops={"color": colour},
                    whiskerprops={"color": colour},
                    capprops={"color": colour},
                    medianprops={"color": "black"},
                    flierprops={"markeredgecolor": colour, "markersize": 4},
                )
            values = sorted(abs(v) for i in keep for v in data[i] if math.isfinite(v))
            if values and values[-1] > 30.0 * max(values[len(values) // 2], 1.0):
                linthresh = 10.0 ** math.floor(math.log10(max(values[len(values) // 2], 1.0)))
                ax.set_xscale("symlog", linthresh=linthresh)
                unit += f"\nsymmetric log, linear within ±{linthresh:g}"
            for b in breaks:
                ax.axhline(b, color="grey", linewidth=0.6, alpha=0.6)
            ax.set_title(title)
            ax.set_xlabel(unit)
            ax.grid(alpha=0.3, axis="x")
        axes[0].set_yticks(ys)
        axes[0].set_yticklabels([c.method for c in conds])
        for tick, cond in zip(axes[0].get_yticklabels(), conds):
            tick.set_color(colours[cond.family])
        axes[0].set_ylim(len(conds) - 0.5, -0.5)  # first condition on top, as in the table
        used = final_epochs((r for c in conds for r in c.runs), last_epochs)
        fig.suptitle(
            f"{env}, meta-objective {setting}: {used} of every seed\n"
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
        cols = min(3, len(methods))  # a variant is a panel of its own: wrap after three
        rows = math.ceil(len(methods) / cols)
        fig = Figure(figsize=(6.0 * cols, 4.4 * rows))
        for k, (method, conds) in enumerate(sorted(methods.items())):
            ax = fig.add_subplot(rows, cols, k + 1)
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
                band = [ci_interval(m, h, _UNIT) for m, h, _ in stats]
                line = ax.plot(epochs, means, label=cond.setting)[0]
                ax.fill_between(
                    epochs,
                    [lo for lo, _ in band],
                    [hi for _, hi in band],
                    color=line.get_color(),
                    alpha=0.15,
                )
            ax.set_title(textwrap.fill(f"{env}, {method}: alpha-bar per epoch", 60))
            ax.set_xlabel("epoch")
            ax.set_ylabel("alpha-bar = E[Beta meta-policy] (unitless)")
            ax.set_ylim(0.0, 1.0)
            ax.grid(alpha=0.3)
            ax.legend(
                title="meta-objective (line: mean, band: 95% CI over seeds, in [0, 1])",
                title_fontsize="small",
                fontsize="small",
                ncol=2 if len(conds) > 6 else 1,
            )
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"alpha_curves_{_slug(env)}.png"))
    return paths


def _family_colours(conditions: Sequence[Condition]) -> dict[str, str]:
    """One colour per method family (``SPMO`` and all its fixed alphas share one)."""
    families = list(dict.fromkeys(c.family for c in conditions))
    return {f: f"C{i % 10}" for i, f in enumerate(families)}


def _robust_axis(means: list[float], los: list[float], his: list[float]) -> tuple[dict, tuple]:
    """Scale and limits of a metric axis that the bulk of the means can be read on.

    A symmetric-log scale (linear within ±``linthresh``, a power of ten near the median
    ``|mean|``) when the largest ``|mean|`` is over 30 times the median one; the limits
    span the means and reach at most half that span further for the intervals, so that one
    seed pair's ±1e6 interval does not flatten the rest (whiskers beyond are cut and marked).
    """
    finite = [m for m in means if math.isfinite(m)]
    mags = sorted(abs(m) for m in finite)
    median = mags[len(mags) // 2] if mags else 1.0
    scale: dict = {"value": "linear"}
    forward = inverse = None
    if mags and mags[-1] > 30.0 * max(median, 1.0):
        linthresh = 10.0 ** math.floor(math.log10(max(median, 1.0)))
        scale = {"value": "symlog", "linthresh": linthresh}
        tr = SymmetricalLogTransform(10.0, linthresh, 1.0)
        forward, inverse = tr.transform, tr.inverted().transform
    f = (lambda x: x) if forward is None else (lambda x: float(forward([x])[0]))
    g = (lambda x: x) if inverse is None else (lambda x: float(inverse([x])[0]))
    tm = [f(m) for m in finite] or [0.0]
    lo_m, hi_m = min(tm), max(tm)
    span = hi_m - lo_m or max(abs(hi_m) * 0.2, 1.0)
    lo = max(min([f(x) for x in los if math.isfinite(x)] + [lo_m]), lo_m - 0.5 * span)
    hi = min(max([f(x) for x in his if math.isfinite(x)] + [hi_m]), hi_m + 0.5 * span)
    pad = 0.06 * (hi - lo)
    return scale, (g(lo - pad), g(hi + pad))


def metric_bars(
    conditions: Sequence[Condition], out_dir: Path, metrics: Sequence[tuple[str, str]]
) -> list[Path]:
    """Test-split metrics per condition, one panel per metric: mean and 95% CI over seeds.

    A dot per condition with its interval as whiskers, one colour per method family, the
    families separated by lines (a fixed-alpha grid is one block). Each metric gets its own
    horizontal axis (mean NLL and a 10-step open-loop NLL differ by orders of magnitude),
    symmetric-log when a few means dwarf the rest, and limited to the range the means
    need: whiskers cut at the edge end in an arrowhead. The conditions share the vertical
    axis, labelled once.
    """
    paths = []
    by_env: dict[str, list[Condition]] = defaultdict(list)
    for cond in conditions:
        by_env[cond.env].append(cond)
    for env, conds in by_env.items():
        present = [(t, k) for t, k in metrics if any(c.stats[k][2] for c in conds)]
        if not present:
            continue
        colours = _family_colours(conds)
        fig = Figure(figsize=(3.6 * len(present) + 2.4, max(3.0, 0.3 * len(conds) + 1.8)))
        axes = fig.subplots(1, len(present), sharey=True, squeeze=False)[0]
        ys = list(range(len(conds)))
        breaks = [y - 0.5 for y in ys[1:] if conds[y].family != conds[y - 1].family]
        for ax, (title, key) in zip(axes, present):
            means = [c.stats[key][0] for c in conds]
            band = [ci_interval(c.stats[key][0], c.stats[key][1]) for c in conds]
            scale, (xmin, xmax) = _robust_axis(means, [b[0] for b in band], [b[1] for b in band])
            ax.set_xscale(**scale)
            for y, cond, mean, (lo, hi) in zip(ys, conds, means, band):
                if not math.isfinite(mean):
                    continue
                colour = colours[cond.family]
                cut_lo, cut_hi = max(lo, xmin), min(hi, xmax)
                ax.errorbar(
                    [mean], [y], xerr=[[mean - cut_lo], [cut_hi - mean]],
                    fmt="o", color=colour, markersize=5, capsize=3, elinewidth=1.2,
                )  # fmt: skip
                for cut, edge, marker in ((lo < xmin, xmin, "<"), (hi > xmax, xmax, ">")):
                    if cut:
                        ax.plot([edge], [y], marker=marker, color=colour, markersize=6)
            ax.set_xlim(xmin, xmax)
            if xmin < 0.0 < xmax:
                ax.axvline(0.0, color="black", linewidth=0.6)
            for b in breaks:
                ax.axhline(b, color="grey", linewidth=0.6, alpha=0.6)
            ax.set_title(title.replace("test ", ""))
            xlabel = _NLL_UNIT
            if scale["value"] == "symlog":
                xlabel += f"\nsymmetric log, linear within ±{scale['linthresh']:g}"
            ax.set_xlabel(xlabel)
            ax.grid(alpha=0.3, axis="x")
        axes[0].set_yticks(ys)
        axes[0].set_yticklabels([c.label for c in conds])
        for tick, cond in zip(axes[0].get_yticklabels(), conds):
            tick.set_color(colours[cond.family])
        axes[0].set_ylim(len(conds) - 0.5, -0.5)  # first condition on top, as in the table
        n = sorted({c.stats[k][2] for c in conds for _, k in present} - {0})
        spread = (
            "one seed each, no CI"
            if n == [1]
            else f"dot: mean over {n[0] if len(n) == 1 else f'{n[0]}-{n[-1]}'} seeds, "
            "whiskers: 95% CI, cut at the axis where an arrowhead shows"
        )
        fig.suptitle(
            f"{env}: test-split NLL of the final models, colour: method family\n"
            f"({spread}; lower is better)"
        )
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"test_metrics_{_slug(env)}.png"))
    return paths


def branch_shares(conditions: Sequence[Condition], out_dir: Path, last_epochs: int) -> list[Path]:
    """SPMO's mean-branch share of the training mini-batches against the fixed alpha.

    One figure per environment with fixed-alpha conditions that logged
    ``train_mean_branch``: the share of mini-batches (and model columns) where
    ``L_mean >= alpha L_worst``, in the first epoch and in the final ``last_epochs``
    (or fewer, when fewer were logged); one minus it is the share on the worst branch.
    """
    paths = []
    by_env: dict[str, dict[str, list[Condition]]] = defaultdict(lambda: defaultdict(list))
    for cond in conditions:
        if cond.alpha is not None and any(r.scalars.get("train_mean_branch") for r in cond.runs):
            by_env[cond.env][cond.grid_name].append(cond)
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
                band = [ci_interval(m, h, BOUNDS[LOG_KEYS.train_mean_branch]) for m, h, _ in stats]
                yerr = [[m - lo for m, (lo, _) in zip(means, band)],
                        [hi - m for m, (_, hi) in zip(means, band)]]  # fmt: skip
                used = final_epochs((r for c in conds for r in c.runs), last_epochs)
                name = f"{family}, " + (label if which == "first" else used)
                ax.errorbar(
                    alphas, means, yerr=yerr, linestyle=style, marker="o", capsize=3, label=name
                )
        ax.set_title(f"{env}: SPMO mini-batches on the mean branch")
        ax.set_xlabel("fixed alpha (unitless)")
        ax.set_ylabel("share with L_mean >= alpha L_worst (0-1)")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.legend(
            title="mean, 95% CI over seeds (in [0, 1]); 1 - share: worst branch",
            title_fontsize="small",
            fontsize="small",
        )
        fig.tight_layout()
        paths.append(_save(fig, out_dir / f"branch_share_{_slug(env)}.png"))
    return paths
