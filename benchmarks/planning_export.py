"""Export the closed-loop study of a sweep (issue #14): episodes CSV, report numbers, figure.

Run after ``torchrl-bv evaluate SWEEP ...`` and ``torchrl-bv report SWEEP``::

    python benchmarks/planning_export.py SWEEP --prefix benchmarks/results/planning_lunar_lander

writes ``PREFIX_episodes.csv`` (one row per evaluation and episode), ``PREFIX.json`` (the
report's ``closed_loop.json`` plus each run's test-split metrics) and ``PREFIX.png`` (the
report's ``closed_loop_<env>.png``), and prints the closed-loop table of ``report.md``.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path

COLUMNS = (
    "method", "run_seed", "episode", "seed", "success", "landed", "over_pad", "crashed",
    "out_of_bounds", "timeout", "return", "steps", "final_distance", "planning_seconds",
    "planning_cpu_seconds", "model_calls_per_step", "model_batch", "wall_seconds",
    "model_nll_mean", "model_open_loop_nll_h1", "model_open_loop_nll_h10",
)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path)
    parser.add_argument("--prefix", type=Path, required=True)
    parser.add_argument("--env", default="lunar_lander")
    args = parser.parse_args()
    rows, tests = [], {}
    for path in sorted(args.sweep.rglob("evaluation.json")):
        if "report" in path.relative_to(args.sweep).parts:
            continue
        record = json.loads(path.read_text())
        if record["settings"]["env"] != args.env:
            continue
        for episode in record["episodes"]:
            row = {"method": record.get("method"), "run_seed": record.get("run_seed")}
            row.update({k: episode.get(k) for k in COLUMNS if k in episode})
            rows.append(row)
        results = path.parent / "results.json"
        if results.is_file():
            data = json.loads(results.read_text())
            key = f"{record['method']} seed {record['run_seed']}"
            tests[key] = {**data["test"], "diverged": data["divergence"]["diverged"]}
    args.prefix.parent.mkdir(parents=True, exist_ok=True)
    with open(f"{args.prefix}_episodes.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    report = args.sweep / "report"
    closed_loop = json.loads((report / "closed_loop.json").read_text())
    closed_loop = [g for g in closed_loop if g["env"] == args.env]
    for group in closed_loop:  # paths of this machine's sweep: keep the run names only
        group["evaluations"] = [str(Path(p).relative_to(args.sweep)) for p in group["evaluations"]]
    out = {"closed_loop": closed_loop, "test_split": tests}
    Path(f"{args.prefix}.json").write_text(json.dumps(out, indent=2) + "\n")
    shutil.copyfile(report / f"closed_loop_{args.env}.png", f"{args.prefix}.png")
    md = (report / "report.md").read_text()
    print(md.split("## Closed loop", 1)[1])
    print(f"{len(rows)} episodes written to {args.prefix}_episodes.csv")


if __name__ == "__main__":
    main()
