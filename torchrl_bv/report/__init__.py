"""Reports of runs and sweeps: PNG figures and a Markdown table (``torchrl-bv report``).

:func:`make_report` reads every run below a directory (its ``config.yaml``, the torchrl
``CSVLogger`` scalars in ``logs/`` and ``results.json``), groups the runs into conditions
(:func:`~torchrl_bv.report.summary.group_runs`: environment, method, meta-objective setting
and every other setting of ``config.yaml`` but the seed and those of
:data:`~torchrl_bv.report.runs.NOT_THE_EXPERIMENT`, so that only seeds are pooled; a
seed twice in a condition is refused), and writes into ``OUT``:

- ``alpha_vs_w_<env>.png``: learned alpha-bar versus w, mean and 95% CI over seeds;
- ``boxplots_<env>_<setting>.png``: final-epoch validation meta-objective, mean and worst NLL;
- ``alpha_curves_<env>.png``: alpha-bar per epoch;
- ``test_metrics_<env>.png``: the test-split metrics of ``results.json``;
- ``report.md``: the tables (mean ± 95% CI half-width over seeds) and links to the figures;
- ``summary.json``: the same numbers at full precision;
- with ``evaluation.json`` files of ``torchrl-bv evaluate`` below the directory, a closed-loop
  section, ``closed_loop_<env>.png`` and ``closed_loop.json`` (:mod:`.evaluation`);
- with ``mbrl.json`` files of ``torchrl-bv mbrl`` below the directory, an online section,
  ``online_<env>.png`` (rates and scores against environment steps, one curve per method,
  95% CI over seeds) and ``online.json`` (:mod:`.online`). Those runs are left out of the
  offline tables and figures above (their epochs train on a growing dataset).

Runs whose ``results.json`` records a divergence
(:mod:`torchrl_bv.experiment.divergence`) are left out of the tables and figures (their NLL
of 1e12 would swamp every mean) and listed, with the reason, under "Diverged runs" in
``report.md`` and as ``divergence`` entries at the end of ``summary.json``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from torchrl_bv._checks import is_int
from torchrl_bv.experiment.errors import ConfigError, RunDirectoryError
from torchrl_bv.files import atomic_write_text
from torchrl_bv.report.evaluation import closed_loop_section
from torchrl_bv.report.figures import (
    alpha_curves,
    alpha_vs_w,
    box_plots,
    branch_shares,
    metric_bars,
)
from torchrl_bv.report.grid import grid_figure, grid_panels, grid_table
from torchrl_bv.report.online import online_section
from torchrl_bv.report.runs import RunRecord, find_runs, load_run, read_scalar_csv
from torchrl_bv.report.stats import ci_interval, mean_ci95
from torchrl_bv.report.summary import (
    BOUNDS,
    TEST_METRICS,
    VALIDATION_METRICS,
    Condition,
    final_epochs,
    group_runs,
    markdown_table,
    reference_settings,
    summarise,
)

__all__ = [
    "Condition",
    "RunRecord",
    "find_runs",
    "load_run",
    "make_report",
    "mean_ci95",
    "read_scalar_csv",
]


_FIGURE_PREFIXES = (
    "alpha_vs_w",
    "alpha_curves",
    "boxplots",
    "test_metrics",
    "grid",
    "branch_share",
)


def _json_number(x: float) -> float | None:
    return None if math.isnan(x) else x


def _json_stat(key: str, mean: float, half: float, n: int) -> dict:
    lo, hi = ci_interval(mean, half, BOUNDS.get(key)) if not math.isnan(half) else (math.nan,) * 2
    return {
        "mean": _json_number(mean),
        "ci95": _json_number(half),
        "n": n,
        "ci95_low": _json_number(lo),
        "ci95_high": _json_number(hi),
    }


def make_report(
    directory: str | Path, *, out_dir: str | Path | None = None, last_epochs: int = 5
) -> Path:
    """Writes the figures, ``report.md`` and ``summary.json`` of a run or sweep directory.

    Args:
        directory (str or Path): a run directory, or any directory holding runs below it.

    Keyword Args:
        out_dir (str or Path, optional): where to write; defaults to ``directory/report``.
        last_epochs (int): final epochs averaged per run (box plots pool them). Defaults to 5.

    Returns:
        The output directory.

    Examples:
        >>> import json, pathlib, tempfile
        >>> from omegaconf import OmegaConf
        >>> from torchrl.record.loggers.csv import CSVLogger
        >>> run = pathlib.Path(tempfile.mkdtemp())
        >>> cfg = {"env": "lunar_lander", "seed": 0, "method": {"label": "SPMO+MO", "meta": True},
        ...        "meta_objective": {"w": 0.5}}
        >>> _ = (run / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
        >>> logger = CSVLogger(exp_name="train", log_dir=str(run / "logs"))
        >>> for epoch, alpha in enumerate([0.5, 0.6, 0.7]):
        ...     logger.log_scalar("alpha_mean", alpha, step=epoch)
        >>> out = make_report(run, last_epochs=2)
        >>> stats = json.loads((out / "summary.json").read_text())[0]["stats"]
        >>> round(stats["alpha_mean"]["mean"], 6), stats["alpha_mean"]["n"]
        (0.65, 1)
        >>> sorted(p.name for p in out.glob("*.png"))
        ['alpha_curves_lunar_lander.png']
    """
    if not is_int(last_epochs) or last_epochs < 1:
        raise ConfigError(f"last_epochs: expected an integer >= 1, got {last_epochs!r}.")
    directory = Path(directory)
    found = find_runs(directory)
    # torchrl-bv mbrl runs (their config has the mbrl node) are the online section's
    runs = [r for r in found if not any(k.startswith("mbrl.") for k in r.settings)]
    out = Path(out_dir) if out_dir is not None else directory / "report"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunDirectoryError(
            f"{out}: cannot create the report directory ({err.strerror or err})."
        ) from None
    if not runs:  # only torchrl-bv mbrl runs
        lines = [
            f"# torchrl-bv report: {directory}",
            "",
            f"{len(found)} online runs (torchrl-bv mbrl).",
            "",
            *online_section(directory, out),
            *closed_loop_section(directory, out),
        ]
        atomic_write_text(out / "report.md", "\n".join(lines))
        atomic_write_text(out / "summary.json", "[]\n")
        return out
    for stale in (p for prefix in _FIGURE_PREFIXES for p in out.glob(f"{prefix}_*.png")):
        stale.unlink()  # figures of an earlier report of this directory
    # Grouped with the diverged runs, so that a seed twice in a condition is refused either way.
    grouped = group_runs(runs)
    label_of = {r.path: c.label for c in grouped for r in c.runs}
    diverged = [r for r in runs if r.divergence is not None]
    for cond in grouped:
        cond.runs = [r for r in cond.runs if r.divergence is None]
    conditions = summarise([c for c in grouped if c.runs], last_epochs)
    test_keys = [(title, "test/" + key) for title, key in TEST_METRICS]
    kept = [r for c in conditions for r in c.runs]
    epochs = final_epochs(kept, last_epochs)

    panels = grid_panels(conditions, last_epochs)
    figures = [
        *alpha_vs_w(conditions, out, last_epochs),
        *alpha_curves(conditions, out),
        *box_plots(conditions, out, last_epochs),
        *metric_bars(conditions, out, test_keys),
        *[grid_figure(panel, out, last_epochs) for panel in panels],
        *branch_shares(conditions, out, last_epochs),
    ]
    finished = sum(r.results is not None for r in runs)
    references = reference_settings(conditions)
    lines = [
        f"# torchrl-bv report: {directory}",
        "",
        f"{len(runs)} runs ({finished} finished, {len(diverged)} diverged) in "
        f"{len(conditions)} conditions. Cells are the mean over seeds ± the half-width of its "
        "95% confidence interval (Student t); NLL in nats. An interval of a quantity in "
        "[0, 1] (alpha-bar, a share) is clipped to it, and written [low, high] where it was."
        + (
            " Diverged runs are left out of the tables and figures, see the end."
            if diverged
            else ""
        ),
        "",
        *(
            [
                "A condition pools the seeds of one experiment: runs whose configs differ in "
                "anything but the seed and what does not change the experiment are "
                "conditions of their own. The settings in parentheses after a method are "
                "those in which it differs from most runs; the others ran with "
                + "; ".join(
                    f"{env}: " + ", ".join(f"`{s}`" for s in shown)
                    for env, shown in references.items()
                )
                + ".",
                "",
            ]
            if references
            else []
        ),
        "## Test split (final model, results.json)",
        "",
        markdown_table(conditions, test_keys),
        f"## Validation, mean of the {epochs} of each run",
        "",
        markdown_table(conditions, VALIDATION_METRICS, last_epochs=last_epochs),
        *(
            [
                "## Grid search over fixed alpha against the meta-optimiser",
                "",
                "Fixed-alpha runs scored under the meta-objective of the meta-optimised runs "
                f"(validation: mean of the {epochs}; test: final model), "
                "mean ± 95% CI over seeds; lower is better. A meta-optimised condition is "
                "compared only with the grid of its own loss and settings.",
                "",
                *[grid_table(panel, last_epochs) for panel in panels],
            ]
            if panels
            else []
        ),
        "## Figures",
        "",
        *[f"![{p.stem}]({p.name})" for p in figures],
        "",
    ]
    if diverged:
        lines += [
            "## Diverged runs",
            "",
            "Final validation NLL above the bound of `torchrl_bv.experiment.divergence` "
            "(reference NLL of the training targets' Gaussian + 10 nats per target dimension), "
            "or a non-finite metric:",
            "",
            "| run | condition | seed | reason |",
            "|---|---|---|---|",
            *[
                f"| {r.path} | {label_of[r.path]} | {r.seed} | {r.divergence['reason']} |"
                for r in diverged
            ],
            "",
        ]
    lines += online_section(directory, out)
    lines += closed_loop_section(directory, out)
    atomic_write_text(out / "report.md", "\n".join(lines))
    summary = [
        {
            "env": c.env,
            "method": c.method,
            "setting": c.setting,
            "runs": [str(r.path) for r in c.runs],
            "variant": c.variant,
            "stats": {k: _json_stat(k, *stat) for k, stat in c.stats.items()},
        }
        for c in conditions
    ]
    summary += [
        {"run": str(r.path), "method": r.method, "seed": r.seed, "divergence": r.divergence}
        for r in diverged
    ]
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return out
