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
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("study", type=Path, help="OUT of benchmarks/study.sh")
    parser.add_argument("--env", default="lunar_lander", choices=sorted(PREFIX))
    parser.add_argument("--last", type=int, default=5, help="final epochs averaged (5)")
    parser.add_argument("--json", type=Path, default=None, help="write the numbers here")
    parser.add_argument("--optuna", type=Path, default=None, help="default: OUT/<env>_optuna")
    ns = parser.parse_args()
    p = PREFIX[ns.env]
    grid = _runs(ns.study / f"{p}_grid")
    if not grid:
        raise SystemExit(f"{ns.study / f'{p}_grid'}: no finished grid runs")
    twins = {
        "twins": _runs(ns.study / f"{p}_weighted") + _runs(ns.study / f"{p}_open_loop"),
        "twins, frozen policy (meta lr 0)": _runs(ns.study / f"{p}_frozen"),
        "twins, meta lr 1e-3": _runs(ns.study / f"{p}_meta_lr"),
    }
    keys = sorted(
        {objective_key(r.meta_objective) for rs in twins.values() for r in rs if r.meta} - {None}
    )
    report = {"env": ns.env, "last_epochs": ns.last, "settings": []}
    grid_alphas = sorted({r.alpha for r in grid})
    alphas = ", ".join(f"{a:g}" for a in grid_alphas)
    print(
        f"{ns.env}: grid of {len(grid_alphas)} fixed alphas ({alphas}),"
        f" seeds {sorted({r.seed for r in grid})}; objective J = mean val objective of the final"
        f" {ns.last} epochs; 'reach' = within one seed-to-seed sd of the grid's best"
    )
    for key in keys:
        label = f"{key[0]}={key[1]:g}"
        per_seed: dict[int, dict[float, RunRecord]] = {}
        for run in grid:
            per_seed.setdefault(run.seed, {})[run.alpha] = run
        best, grid_cost, grid_test = {}, {}, {}
        for seed, by_alpha in sorted(per_seed.items()):
            values = {a: score(r, key, "val", ns.last) for a, r in by_alpha.items()}
            if len(values) < len(grid_alphas):
                continue  # this seed's grid is not finished
            values = {a: v for a, v in values.items() if math.isfinite(v)}
            alpha = min(values, key=values.get)
            best[seed] = (alpha, values[alpha])
            grid_test[seed] = score(by_alpha[alpha], key, "test", ns.last)
            grid_cost[seed] = (
                sum(int(r.results["epochs"]) for r in by_alpha.values()),
                sum(float(r.results["train_seconds"]) for r in by_alpha.values()),
            )
        if len(best) < 2:
            continue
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
        print(
            f"\n== {label}: grid's best alpha per seed "
            + ", ".join(f"{s}: {a:g} (J {v:.4g})" for s, (a, v) in best.items())
            + f"; sd of the best over seeds {sd:.4g};"
            f" grid cost {_median([c[0] for c in grid_cost.values()]):g} model-epochs,"
            f" {_median([c[1] for c in grid_cost.values()]):.0f} s per seed"
        )
        print(
            f"   grid's chosen model, test objective: mean {_fmt(_mean(list(grid_test.values())))}"
        )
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
                    [r for r in runs if r.method == family], key, best, sd, grid_cost, ns.last
                )
                if not rows:
                    continue
                print(_row(name, family, rows))
                entry["methods"][f"{name}: {family}"] = rows
        if key == ("w", 0.5, "utopia", None):
            optuna_dir = ns.optuna or ns.study / f"{p}_optuna"
            rows = optuna_costs(optuna_dir, best, sd, grid_cost)
            if rows:
                print(_row("Optuna TPE + median pruner", "SPMO", rows))
                entry["methods"]["optuna"] = rows
        report["settings"].append(entry)
    if ns.json is not None:
        ns.json.write_text(json.dumps(report, indent=2, default=str) + "\n")
        print(f"\nwritten to {ns.json}")


if __name__ == "__main__":
    main()
