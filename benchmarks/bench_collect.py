"""LunarLander collection throughput: torchrl_bv.data.collect_lunar_lander vs bare gymnasium.

Both sides fly the same operator (``LunarLanderPilot.step``, the pilot's tensor logic) and
keep every transition in memory. Measured side by side in one run:

* ``torchrl_bv``: ``collect_lunar_lander`` as ``torchrl-bv collect`` runs it (torchrl
  ``Collector``, ``num_envs`` in-process copies, whole episodes, written to disk with its
  checksum);
* ``bare gymnasium``: a plain ``gym.make`` loop, one environment, stepping the same pilot
  on tensors of batch 1 and appending to Python lists;
* ``bare gymnasium, vectorised`` (for reference): ``SyncVectorEnv`` of ``num_envs`` copies
  with auto-reset disabled, the pilot stepped on the whole batch.

Usage::

    python benchmarks/bench_collect.py [--size 20000] [--num-envs 16] [--repeats 2]

Target: torchrl_bv at least 0.5x the bare loop's transitions per second.
"""

import argparse
import tempfile
import time

import gymnasium as gym
import torch

from torchrl_bv.data import LunarLanderPilot, LunarLanderPilotConfig, collect_lunar_lander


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


def timed(fn, *args) -> float:
    start = time.perf_counter()
    n = fn(*args)
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=20_000)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rates = {"torchrl_bv": [], "bare gymnasium": [], "bare gymnasium, vectorised": []}
    for r in range(args.repeats):  # interleaved, best of repeats (shared machines are noisy)
        rates["bare gymnasium"].append(timed(bare_loop, args.size, r))
        rates["torchrl_bv"].append(timed(torchrl_bv_collect, args.size, r, args.num_envs))
        rates["bare gymnasium, vectorised"].append(
            timed(bare_vector_loop, args.size, r, args.num_envs)
        )
    best = {k: max(v) for k, v in rates.items()}
    for name, rate in best.items():
        print(f"{name:28s} {rate:10.0f} transitions/s")
    ratio = best["torchrl_bv"] / best["bare gymnasium"]
    print(f"ratio torchrl_bv / bare gymnasium:             {ratio:.2f}x (target >= 0.5x)")
    print(
        "ratio torchrl_bv / bare gymnasium, vectorised: "
        f"{best['torchrl_bv'] / best['bare gymnasium, vectorised']:.2f}x"
    )


if __name__ == "__main__":
    main()
