"""Planning time per real step with P particles per candidate (PETS), against P = 1.

torchrl's ``CEMPlanner`` at the defaults of ``recipes/planner/cem.yaml`` (horizon 10,
population 100, 3 iterations, 10 elites) plans on a LunarLander world model
(``ModelEnv`` with ``LunarLanderReward`` and ``LunarLanderTermination``) from real
LunarLander-v3 states (a random-policy episode of gymnasium). ``P = 1`` is mean
propagation (today's default); ``P > 1`` rolls ``population x P`` sampled trajectories in one
batched model call per imagined step, scored by the CVaR of the particles' returns
(``--risk-q``, default 0.2: the lower tail costs the same as the mean).

Every repeat plans from every state once per P, the P values in alternating order, so a
disturbance on a shared machine hits all alike; the script prints, side by side, the median
and the minimum milliseconds of wall clock per real step and their ratios to ``P = 1``,
plus the median CPU time (this process) per real step and its ratio. The model is the
reference 3 x 100 MLP (untrained: the cost does not depend on the weights); ``--hidden 16``
times a tiny one.

``--compile`` plans with a compiled imagined step as well (``MPCPolicy(..., compile=True)``:
model, termination and reward of every imagined step one ``torch.compile``'d graph), in
the same interleaved repeats, and prints compiled / eager per P (target at P = 1: <= 0.5)
and the compile time (the warm-up); it also plans eagerly through torchrl's own
``ModelBasedEnvBase._step`` (a copy, the step module, a selection: the step before
``ModelEnv._step`` built its result at once), the "before" of both. ``--device cuda``
plans on the GPU.

Run: ``python benchmarks/bench_planning_particles.py [--particles 1 5 10] [--states 8]
[--repeats 3] [--hidden 100 100 100] [--risk-q 0.2] [--threads 1] [--compile]
[--device cpu]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.envs import GymEnv
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_bv.envs import (
    LunarLanderReward,
    LunarLanderTermination,
    ModelEnv,
    MPCPolicy,
    make_planner,
)
from torchrl_bv.modules import GaussianWorldModel

CEM = {"horizon": 10, "population": 100, "iterations": 3, "elites": 10}  # cem.yaml


def real_states(count: int, seed: int) -> list[TensorDict]:
    """``count`` observations of a random-policy LunarLander-v3 episode (restarted if it ends)."""
    env = GymEnv("LunarLander-v3", continuous=True)
    env.set_seed(seed)
    try:
        rollout = env.rollout(count, break_when_any_done=False)
    finally:
        env.close()
    return [TensorDict(observation=obs.clone(), batch_size=[]) for obs in rollout["observation"]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--particles", type=int, nargs="+", default=[1, 5, 10])
    parser.add_argument("--states", type=int, default=8, help="real states planned from")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--hidden", type=int, nargs="+", default=[100, 100, 100])
    parser.add_argument("--risk-q", type=float, default=0.2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--compile", action="store_true", help="also plan compiled")
    parser.add_argument("--device", default="cpu")
    ns = parser.parse_args()
    torch.set_num_threads(ns.threads)
    torch.manual_seed(0)
    states = real_states(ns.states, seed=0)
    device = torch.device(ns.device)
    model = GaussianWorldModel(8, 2, hidden_sizes=tuple(ns.hidden)).eval().to(device)
    dream = ModelEnv(model, LunarLanderReward(), LunarLanderTermination(), action_bounds=(-1, 1))
    variants = ["base", False, True] if ns.compile else [False]
    keys = [(p, c) for c in variants for p in ns.particles]
    policies = {}
    for p, c in keys:
        env = dream.with_particles(p, ns.risk_q)
        if c == "base":  # torchrl's step: a copy, the step module, a selection
            env.__dict__["_step"] = ModelBasedEnvBase._step.__get__(env)
        policies[p, c] = MPCPolicy(make_planner(env, "cem", **CEM), compile=c is True)
    for key, policy in policies.items():  # warm-up (and the compilation)
        start = time.perf_counter()
        policy(states[0].clone())
        if key[1] is True:
            step = policy.env._compiled_step
            print(
                f"P={key[0]} compiled: first plan {time.perf_counter() - start:.1f} s, "
                f"failed: {step.failed}"
            )
    wall: dict[tuple, list[float]] = {k: [] for k in keys}
    cpu: dict[tuple, list[float]] = {k: [] for k in keys}
    for repeat in range(ns.repeats):
        for key in keys if repeat % 2 == 0 else keys[::-1]:
            policy = policies[key]
            for state in states:
                policy.reset_timing()
                policy(state.clone())
                if device.type == "cuda":
                    torch.cuda.synchronize()
                wall[key].append(policy.planning_seconds)
                cpu[key].append(policy.planning_cpu_seconds)
    base = (ns.particles[0], variants[0])
    med = {k: statistics.median(v) for k, v in wall.items()}
    cpu_med = {k: statistics.median(v) for k, v in cpu.items()}
    low = {k: min(v) for k, v in wall.items()}
    print(
        f"CEM {CEM}, risk_q={ns.risk_q}, model hidden {tuple(ns.hidden)}, "
        f"{ns.states} LunarLander states x {ns.repeats} repeats, {ns.threads} thread(s), "
        f"device {device}"
    )
    print(
        f"{'P':>4} {'':>8} {'batch':>6} {'median ms':>10} {'ratio':>6} {'min ms':>8} {'ratio':>6} "
        f"{'cpu ms':>8} {'ratio':>6}"
    )
    names = {"base": "torchrl", False: "eager", True: "compiled"}
    for key in keys:
        p, c = key
        print(
            f"{p:>4} {names[c]:>8} {CEM['population'] * p:>6} "
            f"{1e3 * med[key]:>10.1f} {med[key] / med[base]:>6.2f} "
            f"{1e3 * low[key]:>8.1f} {low[key] / low[base]:>6.2f} "
            f"{1e3 * cpu_med[key]:>8.1f} {cpu_med[key] / cpu_med[base]:>6.2f}"
        )
    if ns.compile:
        for p in ns.particles:
            for a, b in (
                ((p, True), (p, "base")),
                ((p, True), (p, False)),
                ((p, False), (p, "base")),
            ):
                print(
                    f"P={p}: {names[a[1]]} / {names[b[1]]} per real step: median wall "
                    f"{med[a] / med[b]:.2f}, min wall {low[a] / low[b]:.2f}, "
                    f"median CPU {cpu_med[a] / cpu_med[b]:.2f}"
                    + (" (target <= 0.5)" if p == 1 and a[1] is True and b[1] == "base" else "")
                )


if __name__ == "__main__":
    start = time.perf_counter()
    main()
    print(f"({time.perf_counter() - start:.0f} s)")
