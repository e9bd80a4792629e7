"""What the meta-optimiser costs against a grid search and Optuna, to the same validation objective.

Reads the runs of ``benchmarks/study.sh OUT`` (nothing is trained here):

* ``OUT/<env>_grid``: fixed-alpha SPMO runs (alpha = 0, 0.1, ..., 1), each scored under every
  meta-objective it tracked (``torchrl_bv.report.grid.score``: eq. 17 at any w from its
  w = 0 and w = 1 values, the open-loop NLL at H = 1 and 10);
* ``OUT/<env>_weighted`` and ``OUT/<env>_open_loop``: the twin meta-optimiser (SPMO+MO,
  IDMO+MO) at each w and H; ``OUT/<env>_frozen``: the twins with the policy frozen
  (meta lr 0); ``OUT/<env>_meta_lr``: the twins at meta lr 1e-3;
* ``OUT/<env>_optuna/seed=S/tune.json`` (or ``--optuna DIR``): ``torchrl-bv tune`` (TPE +
  median pruner) over alpha at w = 0.5.

or those of ``benchmarks/study.sh OUT paper`` (``--layout paper``; ``auto``, the default, reads
this one when ``OUT/<env>_grid`` does not exist): ``OUT/paper/<env>/grid`` holds the grids of
both losses (SPMO and IDMO, one population per seed), and every meta-optimised run of the
``weighted``, ``open_loop``, ``raw_w`` and ``raw_h10`` cells is compared with the grid of its
own loss, as ``bench_paper_scale.py`` matches them (``RunRecord.grid_signature``: SPMO+MO with
the SPMO grid, IDMO+MO with IDMO's; its loading is reused), each setting once per grid
(``w=0.5, SPMO grid``); a raw eq. 17 is scored on the grid from its raw mean and worst NLL
(``bench_paper_scale.grid_score``); Optuna (``--optuna DIR``, default
``OUT/paper/<env>/optuna``) against the SPMO grid.

For every setting (w or H) and seed ``s``: the grid's best validation objective
``best_s = min_alpha J_s(alpha)`` (J: mean of the final ``--last`` epochs) and ``sd``, the
standard deviation of ``best_s`` over seeds. A method *reaches* the grid's best when its
objective gets within ``sd`` of ``best_s``:

* the twins: the first epoch ``e`` whose trailing ``--last``-epoch mean of ``val_meta`` is
  ``<= best_s + sd``; cost ``(1 + K) (e + 1)`` model-epochs (K = 1 sample twin) and the
  run's ``train_seconds * (e + 1) / epochs``;
* Optuna: the first finished trial (in trial order) whose value is ``<= best_s + sd``; cost
  the model-epochs and seconds of every trial up to it (pruned ones count what they ran);
* the grid itself: all its runs of seed ``s`` (the best is known only once all are done).

Printed per setting: the grid's best alpha per seed, each method's final objective, the
test-split objective of each method's chosen model, and the **cost ratio (method / grid)
in model-epochs and in wall-clock** for the seeds that reached (median over seeds), with
how many reached; once within ``sd`` (the criterion above) and once strictly (the grid's
best of the same seed itself, tolerance 0), because ``sd`` is large wherever the seeds'
validation splits differ in their worst transitions. "final" counts the seeds whose final
objective (not the first epoch that reached) is within the tolerance: the objective need
not fall monotonically, so a run can reach the grid's best early and end above it.
Wall-clock comes from each run's ``results.json`` ``train_seconds`` (or
tune's per-trial seconds) and so includes the load of the machine while it ran.

Usage::

    python benchmarks/bench_search_cost.py OUT [--env lunar_lander] [--json results.json]
        [--layout auto|scaled|paper] [--optuna DIR] [--last 5]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import statistics
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from torchrl_bv.experiment.errors import RunDirectoryError
from torchrl_bv.report import find_runs
from torchrl_bv.report.grid import objective_key, score
from torchrl_bv.report.runs import RunRecord

PREFIX = {"lunar_lander": "ll", "predator_prey": "pp"}
# (key prefix, tolerance in seed-to-seed sds): the criterion, and the grid's best itself
TOLERANCES = (("", 1.0), ("strict_", 0.0))


def _runs(directory: Path) -> list[RunRecord]:
    try:
        runs = find_runs(directory)
    except RunDirectoryError:  # absent, or nothing in it yet
        return []
    # Runs flagged as diverged are kept: a user's search sees their (poor) objective too.
    return [r for r in runs if r.results is not None]


def _trailing_reach(series: dict[int, float], target: float, last: int) -> int | None:
    epochs = sorted(series)
    for i, epoch in enumerate(epochs):
        window = [series[e] for e in epochs[max(0, i - last + 1) : i + 1]]
        if len(window) == min(last, i + 1) and sum(window) / len(window) <= target:
            return epoch
    return None


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else math.nan


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{digits}g}"


def twin_costs(runs, key, best, sd, grid_cost, last):
    """Per seed: final objective, test objective, reach epoch, model-epoch and wall ratios.

    A run trains ``1 + K`` models at once when meta-optimised (K sample twins), else one.
    """
    out = {}
    for run in runs:
        if objective_key(run.meta_objective) != key or run.seed not in best:
            continue
        cfg = OmegaConf.load(run.path / "config.yaml")
        twins = 1 + int(cfg.meta.num_samples) if run.meta else 1  # models trained at once
        epochs = int(run.results["epochs"])
        row = {
            "alpha_bar": _mean(run.last("alpha_mean", last)),
            "val": score(run, key, "val", last),
            "test": score(run, key, "test", last),
        }
        for prefix, tolerance in TOLERANCES:
            row[f"{prefix}final"] = row["val"] <= best[run.seed][1] + tolerance * sd
            reach = _trailing_reach(
                run.scalars.get("val_meta", {}), best[run.seed][1] + tolerance * sd, last
            )
            row[f"{prefix}reach"] = reach
            if reach is not None:
                seconds = float(run.results["train_seconds"]) * (reach + 1) / epochs
                row[f"{prefix}epoch_ratio"] = twins * (reach + 1) / grid_cost[run.seed][0]
                row[f"{prefix}wall_ratio"] = seconds / grid_cost[run.seed][1]
        out[run.seed] = row
    return out


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else math.nan


def optuna_costs(directory: Path, best, sd, grid_cost):
    """Per seed: Optuna's best value, its test objective and the cost ratio to reach."""
    out = {}
    for summary_file in sorted(directory.glob("seed=*/tune.json")):
        seed = int(summary_file.parent.name.split("=", 1)[1])
        if seed not in best:
            continue
        summary = json.loads(summary_file.read_text())
        reach: dict[str, tuple | None] = {prefix: None for prefix, _ in TOLERANCES}
        epochs = seconds = 0.0
        for trial in summary["trials"]:
            epochs += trial["epochs"]
            seconds += trial["seconds"]
            value = trial["value"]
            for prefix, tolerance in TOLERANCES:
                if (
                    reach[prefix] is None
                    and trial["state"] == "complete"
                    and value is not None
                    and value <= best[seed][1] + tolerance * sd
                ):
                    reach[prefix] = (trial["number"], epochs, seconds)
        chosen = summary["best"]
        test = math.nan
        if chosen is not None:
            # the trial's directory beside tune.json (the study may have been moved)
            results = summary_file.parent / Path(chosen["run_dir"]).name / "results.json"
            if results.is_file():
                test = json.loads(results.read_text())["test"].get("meta_objective") or math.nan
        row = {
            "alpha": None if chosen is None else chosen[summary["param"]],
            "val": math.nan if chosen is None else chosen["value"],
            "test": test,
            "trials": len(summary["trials"]),
            "model_epochs": summary["model_epochs"],
        }
        for prefix, tolerance in TOLERANCES:
            row[f"{prefix}final"] = row["val"] <= best[seed][1] + tolerance * sd
            hit = reach[prefix]
            row[f"{prefix}reach"] = None if hit is None else hit[0]
            if hit is not None:
                row[f"{prefix}epoch_ratio"] = hit[1] / grid_cost[seed][0]
                row[f"{prefix}wall_ratio"] = hit[2] / grid_cost[seed][1]
        out[seed] = row
    return out


def _row(name: str, family: str, rows: dict) -> str:
    cells = [
        name,
        family,
        str(len(rows)),
        _fmt(_mean([r["val"] for r in rows.values()])),
        _fmt(_mean([r["test"] for r in rows.values()])),
    ]
    for prefix, _ in TOLERANCES:
        reached = [r for r in rows.values() if r[f"{prefix}reach"] is not None]
        final = sum(bool(r[f"{prefix}final"]) for r in rows.values())
        cells += [
            f"{final}/{len(rows)}",
            f"{len(reached)}/{len(rows)}",
            _fmt(_median([r[f"{prefix}epoch_ratio"] for r in reached]), 3),
            _fmt(_median([r[f"{prefix}wall_ratio"] for r in reached]), 3),
        ]
    return "   " + " | ".join(cells)


#: The cells of ``study.sh OUT paper`` that hold meta-optimised runs (below ``OUT/paper/<env>``).
PAPER_TWIN_CELLS = ("weighted", "open_loop", "raw_w", "raw_h10")


def _paper_scale():
    """``benchmarks/bench_paper_scale.py`` as a module (it loads and matches the paper layout)."""
    name = "bench_paper_scale"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


@dataclass
class Grid:
    """One fixed-alpha grid and the searches compared with it.

    Attributes:
        family: the grid's loss (its runs' method label, ``SPMO``), or None for the single
            grid of the scaled-down layout (every search is compared with it).
        members: seed -> alpha -> finished run.
        signature: its :attr:`RunRecord.grid_signature` (None: the scaled-down layout).
    """

    family: str | None
    members: dict[int, dict[float, RunRecord]]
    signature: tuple | None = None

    def compares(self, run: RunRecord) -> bool:
        """Whether ``run`` is a search of this grid's loss and settings."""
        return self.signature is None or run.grid_signature == self.signature


@dataclass
class Layout:
    """What one environment of a study holds: its grids, the searches, Optuna's directory.

    Attributes:
        name: ``"scaled-down"`` (``OUT/<env>_grid`` ...) or ``"paper"`` (``OUT/paper/<env>/``).
        grids: the fixed-alpha grids.
        twins: a name -> the runs of that kind of search.
        optuna: the directory of ``torchrl-bv tune``'s studies (may not exist).
        scorer: how a grid member is scored (``score``; at the paper's scale
            ``bench_paper_scale.grid_score``, which also gives the raw eq. 17).
    """

    name: str
    grids: list[Grid]
    twins: dict[str, list[RunRecord]]
    optuna: Path
    scorer: Callable[[RunRecord, tuple, str, int], float] = score


def _by_seed(runs: list[RunRecord]) -> dict[int, dict[float, RunRecord]]:
    out: dict[int, dict[float, RunRecord]] = {}
    for run in runs:
        out.setdefault(run.seed, {})[run.alpha] = run
    return out


def scaled_down_layout(study: Path, env: str) -> Layout:
    """``OUT/<env>_grid``, ``_weighted``, ``_open_loop``, ``_frozen``, ``_meta_lr``, ``_optuna``."""
    p = PREFIX[env]
    twins = {
        "twins": _runs(study / f"{p}_weighted") + _runs(study / f"{p}_open_loop"),
        "twins, frozen policy (meta lr 0)": _runs(study / f"{p}_frozen"),
        "twins, meta lr 1e-3": _runs(study / f"{p}_meta_lr"),
    }
    grids = [Grid(None, _by_seed(_runs(study / f"{p}_grid")))]
    return Layout("scaled-down", grids, twins, study / f"{p}_optuna")


def paper_layout(study: Path, env: str) -> Layout:
    """``OUT/paper/<env>/``: both losses' grids, each search against the grid of its own loss.

    The runs are read as ``bench_paper_scale.load_study`` reads them and matched to a grid
    by :attr:`RunRecord.grid_signature` (SPMO+MO with the SPMO grid, IDMO+MO with IDMO's).
    """
    ps = _paper_scale()
    root = ps.study_root(study) / env
    loaded = ps.load_study(root, env, ps.DEFAULT_SEEDS.get(env, 1))
    grids = []
    for signature, members in loaded.grids().items():
        family = next(r.family for by_alpha in members.values() for r in by_alpha.values())
        grids.append(Grid(family, members, signature))
    grids.sort(key=lambda g: str(g.family))
    twins = [r for cell in PAPER_TWIN_CELLS for r in loaded.finished(cell) if r.meta]
    return Layout("paper", grids, {"twins": twins}, root / "optuna", ps.grid_score)


def find_layout(study: Path, env: str, layout: str = "auto") -> Layout:
    """The layout ``layout`` names; ``auto``: scaled-down if ``OUT/<env>_grid`` exists, else paper.

    Raises:
        SystemExit: when the layout holds no finished grid run (one line).
    """
    p = PREFIX[env]
    if layout == "auto":
        layout = "scaled" if (study / f"{p}_grid").is_dir() else "paper"
    if layout == "scaled":
        found = scaled_down_layout(study, env)
        where = study / f"{p}_grid"
    else:
        try:
            found = paper_layout(study, env)
        except RunDirectoryError as err:
            raise SystemExit(str(err)) from None
        where = study / "paper" / env / "grid"
    if not any(g.members for g in found.grids):
        raise SystemExit(f"{where}: no finished grid runs")
    return found


def search_cost(
    study: Path,
    env: str = "lunar_lander",
    last: int = 5,
    optuna: Path | None = None,
    layout: str = "auto",
) -> dict[str, Any]:
    """Prints the tables of the module docstring and returns their numbers (``--json``)."""
    found = find_layout(study, env, layout)
    report: dict[str, Any] = {"env": env, "layout": found.name, "last_epochs": last}
    report["settings"] = []
    for grid in found.grids:
        runs = [r for by_alpha in grid.members.values() for r in by_alpha.values()]
        grid_alphas = sorted({r.alpha for r in runs})
        alphas = ", ".join(f"{a:g}" for a in grid_alphas)
        name = "grid" if grid.family is None else f"{grid.family} grid"
        print(
            f"{env} ({found.name} layout): {name} of {len(grid_alphas)} fixed alphas ({alphas}),"
            f" seeds {sorted(grid.members)}; objective J = mean val objective of the final"
            f" {last} epochs; 'reach' = within one seed-to-seed sd of the grid's best"
        )
        twins = {n: [r for r in rs if grid.compares(r)] for n, rs in found.twins.items()}
        keys = sorted(
            {objective_key(r.meta_objective) for rs in twins.values() for r in rs if r.meta}
            - {None}
        )
        for key in keys:
            entry = _setting(found, grid, key, grid_alphas, twins, last, optuna)
            if entry is not None:
                report["settings"].append(entry)
    return report


def _label(found: Layout, grid: Grid, key: tuple) -> str:
    if grid.family is None:
        return f"{key[0]}={key[1]:g}"
    return f"{_paper_scale().setting_label(key)}, {grid.family} grid"


def _setting(found, grid, key, grid_alphas, twins, last, optuna) -> dict[str, Any] | None:
    label = _label(found, grid, key)
    best, grid_cost, grid_test = {}, {}, {}
    for seed, by_alpha in sorted(grid.members.items()):
        values = {a: found.scorer(r, key, "val", last) for a, r in by_alpha.items()}
        if len(values) < len(grid_alphas):
            continue  # this seed's grid is not finished
        values = {a: v for a, v in values.items() if math.isfinite(v)}
        if not values:
            continue  # the grid does not score this objective
        alpha = min(values, key=values.get)
        best[seed] = (alpha, values[alpha])
        grid_test[seed] = found.scorer(by_alpha[alpha], key, "test", last)
        grid_cost[seed] = (
            sum(int(r.results["epochs"]) for r in by_alpha.values()),
            sum(float(r.results["train_seconds"]) for r in by_alpha.values()),
        )
    if len(best) < 2:
        if grid.family is not None:
            print(f"\n== {label}: not compared (the grid scores it on {len(best)} seed(s))")
        return None
    sd = statistics.stdev(v for _, v in best.values())
    entry = {
        "setting": label,
        "grid": {
            "best_alpha": {s: a for s, (a, _) in best.items()},
            "best_val": {s: v for s, (_, v) in best.items()},
            "sd_of_best": sd,
            "test_of_best": grid_test,
            "model_epochs": {s: c[0] for s, c in grid_cost.items()},
            "seconds": {s: c[1] for s, c in grid_cost.items()},
        },
        "methods": {},
    }
    if grid.family is not None:
        entry["grid"]["family"] = grid.family
    print(
        f"\n== {label}: grid's best alpha per seed "
        + ", ".join(f"{s}: {a:g} (J {v:.4g})" for s, (a, v) in best.items())
        + f"; sd of the best over seeds {sd:.4g};"
        f" grid cost {_median([c[0] for c in grid_cost.values()]):g} model-epochs,"
        f" {_median([c[1] for c in grid_cost.values()]):.0f} s per seed"
    )
    print(f"   grid's chosen model, test objective: mean {_fmt(_mean(list(grid_test.values())))}")
    header = (
        "   method | family | seeds | final val J (mean) | test J (mean) | "
        "within sd: final | reached | epoch ratio | wall ratio | "
        "strict: final | reached | epoch ratio | wall ratio"
    )
    print(header)
    for name, runs in twins.items():
        families = sorted({r.method for r in runs})
        for family in families:
            rows = twin_costs(
                [r for r in runs if r.method == family], key, best, sd, grid_cost, last
            )
            if not rows:
                continue
            print(_row(name, family, rows))
            entry["methods"][f"{name}: {family}"] = rows
    # Optuna tunes SPMO's alpha at w = 0.5 (study.sh's optuna part)
    if key == ("w", 0.5, "utopia", None) and grid.family in (None, "SPMO"):
        rows = optuna_costs(optuna or found.optuna, best, sd, grid_cost)
        if rows:
            print(_row("Optuna TPE + median pruner", "SPMO", rows))
            entry["methods"]["optuna"] = rows
    return entry


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("study", type=Path, help="OUT of benchmarks/study.sh")
    parser.add_argument("--env", default="lunar_lander", choices=sorted(PREFIX))
    parser.add_argument("--last", type=int, default=5, help="final epochs averaged (5)")
    parser.add_argument("--json", type=Path, default=None, help="write the numbers here")
    parser.add_argument(
        "--optuna",
        type=Path,
        default=None,
        help="default: OUT/<env>_optuna (paper: OUT/paper/<env>/optuna)",
    )
    parser.add_argument(
        "--layout",
        default="auto",
        choices=("auto", "scaled", "paper"),
        help="scaled: OUT/<env>_grid ...; paper: OUT/paper/<env>/ of study.sh OUT paper; "
        "auto (default): scaled if OUT/<env>_grid exists, else paper",
    )
    ns = parser.parse_args(argv)
    report = search_cost(ns.study, ns.env, ns.last, ns.optuna, ns.layout)
    if ns.json is not None:
        ns.json.write_text(json.dumps(report, indent=2, default=str) + "\n")
        print(f"\nwritten to {ns.json}")


if __name__ == "__main__":
    main()
