"""The epoch a ``torchrl-bv train`` user waits for vs the bare twin epoch on the same data.

Both sides are built from the same composed recipe (default: the reference LunarLander
SPMO+MO, dataset from the cache, collected first when absent, episode split, seed 0):

* ``cli``: what ``torchrl-bv train`` runs after its checks, ``_fit`` of
  ``torchrl_bv/experiment/train.py``: :func:`torchrl_bv.trainers.fit` with the CSV logger, a
  checkpoint every ``train.checkpoint_every`` epochs into a temporary run directory, the
  statistics and the validation of every epoch;
* ``bare``: a second trainer built from the same configuration, ``trainer.train_epoch(train,
  validation)`` alone (what ``benchmarks/bench_twin_epoch.py`` times).

The epochs are interleaved: the bare epoch runs inside the CLI trainer's ``train_epoch``
just before the CLI epoch, so the CLI epoch is the time from the end of one bare epoch to
the start of the next (training, logging, checkpointing, everything ``fit`` does).
``--beside N`` starts ``N`` other ``torchrl-bv train`` runs of the same recipe (into their
own temporary run directories, checkpoint every epoch) for the duration of the
measurement: a sweep's normal state. They are stopped at the end.

Run: ``python benchmarks/bench_cli_epoch.py [--epochs 6] [--beside 0|1]
[--checkpoint-every 1] [--recipe lunar_lander/spmo_mo]``
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra

from torchrl_bv.experiment import train as train_module
from torchrl_bv.experiment.dataset import prepare_dataset
from torchrl_bv.experiment.rundir import RunDirectory, register_resolvers
from torchrl_bv.experiment.schema import register_schemas


def compose_config(overrides: list[str]):
    register_schemas()
    register_resolvers()
    GlobalHydra.instance().clear()
    with initialize_config_module("torchrl_bv.recipes", version_base="1.3"):
        return compose("train", overrides=overrides)


def start_beside(count: int, recipe: str, root: Path) -> list[subprocess.Popen]:
    procs = []
    for i in range(count):
        cmd = [
            sys.executable,
            "-m",
            "torchrl_bv",
            "train",
            f"recipe={recipe}",
            "train.progress=false",
            "train.epochs=1000",
            f"hydra.run.dir={root / f'beside{i}'}",
        ]
        procs.append(
            subprocess.Popen(
                cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
            )
        )
    return procs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="lunar_lander/spmo_mo")
    parser.add_argument("--epochs", type=int, default=6, help="CLI epochs (the first is warm-up)")
    parser.add_argument("--checkpoint-every", type=int, default=1)
    parser.add_argument("--beside", type=int, default=0, help="other CLI runs beside it")
    parser.add_argument("--warmup-beside", type=float, default=20.0, help="seconds")
    parser.add_argument("overrides", nargs="*", help="more Hydra overrides of both sides")
    args = parser.parse_args()
    torch.set_num_threads(1)
    overrides = [
        f"recipe={args.recipe}",
        f"train.epochs={args.epochs}",
        f"train.checkpoint_every={args.checkpoint_every}",
        "train.progress=false",
        *args.overrides,
    ]
    cfg = compose_config(overrides)
    dataset = prepare_dataset(cfg, progress=False)
    splits = train_module._split(cfg, dataset)
    optimizers = train_module._optimizer_options(cfg)

    def components():
        torch.manual_seed(int(cfg.seed))
        return train_module._build_components(cfg, splits, optimizers)

    cli, bare = components(), components()
    bare_trainer, cli_trainer = bare["trainer"], cli["trainer"]
    # The bare side's data: plain in-memory copies of the same splits.
    train, val = splits.train.clone(), splits.validation.clone()
    times: dict[str, list[float]] = {"cli": [], "bare": [], "cli train_epoch": []}
    last_end: list[float] = []
    cli_epoch = cli_trainer.train_epoch

    def interleaved(train_data, val_data):
        start = time.perf_counter()
        if last_end:  # the previous CLI epoch: its train_epoch and all that fit did after it
            times["cli"].append(start - last_end[0])
        bare_trainer.train_epoch(train, val)
        last_end[:] = [time.perf_counter()]
        times["bare"].append(last_end[0] - start)
        start = time.perf_counter()
        stats = cli_epoch(train_data, val_data)
        times["cli train_epoch"].append(time.perf_counter() - start)
        return stats

    cli_trainer.train_epoch = interleaved
    with tempfile.TemporaryDirectory() as tmp:
        beside = start_beside(args.beside, args.recipe, Path(tmp))
        try:
            if beside:
                time.sleep(args.warmup_beside)  # past their start-up, into their epochs
            run_dir = RunDirectory(Path(tmp) / "run")
            train_module._fit(cfg, run_dir, splits, cli)
            end = time.perf_counter()
            times["cli"].append(end - last_end[0])  # the last epoch and its final checkpoint
        finally:
            for proc in beside:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait()
    # epoch 0 of each side is the warm-up (allocator, optimiser state)
    cli_t, bare_t = times["cli"][1:], times["bare"][1:]
    train_t = times["cli train_epoch"][1:]
    overhead = [c - t for c, t in zip(cli_t, train_t)]
    print(
        f"recipe={args.recipe}, checkpoint_every={args.checkpoint_every}, "
        f"beside={args.beside} other run(s), threads=1, epochs timed={len(cli_t)}"
    )
    for name, values in (("cli", cli_t), ("bare", bare_t), ("cli train_epoch", train_t)):
        print(
            f"{name:>16}: median {statistics.median(values):.3f} s; each: "
            + ", ".join(f"{v:.3f}" for v in values)
        )
    med_overhead = statistics.median(overhead)
    print(
        f"{'cli - train_epoch':>16}: median {med_overhead:.3f} s "
        f"({100 * med_overhead / statistics.median(cli_t):.1f}% of the CLI epoch); each: "
        + ", ".join(f"{v:.3f}" for v in overhead)
    )
    ratio = statistics.median(cli_t) / statistics.median(bare_t)
    best = min(cli_t) / min(bare_t)
    print(f"ratio cli / bare epoch: {ratio:.3f} of medians, {best:.3f} of minima (target <= 1.05)")


if __name__ == "__main__":
    main()
