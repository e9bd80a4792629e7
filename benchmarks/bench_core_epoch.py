"""One training epoch: torchrl_bv world model + IDMOLoss + TAdam vs a bare PyTorch loop.

Both loops see the same ~49,000 transitions (8-D observation, 2-D action, the size of the
LunarLander training split) in the same pre-permuted order, in mini-batches of 64, with
the same optimiser (``torchrl_bv.optim.TAdam``, lr 1e-4) and the same objective
(IDMO, alpha = 0.5, utopia = batch minimum). The bare loop is an ``nn.Sequential`` with
a hand-written Gaussian NLL on plain tensors; the torchrl_bv loop slices a pre-loaded
TensorDict and runs the full model (input/target normalisation, delta target,
soft-bounded log-std). Epochs of the two are interleaved; the ratios of the median and
of the fastest epoch times are printed, for wall and thread CPU time (target: <= 1.15).
One intra-op thread by default: at these sizes more threads only add synchronisation.

``--compile`` adds a third loop, the same model, loss and optimiser state layout trained by
``torchrl_bv.trainers.compiled.CompiledTrainStep`` (objective, gradient and t-Adam step in
one ``torch.compile``'d graph, what ``FixedAlphaTrainer(compile=True)`` runs), interleaved
with the other two, and prints its compile time and its ratios to both (target: compiled /
torchrl_bv <= 0.7). ``--device cuda`` runs all loops on the GPU (timed with
synchronisation).

Run: ``python benchmarks/bench_core_epoch.py [--repeats 5] [--samples 49000] [--threads 1]
[--compile] [--device cpu]``
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import torch
from tensordict import TensorDict
from torch import nn

from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import IDMOLoss
from torchrl_bv.optim import TAdam
from torchrl_bv.trainers.compiled import CompiledTrainStep, call_with_parameters

OBS, ACT, HIDDEN, BATCH, LR, ALPHA = 8, 2, 100, 64, 1e-4, 0.5


def make_data(n: int) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(n, OBS, generator=g)
    act = torch.rand(n, ACT, generator=g) * 2 - 1
    nxt = obs + 0.1 * torch.tanh(obs.roll(1, -1)) + 0.05 * torch.randn(n, OBS, generator=g)
    nxt[:, :2] += 0.1 * act
    return TensorDict(
        {"observation": obs, "action": act, ("next", "observation"): nxt}, batch_size=[n]
    )


def bv_epoch(loss: IDMOLoss, opt: TAdam, data: TensorDict, perm: torch.Tensor) -> None:
    shuffled = data[perm]
    for start in range(0, data.shape[0] - BATCH + 1, BATCH):
        out = loss(shuffled[start : start + BATCH])
        opt.zero_grad()
        out["loss_nll"].backward()
        opt.step()


def compiled_epoch(
    step: CompiledTrainStep, opt: TAdam, data: TensorDict, perm: torch.Tensor
) -> None:
    shuffled = data[perm]
    for start in range(0, data.shape[0] - BATCH + 1, BATCH):
        step(shuffled[start : start + BATCH])


def make_compiled_step(loss: IDMOLoss, opt: TAdam) -> CompiledTrainStep:
    """The IDMO objective of ``loss`` (its model's parameters) as one compiled step."""
    model = loss.world_model
    log_prob = call_with_parameters(model, model.agent_log_prob)

    def objective(params, batch):
        nll = -log_prob(params, batch)
        objective = loss.objective(nll, None)
        return objective, objective.detach()

    return CompiledTrainStep(objective, dict(model.named_parameters()), opt, "the core step")


def bare_epoch(net: nn.Sequential, opt: TAdam, data: TensorDict, perm: torch.Tensor) -> None:
    obs, act = data["observation"][perm], data["action"][perm]
    nxt = data["next", "observation"][perm]
    const = 0.5 * OBS * math.log(2 * math.pi)
    for start in range(0, obs.shape[0] - BATCH + 1, BATCH):
        s = slice(start, start + BATCH)
        mu, log_std = net(torch.cat([obs[s], act[s]], -1)).chunk(2, -1)
        nll = (0.5 * ((nxt[s] - mu) * torch.exp(-log_std)).square() + log_std).sum(-1) + const
        shifted = nll - nll.detach().min()
        loss = shifted.mean() + ALPHA * shifted.max()
        opt.zero_grad()
        loss.backward()
        opt.step()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--samples", type=int, default=49_000)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--compile", action="store_true", help="add the compiled step")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = torch.device(args.device)
    data = make_data(args.samples).to(device)

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    def make_model() -> GaussianWorldModel:
        torch.manual_seed(0)
        return GaussianWorldModel(OBS, ACT, hidden_sizes=(HIDDEN,) * 3).to(device)

    model = make_model().fit_normalizer(data)
    loss = IDMOLoss(model, alpha=ALPHA).to(device)
    bv_opt = TAdam(model.parameters(), lr=LR)
    layers = [nn.Linear(OBS + ACT, HIDDEN), nn.ReLU()]
    for _ in range(2):
        layers += [nn.Linear(HIDDEN, HIDDEN), nn.ReLU()]
    net = nn.Sequential(*layers, nn.Linear(HIDDEN, 2 * OBS)).to(device)
    bare_opt = TAdam(net.parameters(), lr=LR)
    runs = [("bare", bare_epoch, net, bare_opt), ("torchrl_bv", bv_epoch, loss, bv_opt)]
    if args.compile:
        c_loss = IDMOLoss(make_model().fit_normalizer(data), alpha=ALPHA).to(device)
        c_opt = TAdam(c_loss.world_model.parameters(), lr=LR)
        c_step = make_compiled_step(c_loss, c_opt)
        runs.append(("compiled", compiled_epoch, c_step, c_opt))

    small = torch.arange(4 * BATCH, device=device)  # warm-up: allocator, autograd, state
    for name, epoch, module, opt in runs:  # and the compilation
        start = time.perf_counter()
        epoch(module, opt, data[small], small)
        sync()
        if name == "compiled":
            if c_step.failed:
                raise SystemExit(f"compiled step: {c_step.failed}")
            print(
                f"compiled: first steps (compilation) {time.perf_counter() - start:.1f} s, "
                f"graphs {c_step.compiled.graphs}, failed: {c_step.failed}"
            )

    # Wall time is what users wait for; thread CPU time is less sensitive to other
    # processes on a shared machine. Both are reported.
    wall = {name: [] for name, *_ in runs}
    cpu = {name: [] for name, *_ in runs}
    for r in range(args.repeats):
        perm = torch.randperm(args.samples).to(device)
        for name, epoch, module, opt in runs if r % 2 == 0 else runs[::-1]:
            sync()
            start_wall, start_cpu = time.perf_counter(), time.thread_time()
            epoch(module, opt, data, perm)
            sync()
            cpu[name].append(time.thread_time() - start_cpu)
            wall[name].append(time.perf_counter() - start_wall)
    steps = args.samples // BATCH
    print(f"device={device}, threads={args.threads}, {args.repeats} interleaved repeats")
    for name in wall:
        med = statistics.median(wall[name])
        print(
            f"{name:>11}: median epoch {med:.3f} s wall ({1e6 * med / steps:.0f} us/step), "
            f"{statistics.median(cpu[name]):.3f} s CPU; wall of each repeat: "
            + ", ".join(f"{v:.3f}" for v in wall[name])
        )
    # Noise from other processes only ever adds time, so the fastest repeats are the
    # least disturbed; the median is printed too.
    for label, times in (("wall", wall), ("CPU", cpu)):
        median = statistics.median(times["torchrl_bv"]) / statistics.median(times["bare"])
        best = min(times["torchrl_bv"]) / min(times["bare"])
        print(
            f"ratio torchrl_bv / bare ({label} time): median {median:.3f}, best {best:.3f} "
            "(target <= 1.15)"
        )
    if args.compile:
        print(f"compiled step: graphs {c_step.compiled.graphs} (1: never recompiled)")
        for other, target in (("torchrl_bv", " (target <= 0.7)"), ("bare", "")):
            for label, times in (("wall", wall), ("CPU", cpu)):
                median = statistics.median(times["compiled"]) / statistics.median(times[other])
                best = min(times["compiled"]) / min(times[other])
                print(
                    f"ratio compiled / {other} ({label} time): median {median:.3f}, "
                    f"best {best:.3f}{target}"
                )


if __name__ == "__main__":
    main()
