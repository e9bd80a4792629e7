"""Collection throughput: torchrl_bv's collectors against bare environment loops.

``--env lunar_lander`` (default ``both``: LunarLander, then predator-prey):

Both sides fly the same operator (``LunarLanderPilot.step``, the pilot's tensor logic) and
keep every transition in memory. Measured side by side in one run:

* ``torchrl_bv``: ``collect_lunar_lander`` as ``torchrl-bv collect`` runs it (torchrl
  ``Collector``, ``num_envs`` in-process copies, whole episodes, written to disk with its
  checksum);
* ``bare gymnasium``: a plain ``gym.make`` loop, one environment, stepping the same pilot
  on tensors of batch 1 and appending to Python lists;
* ``bare gymnasium, vectorised`` (for reference): ``SyncVectorEnv`` of ``num_envs`` copies
  with auto-reset disabled, the pilot stepped on the whole batch.

``--env predator_prey`` (mpe2 ``simple_tag``, the scripted controllers,
``PredatorPreyController``, on both sides):

* ``torchrl_bv``: ``collect_predator_prey`` as ``torchrl-bv collect predator_prey`` runs it
  (the reference dataset, one world: ``num_envs=1``);
* ``torchrl_bv, N worlds``: the same with ``num_envs=N`` (``--pp-num-envs``, default 8):
  ``N`` worlds in a torchrl ``SerialEnv``, the controllers batched over them (a different,
  seeded dataset);
* ``bare mpe2``: a plain ``parallel_env`` loop, one world, the observations stacked into
  tensors of batch 1 for the same controllers, every step appended to Python lists;
* ``bare mpe2, random actions`` (for reference): the same loop without the controllers.

Usage::

    python benchmarks/bench_collect.py [--env both] [--size 20000] [--num-envs 16]
        [--pp-size 30000] [--pp-num-envs 8] [--repeats 2]

Target: torchrl_bv at least 0.5x the bare loop's transitions per second (the same
operator on both sides). Repeats are interleaved; the best rate of each side is kept.
"""

import argparse
import tempfile
import time

import gymnasium as gym
import numpy as np
import torch

from torchrl_bv.data import (
    LunarLanderPilot,
    LunarLanderPilotConfig,
    PredatorPreyController,
    collect_lunar_lander,
    collect_predator_prey,
)
from torchrl_bv.data.errors import CollectionError
from torchrl_bv.data.mpe import simple_tag, simple_tag_kwargs


def bare_loop(size: int, seed: int) -> int:
    env = gym.make("LunarLander-v3", continuous=True)
    pilot = LunarLanderPilot(LunarLanderPilotConfig(), seed=seed)
    state = pilot.initial_state((1,))
    obs, _ = env.reset(seed=seed)
    is_init = torch.ones(1, 1, dtype=torch.bool)
    rows = []
    n = 0
    while n < size:
        action, state = pilot.step(torch.as_tensor(obs).unsqueeze(0), state, is_init)
        action = action[0].numpy()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, reward, next_obs, terminated, truncated))
        n += 1
        if terminated or truncated:
            obs, _ = env.reset()
            is_init = torch.ones(1, 1, dtype=torch.bool)
        else:
            obs = next_obs
            is_init = torch.zeros(1, 1, dtype=torch.bool)
    return n


def bare_vector_loop(size: int, seed: int, num_envs: int) -> int:
    env = gym.vector.SyncVectorEnv(
        [lambda: gym.make("LunarLander-v3", continuous=True)] * num_envs,
        autoreset_mode=gym.vector.AutoresetMode.DISABLED,
    )
    pilot = LunarLanderPilot(LunarLanderPilotConfig(), seed=seed)
    state = pilot.initial_state((num_envs,))
    obs, _ = env.reset(seed=seed)
    is_init = torch.ones(num_envs, 1, dtype=torch.bool)
    rows = []
    n = 0
    while n < size:
        action, state = pilot.step(torch.as_tensor(obs), state, is_init)
        action = action.numpy()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, reward, next_obs, terminated, truncated))
        n += num_envs
        done = terminated | truncated
        obs = next_obs
        if done.any():
            obs, _ = env.reset(options={"reset_mask": done})
        is_init = torch.as_tensor(done).unsqueeze(-1)
    return n


def torchrl_bv_collect(size: int, seed: int, num_envs: int) -> int:
    from torchrl_bv.data import load_dataset

    with tempfile.TemporaryDirectory() as tmp:
        path = collect_lunar_lander(
            f"{tmp}/ll", size=size, seed=seed, num_envs=num_envs, progress=False
        )
        return len(load_dataset(path, verify_checksum=False))


def bare_mpe2_loop(size: int, seed: int, controllers: bool = True) -> int:
    module, env_id = simple_tag()
    env = module.parallel_env(**simple_tag_kwargs(env_id, {}), continuous_actions=False)
    controller = PredatorPreyController()
    groups = {"adversary": [f"adversary_{i}" for i in range(3)], "agent": ["agent_0"]}
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows = []
    n = 0
    while n < size:
        if controllers:
            adv = torch.as_tensor(np.stack([obs[a] for a in groups["adversary"]]))[None]
            prey = torch.as_tensor(np.stack([obs[a] for a in groups["agent"]]))[None]
            moves = torch.cat(
                [controller.predator_actions(adv), controller.prey_actions(prey, 3)], -1
            )[0].tolist()
            actions = dict(zip(groups["adversary"] + groups["agent"], moves))
        else:
            actions = {a: int(rng.integers(5)) for a in env.agents}
        next_obs, rewards, terminations, truncations, _ = env.step(actions)
        rows.append((obs, actions, rewards, next_obs, terminations, truncations))
        n += 1
        if any(terminations.values()) or any(truncations.values()):
            obs, _ = env.reset()
        else:
            obs = next_obs
    return n


def torchrl_bv_collect_pp(size: int, seed: int, num_envs: int) -> int:
    from torchrl_bv.data import load_dataset

    with tempfile.TemporaryDirectory() as tmp:
        path = collect_predator_prey(
            f"{tmp}/pp", size=size, seed=seed, num_envs=num_envs, progress=False
        )
        return len(load_dataset(path, verify_checksum=False))


def timed(fn, *args) -> float:
    start = time.perf_counter()
    n = fn(*args)
    return n / (time.perf_counter() - start)


def lunar_lander(args: argparse.Namespace) -> None:
    rates = {"torchrl_bv": [], "bare gymnasium": [], "bare gymnasium, vectorised": []}
    for r in range(args.repeats):  # interleaved, best of repeats (shared machines are noisy)
        rates["bare gymnasium"].append(timed(bare_loop, args.size, r))
        rates["torchrl_bv"].append(timed(torchrl_bv_collect, args.size, r, args.num_envs))
        rates["bare gymnasium, vectorised"].append(
            timed(bare_vector_loop, args.size, r, args.num_envs)
        )
    best = {k: max(v) for k, v in rates.items()}
    print(f"LunarLander, {args.size} transitions, best of {args.repeats}:")
    for name, rate in best.items():
        print(f"{name:28s} {rate:10.0f} transitions/s")
    ratio = best["torchrl_bv"] / best["bare gymnasium"]
    print(f"ratio torchrl_bv / bare gymnasium:             {ratio:.2f}x (target >= 0.5x)")
    print(
        "ratio torchrl_bv / bare gymnasium, vectorised: "
        f"{best['torchrl_bv'] / best['bare gymnasium, vectorised']:.2f}x"
    )


def predator_prey(args: argparse.Namespace) -> None:
    worlds = f"torchrl_bv, {args.pp_num_envs} worlds"
    sides = {
        "bare mpe2": lambda r: timed(bare_mpe2_loop, args.pp_size, r),
        "torchrl_bv": lambda r: timed(torchrl_bv_collect_pp, args.pp_size, r, 1),
        worlds: lambda r: timed(torchrl_bv_collect_pp, args.pp_size, r, args.pp_num_envs),
        "bare mpe2, random actions": lambda r: timed(bare_mpe2_loop, args.pp_size, r, False),
    }
    rates = {name: [] for name in sides}
    for r in range(args.repeats):  # interleaved, best of repeats (shared machines are noisy)
        for name in sides if r % 2 == 0 else list(sides)[::-1]:
            try:
                rates[name].append(sides[name](r))
            except CollectionError as err:  # num_envs > 1 on a release without it
                print(f"{name}: {err}")
    best = {k: max(v) for k, v in rates.items() if v}
    print(f"predator-prey, {args.pp_size} steps, best of {args.repeats}:")
    for name, rate in best.items():
        print(f"{name:28s} {rate:10.0f} steps/s")
    for name in ("torchrl_bv", worlds):
        if name in best:
            ratio = best[name] / best["bare mpe2"]
            print(f"ratio {name} / bare mpe2 (same controllers): {ratio:.2f}x (target >= 0.5x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=["lunar_lander", "predator_prey", "both"], default="both")
    parser.add_argument("--size", type=int, default=20_000)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--pp-size", type=int, default=30_000)
    parser.add_argument("--pp-num-envs", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.env in ("lunar_lander", "both"):
        lunar_lander(args)
    if args.env in ("predator_prey", "both"):
        predator_prey(args)


if __name__ == "__main__":
    main()
