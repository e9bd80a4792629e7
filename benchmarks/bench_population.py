"""One epoch of a population of T fixed-alpha learners vs one epoch of a single model.

The grid-search baseline trains one SPMO model per alpha; ``PopulationTrainer`` trains T of
them as one stacked model. Both train on the same transitions (LunarLander-sized: 8-D
observation, 2-D action, the reference 3 x 100 ReLU model, mini-batches of 64, t-Adam),
and each epoch includes what a run's epoch does: the weighted meta-objective (``val_meta``)
and the validation statistics of every member (T evaluations of the validation split).

Epochs of the single model and of each population size are interleaved (one epoch of
each, ``--repeats`` times, the order rotated each round) and the printed numbers are
**ratios** of epoch times (median, and minimum: on a shared machine the minimum is the
less disturbed estimate) to the single model's, plus the ratio per member (T separate runs
cost T). Target: the 11-member population's epoch <= 3.5 x one single-model epoch.

``--tracked`` adds the alpha-grid study's tracked objectives (``val_objectives`` of
``recipes/study/lunar_lander_alpha_grid.yaml``: eq. 17 at w = 0 and 1, the open-loop NLL
at H = 1 and 10 on 256 windows), scored every epoch by every member, as the study's
grids do. A population scores them (and ``val_meta`` and the validation statistics) for
all members in one stacked pass.

``--compile`` adds the same trainers with ``compile=True`` (each mini-batch's step of all
members one ``torch.compile``'d graph, compiled in the warm-up epoch, whose time is
printed), interleaved with the eager ones, and prints the compiled ratios and compiled /
eager of every trainer.

The default run (``--train 8000 --val 2400 --repeats 5``) takes about a minute on
one CPU core; ``--device cuda`` runs everything on a GPU.

Run: ``python benchmarks/bench_population.py [--sizes 2 5 11 21] [--repeats 5]
[--train 8000] [--val 2400] [--tracked] [--compile] [--device cpu|cuda] [--threads 1]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict

from torchrl_bv.meta import OpenLoopNLL, WeightedMeanWorst
from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import SPMOLoss
from torchrl_bv.trainers import FixedAlphaTrainer, PopulationTrainer

OBS, ACT, HIDDEN, BATCH, LR = 8, 2, 100, 64, 1e-4
EPISODE = 200


def make_data(n: int, seed: int) -> TensorDict:
    """Transitions of smooth nonlinear dynamics (the cost does not depend on the data)."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, OBS, generator=g)
    act = torch.rand(n, ACT, generator=g) * 2 - 1
    nxt = obs + 0.05 * torch.tanh(obs.roll(1, -1)) + 0.02 * torch.randn(n, OBS, generator=g)
    nxt[:, :2] += 0.05 * act
    return TensorDict(
        observation=obs,
        action=act,
        next=TensorDict(observation=nxt, batch_size=[n]),
        episode=torch.arange(n) // EPISODE,  # episode ids for the open-loop windows
        step=torch.arange(n) % EPISODE,
        batch_size=[n],
    )


def tracked() -> dict[str, WeightedMeanWorst | OpenLoopNLL]:
    """The alpha-grid study's ``val_objectives`` (recipes/study/*_alpha_grid.yaml)."""
    return {
        "w0": WeightedMeanWorst(0.0),
        "w1": WeightedMeanWorst(1.0),
        "h1": OpenLoopNLL(1, num_sequences=256),
        "h10": OpenLoopNLL(10, num_sequences=256),
    }


def make_trainer(
    size: int, train: TensorDict, device: torch.device, with_tracked: bool, compiled: bool
):
    torch.manual_seed(0)
    model = GaussianWorldModel(OBS, ACT, hidden_sizes=(HIDDEN,) * 3).fit_normalizer(train)
    model.to(device)
    meta = WeightedMeanWorst(0.5)
    options = {
        "lr": LR,
        "batch_size": BATCH,
        "val_objectives": tracked() if with_tracked else None,
        "compile": compiled,
    }
    if size == 0:
        loss = SPMOLoss(model, alpha=0.5).to(device)
        return FixedAlphaTrainer(loss, meta, **options)
    alphas = [i / max(size - 1, 1) for i in range(size)]
    loss = SPMOLoss(model).to(device)
    return PopulationTrainer(loss, {"alpha": alphas}, meta, **options)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2, 5, 11, 21])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--train", type=int, default=8000, help="training transitions")
    parser.add_argument("--val", type=int, default=2400, help="validation transitions")
    parser.add_argument("--tracked", action="store_true", help="the study's val_objectives")
    parser.add_argument("--compile", action="store_true", help="add compile=True trainers")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    ns = parser.parse_args()
    torch.set_num_threads(ns.threads)
    device = torch.device(ns.device)
    train, val = make_data(ns.train, 0).to(device), make_data(ns.val, 1).to(device)
    # (size, compiled); size 0: the single model
    configs = [(size, c) for c in (False, True)[: 1 + ns.compile] for size in (0, *ns.sizes)]
    trainers = {
        (size, c): make_trainer(size, train, device, ns.tracked, compiled=c) for size, c in configs
    }
    for key, trainer in trainers.items():  # warm-up epoch (allocations, first kernels, compiling)
        start = time.perf_counter()
        trainer.train_epoch(train, val)
        step = getattr(trainer, "_compiled_step", None)
        if step is not None:
            if step.failed:
                raise SystemExit(f"T={key[0]}: {step.failed}")
            print(
                f"T={key[0]} compiled: warm-up epoch {time.perf_counter() - start:.1f} s "
                f"(compilation {step.compiled.compile_seconds:.1f} s)"
            )
    times: dict[tuple[int, bool], list[float]] = {key: [] for key in configs}
    for repeat in range(ns.repeats):
        order = configs[repeat % len(configs) :] + configs[: repeat % len(configs)]
        for key in order:
            if device.type == "cuda":
                torch.cuda.synchronize()
            start = time.perf_counter()
            trainers[key].train_epoch(train, val)
            if device.type == "cuda":
                torch.cuda.synchronize()
            times[key].append(time.perf_counter() - start)
    print(
        f"{ns.train} training / {ns.val} validation transitions, batch {BATCH}, "
        f"3x{HIDDEN} model, {device}, {ns.threads} thread(s), {ns.repeats} interleaved epochs"
        + (", the study's tracked objectives" if ns.tracked else "")
    )
    for c in (False, True)[: 1 + ns.compile]:
        single_med, single_min = statistics.median(times[0, c]), min(times[0, c])
        print(("compiled, against the compiled single model" if c else "eager") + ":")
        print("T  | epoch / single epoch (median, min) | per member (median) | target")
        for size in ns.sizes:
            med = statistics.median(times[size, c]) / single_med
            low = min(times[size, c]) / single_min
            target = " <= 3.5" if size == 11 else ""
            print(
                f"{size:<3}| {med:6.2f} x, {low:6.2f} x{'':18}| {med / size:6.3f} x{'':12}|{target}"
            )
    if ns.compile:
        print("compiled / eager epoch of the same trainer (median, min):")
        for size in (0, *ns.sizes):
            med = statistics.median(times[size, True]) / statistics.median(times[size, False])
            low = min(times[size, True]) / min(times[size, False])
            print(f"{'single' if size == 0 else f'T={size}':<7}| {med:6.2f} x, {low:6.2f} x")


if __name__ == "__main__":
    main()
