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

Run: ``python benchmarks/bench_core_epoch.py [--repeats 5] [--samples 49000] [--threads 1]``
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
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    data = make_data(args.samples)

    model = GaussianWorldModel(OBS, ACT, hidden_sizes=(HIDDEN,) * 3).fit_normalizer(data)
    loss = IDMOLoss(model, alpha=ALPHA)
    bv_opt = TAdam(model.parameters(), lr=LR)
    layers = [nn.Linear(OBS + ACT, HIDDEN), nn.ReLU()]
    for _ in range(2):
        layers += [nn.Linear(HIDDEN, HIDDEN), nn.ReLU()]
    net = nn.Sequential(*layers, nn.Linear(HIDDEN, 2 * OBS))
    bare_opt = TAdam(net.parameters(), lr=LR)

    small = torch.arange(4 * BATCH)  # warm-up: allocator, autograd, optimiser state
    bv_epoch(loss, bv_opt, data[small], small)
    bare_epoch(net, bare_opt, data[small], small)

    # Wall time is what users wait for; thread CPU time is less sensitive to other
    # processes on a shared machine. Both are reported.
    wall = {"bare": [], "torchrl_bv": []}
    cpu = {"bare": [], "torchrl_bv": []}
    for r in range(args.repeats):
        perm = torch.randperm(args.samples)
        runs = [("bare", bare_epoch, net, bare_opt), ("torchrl_bv", bv_epoch, loss, bv_opt)]
        for name, epoch, module, opt in runs if r % 2 == 0 else runs[::-1]:
            start_wall, start_cpu = time.perf_counter(), time.thread_time()
            epoch(module, opt, data, perm)
            cpu[name].append(time.thread_time() - start_cpu)
            wall[name].append(time.perf_counter() - start_wall)
    steps = args.samples // BATCH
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


if __name__ == "__main__":
    main()
