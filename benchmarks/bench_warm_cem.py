"""CPU time per real step of the warm-started CEM (``cem_warm``) against torchrl's CEM.

Both planners run at the same sizes (default: those of ``recipes/planner/cem.yaml``,
horizon 10, population 100, 3 iterations, 10 elites) as the :class:`MPCPolicy` of a real
LunarLander-v3 episode, on the reference 3 x 100 world model (untrained: the cost does
not depend on the weights) with ``LunarLanderReward`` and ``LunarLanderTermination``.
Each repeat flies ``--steps`` real steps of one seeded episode with each planner, in
alternating order, so a disturbance on a shared machine hits both alike; the script prints
the median CPU milliseconds (this process) and wall milliseconds per real step of each and
their ratios (cem_warm / cem), and the model calls per step (equal by construction).

Run: ``python benchmarks/bench_warm_cem.py [--steps 40] [--repeats 3] [--threads 1]
[--action-repeat 1]``
"""

from __future__ import annotations

import argparse
import statistics

import torch

from torchrl_bv.envs import (
    LunarLanderReward,
    LunarLanderTermination,
    ModelEnv,
    MPCPolicy,
    make_planner,
)
from torchrl_bv.envs.episodes import make_lunar_lander, run_episode
from torchrl_bv.modules import GaussianWorldModel


def _fly(name: str, model: GaussianWorldModel, args: argparse.Namespace, seed: int) -> tuple:
    dream = ModelEnv(model, LunarLanderReward(), LunarLanderTermination(), action_bounds=(-1, 1))
    options = {"action_repeat": args.action_repeat} if name == "cem_warm" else {}
    planner = make_planner(
        dream, name, horizon=10, population=100, iterations=3, elites=10, **options
    )
    policy = MPCPolicy(planner)
    env = make_lunar_lander()
    try:
        run_episode(env, policy, seed=seed, max_steps=args.steps)
    finally:
        env.close()
    calls = policy.planning_calls
    return (
        1e3 * policy.planning_cpu_seconds / calls,
        1e3 * policy.planning_seconds / calls,
        dream.model_calls / calls,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--action-repeat", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = GaussianWorldModel(8, 2, hidden_sizes=(100, 100, 100)).eval().requires_grad_(False)
    times: dict[str, list[tuple]] = {"cem": [], "cem_warm": []}
    for repeat in range(args.repeats):
        order = ("cem", "cem_warm") if repeat % 2 == 0 else ("cem_warm", "cem")
        for name in order:
            times[name].append(_fly(name, model, args, seed=repeat))
    rows = {n: [statistics.median(t[i] for t in ts) for i in range(3)] for n, ts in times.items()}
    print(f"{args.steps} real LunarLander steps x {args.repeats} repeats, {args.threads} thread(s)")
    print("planner   CPU ms/step  wall ms/step  model calls/step")
    for name, (cpu, wall, calls) in rows.items():
        print(f"{name:9s} {cpu:11.1f} {wall:13.1f} {calls:17.0f}")
    cpu_ratio = rows["cem_warm"][0] / rows["cem"][0]
    wall_ratio = rows["cem_warm"][1] / rows["cem"][1]
    print(f"ratio cem_warm / cem: CPU {cpu_ratio:.3f}, wall {wall_ratio:.3f}")


if __name__ == "__main__":
    main()
