"""CPU cost of the study's alpha grids: separate runs against one population per seed.

``benchmarks/study.sh`` trains, per seed, a grid of fixed-alpha SPMO models on LunarLander
(``ll_grid``: the 11 alphas of ``recipes/study/lunar_lander_alpha_grid.yaml``) and on
predator-prey (``pp_grid``: the alphas of its ``population.alpha=[...]``). This script
measures, at the study's scale (its ``dataset.size``, the recipes' splits, model, batch
size, meta-objective and the grid study's tracked ``val_objectives``), the CPU time
(``time.process_time``, one thread) of one epoch of one seed's grid

* trained as separate runs: one :class:`~torchrl_bv.trainers.FixedAlphaTrainer` per alpha,
  as the grids ran before populations (each run's epoch, summed over the grid);
* trained as one population: one :class:`~torchrl_bv.trainers.PopulationTrainer` of all
  alphas (``population.alpha=[...]``, what study.sh runs now);

side by side in one process (a warm-up epoch of each, then ``--epochs`` interleaved ones,
medians), and extrapolates to study.sh's full runs: its ``train.epochs`` and ``SEEDS``
seeds per grid, CPU-hours before (separate runs) and after (populations). Only training
epochs count (no dataset collection, start-up or test-split evaluation, which are the
same once per run either way and small beside the epochs).

The data are synthetic transitions of the environments' layouts and the study's sizes
(``benchmarks/bench_twin_epoch.py``'s chained 200-step episodes; the cost of an epoch
does not depend on the values), split in the recipe's fractions, so nothing is collected.
The study's sizes, epochs, seeds and grids are read from ``benchmarks/study.sh`` and the
grid study preset, so the figures follow them.

The default run (2 timed epochs) takes about 1-2 CPU-minutes; run it under ``nice``:

Run: ``nice python benchmarks/bench_study_cost.py [--epochs 2] [--grids ll pp]
[--seeds N]``
"""

from __future__ import annotations

import argparse
import re
import statistics
import time
from pathlib import Path
from types import SimpleNamespace

import torch
import yaml
from bench_twin_epoch import make_data, make_multi_data
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from torchrl_bv.experiment import train as train_module
from torchrl_bv.experiment.rundir import register_resolvers
from torchrl_bv.experiment.schema import register_schemas
from torchrl_bv.recipes import RECIPES_DIR

HERE = Path(__file__).resolve().parent
#: grid -> (environment, the study preset of its sweep, study.sh's size/epochs array)
GRIDS = {
    "ll": ("lunar_lander", "lunar_lander_alpha_grid", "LL"),
    "pp": ("predator_prey", "predator_prey_alpha_grid", "PP"),
}


def study_settings(grid: str) -> dict:
    """study.sh's ``dataset.size``, ``train.epochs``, seeds and alphas of ``grid``."""
    env, preset, array = GRIDS[grid]
    script = (HERE / "study.sh").read_text()
    match = re.search(rf"^{array}=\((.*?)\)", script, re.M)
    if match is None:
        raise SystemExit(f"benchmarks/study.sh: no {array}=(...) line")
    options = dict(item.split("=", 1) for item in match.group(1).split())
    seeds = re.search(r"^SEEDS=\$\{SEEDS:-(\d+)\}", script, re.M)
    sweep = re.search(rf"^\s*sweep {grid}_grid (.*?)$", script, re.M)
    if seeds is None or sweep is None:
        raise SystemExit(f"benchmarks/study.sh: no SEEDS default or {grid}_grid sweep line")
    override = re.search(r"population\.alpha=\[([^\]]*)\]", sweep.group(1))
    if override is not None:  # study.sh overrides the preset's grid
        alphas = [float(a) for a in override.group(1).split(",")]
    else:
        text = (Path(RECIPES_DIR) / "study" / f"{preset}.yaml").read_text()
        params = yaml.safe_load(text)["hydra"]["sweeper"]["params"]
        alphas = [float(a) for a in params["population.alpha"].strip("[]").split(",")]
    return {
        "env": env,
        "preset": preset,
        "size": int(options["dataset.size"]),
        "epochs": int(options["train.epochs"]),
        "seeds": int(seeds.group(1)),
        "alphas": alphas,
    }


def compose_config(overrides: list[str]):
    register_schemas()
    register_resolvers()
    GlobalHydra.instance().clear()
    with initialize_config_module("torchrl_bv.recipes", version_base="1.3"):
        return compose("train", overrides=overrides)


def synthetic_splits(env: str, size: int, fractions: list[float]) -> SimpleNamespace:
    """Train / validation transitions of ``env``'s layout, ``size`` in the recipe's shares."""
    data = (make_data if env == "lunar_lander" else make_multi_data)(size, 0)
    n_train, n_val = round(fractions[0] * size), round(fractions[1] * size)
    return SimpleNamespace(
        train=data[:n_train].clone(), validation=data[n_train : n_train + n_val].clone()
    )


def measure(grid: str, epochs: int, seeds: int | None) -> tuple[float, float]:
    study = study_settings(grid)
    seeds = study["seeds"] if seeds is None else seeds
    cfg = compose_config(
        [
            f"recipe={study['env']}/spmo",
            f"study={study['preset']}",
            f"dataset.size={study['size']}",
            "train.progress=false",
        ]
    )
    splits = synthetic_splits(study["env"], study["size"], list(cfg.split.fractions))
    optimizers = train_module._optimizer_options(cfg)

    def trainer(alpha: float | None):
        run = cfg.copy()
        if alpha is not None:
            OmegaConf.update(run, "loss.alpha", alpha)
        torch.manual_seed(int(cfg.seed))
        population = None if alpha is not None else {"alpha": study["alphas"]}
        return train_module._build_components(run, splits, optimizers, None, population)["trainer"]

    separate = [trainer(alpha) for alpha in study["alphas"]]
    population = trainer(None)
    train, val = splits.train, splits.validation
    cost: dict[str, list[float]] = {"separate": [], "population": []}
    for epoch in range(1 + epochs):  # epoch 0: warm-up (allocations, windows, first kernels)
        order = ("separate", "population") if epoch % 2 else ("population", "separate")
        for side in order:
            start = time.process_time()
            for each in separate if side == "separate" else [population]:
                each.train_epoch(train, val)
            if epoch:
                cost[side].append(time.process_time() - start)
    sep, pop = statistics.median(cost["separate"]), statistics.median(cost["population"])
    members = len(study["alphas"])
    runs = seeds * study["epochs"]
    print(
        f"{grid}_grid ({study['env']}, dataset.size={study['size']}: {train.shape[0]} training / "
        f"{val.shape[0]} validation transitions; {members} alphas; tracked objectives: "
        f"{', '.join(cfg.val_objectives)}; {epochs} timed epochs, CPU seconds)"
    )
    print(
        f"  one epoch of one seed's grid: {members} separate runs {sep:.2f} s "
        f"(each: {', '.join(f'{c:.2f}' for c in cost['separate'])}), one population "
        f"{pop:.2f} s (each: {', '.join(f'{c:.2f}' for c in cost['population'])}): "
        f"population / separate {pop / sep:.3f}"
    )
    print(
        f"  study.sh: {study['epochs']} epochs x {seeds} seeds: separate runs "
        f"{sep * runs / 3600:.3f} CPU-hours, populations {pop * runs / 3600:.3f} CPU-hours"
    )
    return sep * runs / 3600, pop * runs / 3600


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=2, help="timed epochs (after a warm-up)")
    parser.add_argument("--grids", nargs="+", choices=sorted(GRIDS), default=sorted(GRIDS))
    parser.add_argument("--seeds", type=int, default=None, help="default: study.sh's SEEDS")
    args = parser.parse_args()
    torch.set_num_threads(1)
    hours = [measure(grid, args.epochs, args.seeds) for grid in args.grids]
    before, after = (sum(h[i] for h in hours) for i in (0, 1))
    print(
        f"study.sh's grids ({', '.join(f'{g}_grid' for g in args.grids)}): {before:.3f} CPU-hours "
        f"as separate runs, {after:.3f} as populations ({after / before:.2f} of before)"
    )


if __name__ == "__main__":
    main()
