"""Can the planner land LunarLander with perfect dynamics? MPC settings on the oracle model.

Every episode flies the real ``LunarLander-v3`` (continuous) from ``reset(seed)`` (seeds
``--seed + i``, as ``torchrl-bv evaluate`` uses) with :class:`~torchrl_bv.envs.MPCPolicy`
planning on :class:`~torchrl_bv.envs.lunar_lander_oracle.LunarLanderOracle`, gymnasium's
own simulation of the episode's terrain (a diagnostic "perfect model", not a world model):
what the planner does with exact dynamics, so a failure is the planner's, not a learned
model's. A setting is a comma-separated list of ``key=value`` (every key optional):

- ``planner`` (``cem`` | ``cem_warm`` | ``mppi``), ``horizon``, ``population``,
  ``iterations``, ``elites``, ``action_repeat`` (``cem_warm`` only): the planner, as the
  ``planner.*`` keys of the recipes;
- ``reward``: ``registry`` (the environment registry's reward and termination from the
  predicted states, what the learned models plan with) or ``true`` (gymnasium's own reward
  and termination of the oracle's step);
- ``root``: ``source`` (the planning root takes the real bodies' full state) or
  ``observation`` (mapped from the 8 observed numbers alone, as a learned model sees it);
- ``dispersion``: ``0`` (the engines' noise at its mean, default) or ``1`` (drawn).

Each finished episode is appended at once to ``OUT_DIR/<setting>.jsonl`` (resumable: a
rerun flies only the missing episodes); the table (success, crash, out-of-bounds and
timeout rates, mean return and steps, planning CPU per real step) covers the settings
given (all settings of ``OUT_DIR`` with ``--table``), and ``--json OUT`` writes it with
every episode's record. Run with ``OMP_NUM_THREADS=1`` (one thread: the oracle is Box2D in
Python, one row at a time).

Run: ``python benchmarks/bench_landing.py OUT_DIR --setting planner=cem_warm,horizon=30
[--setting ...] [--episodes 3] [--seed 1000] [--max-steps 500] [--json OUT] [--table]``
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch

from torchrl_bv.environments import get_environment
from torchrl_bv.envs import ModelEnv, MPCPolicy, make_planner
from torchrl_bv.envs.episodes import scored_episode
from torchrl_bv.envs.lunar_lander_oracle import LunarLanderOracle, OracleReward, OracleTermination

#: A setting's keys and defaults (the defaults of recipes/planner/cem_warm.yaml).
DEFAULTS: dict[str, Any] = {
    "planner": "cem_warm",
    "horizon": 10,
    "population": 100,
    "iterations": 3,
    "elites": 10,
    "action_repeat": 1,
    "reward": "registry",
    "root": "source",
    "dispersion": 0,
}
CHOICES = {"reward": ("registry", "true"), "root": ("source", "observation")}
RATES = ("success", "crashed", "out_of_bounds", "timeout", "landed")


def parse_setting(text: str) -> dict[str, Any]:
    """``"horizon=30,planner=cem"`` -> the full setting (defaults filled in).

    Examples:
        >>> parse_setting("horizon=30,reward=true")["horizon"], parse_setting("")["planner"]
        (30, 'cem_warm')
    """
    setting = dict(DEFAULTS)
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or key not in DEFAULTS:
            raise SystemExit(
                f"--setting: expected key=value with a key of {list(DEFAULTS)}, got {item!r}"
            )
        if isinstance(DEFAULTS[key], int):
            try:
                setting[key] = int(value)
            except ValueError:
                raise SystemExit(f"--setting: {key} expects an integer, got {value!r}") from None
        else:
            setting[key] = value
    for key, choices in CHOICES.items():
        if setting[key] not in choices:
            raise SystemExit(f"--setting: {key} expects one of {choices}, got {setting[key]!r}")
    if setting["dispersion"] not in (0, 1):
        raise SystemExit(f"--setting: dispersion expects 0 or 1, got {setting['dispersion']!r}")
    return setting


def setting_name(setting: dict[str, Any]) -> str:
    """The file name of a setting's records (every key, in :data:`DEFAULTS` order).

    Examples:
        >>> setting_name(parse_setting("horizon=30"))
        'cem_warm_h30_k100_i3_e10_r1_registry_source_d0'
    """
    s = setting
    return (
        f"{s['planner']}_h{s['horizon']}_k{s['population']}_i{s['iterations']}_e{s['elites']}"
        f"_r{s['action_repeat']}_{s['reward']}_{s['root']}_d{s['dispersion']}"
    )


def fly(setting: dict[str, Any], seed: int, max_steps: int, episode: int) -> dict[str, Any]:
    """One real episode planned on the oracle; its record (``evaluate``'s, plus the setting)."""
    lander = get_environment("lunar_lander")
    real = lander.make_real_env()
    oracle = LunarLanderOracle(
        seed,
        source=real if setting["root"] == "source" else None,
        dispersion=bool(setting["dispersion"]),
    )
    if setting["reward"] == "true":
        dream = ModelEnv(
            oracle, OracleReward(oracle), OracleTermination(oracle), action_bounds=(-1.0, 1.0)
        )
    else:
        dream = lander.model_env(oracle)
    options = {"action_repeat": setting["action_repeat"]} if setting["action_repeat"] > 1 else {}
    planner = make_planner(
        dream,
        setting["planner"],
        horizon=setting["horizon"],
        population=setting["population"],
        iterations=setting["iterations"],
        elites=setting["elites"],
        **options,
    )
    mpc = MPCPolicy(planner)
    begin = time.process_time()
    try:
        episode_td, record = scored_episode(
            lander, real, mpc, seed=seed, max_steps=max_steps, episode=episode, mpc=mpc
        )
    finally:
        real.close()
        oracle.close()
    record["cpu_seconds"] = time.process_time() - begin
    record["planning_cpu_ms_per_step"] = 1e3 * record["planning_cpu_seconds"] / record["steps"]
    record["max_steps"] = max_steps
    record["rows"] = dict(oracle.counts)
    # the actions flown, to replay the episode without planning (the real env is seeded)
    record["actions"] = episode_td.get("action").tolist()
    return record


def load(path: Path) -> list[dict[str, Any]]:
    """The records of a setting's file (a torn last line, from a kill, is dropped)."""
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


def summary(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Rates, means and a 95% Wilson interval of the success rate."""
    n = len(records)
    out: dict[str, Any] = {"episodes": n}
    for key in RATES:
        out[f"{key}_rate"] = sum(bool(r[key]) for r in records) / n
    k = sum(bool(r["success"]) for r in records)
    z = 1.96
    centre = (k + z * z / 2) / (n + z * z)
    half = z * math.sqrt(k * (n - k) / n + z * z / 4) / (n + z * z)
    out["success_ci95"] = [max(0.0, centre - half), min(1.0, centre + half)]
    out["return_mean"] = statistics.fmean(r["return"] for r in records)
    out["steps_mean"] = statistics.fmean(r["steps"] for r in records)
    cpu = sum(r["planning_cpu_seconds"] for r in records)
    out["planning_cpu_ms_per_step"] = 1e3 * cpu / sum(r["steps"] for r in records)
    out["cpu_seconds"] = sum(r["cpu_seconds"] for r in records)
    return out


def table(rows: dict[str, dict[str, Any]]) -> str:
    head = (
        f"{'setting':52s} {'n':>3s} {'success':>7s} {'crash':>6s} {'oob':>5s} {'timeout':>7s}"
        f" {'landed':>6s} {'return':>7s} {'steps':>6s} {'ms/step':>8s}"
    )
    lines = [head]
    for name, s in rows.items():
        lines.append(
            f"{name:52s} {s['episodes']:3d} {s['success_rate']:7.2f} {s['crashed_rate']:6.2f}"
            f" {s['out_of_bounds_rate']:5.2f} {s['timeout_rate']:7.2f} {s['landed_rate']:6.2f}"
            f" {s['return_mean']:7.1f} {s['steps_mean']:6.0f} {s['planning_cpu_ms_per_step']:8.0f}"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path, help="where each setting's records are appended")
    parser.add_argument("--setting", action="append", default=[], help="key=value,...")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--max-steps", type=int, default=500)
    parser.add_argument("--json", type=Path, default=None, help="write the table and records")
    parser.add_argument("--table", action="store_true", help="tabulate every setting of OUT_DIR")
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    settings = {setting_name(s): s for s in map(parse_setting, args.setting)}
    for name, setting in settings.items():
        path = args.out_dir / f"{name}.jsonl"
        done = {r["seed"] for r in load(path) if r["max_steps"] == args.max_steps}
        for i in range(args.episodes):
            seed = args.seed + i
            if seed in done:
                continue
            record = {"setting": setting, **fly(setting, seed, args.max_steps, i)}
            with path.open("a") as f:
                f.write(json.dumps(record) + "\n")
            outcome = next((k for k in RATES if record[k]), "?")
            print(
                f"{name} seed {seed}: {outcome}, {record['steps']} steps, return "
                f"{record['return']:.1f}, {record['planning_cpu_ms_per_step']:.0f} ms/step",
                file=sys.stderr,
                flush=True,
            )
    names = sorted(p.stem for p in args.out_dir.glob("*.jsonl")) if args.table else settings
    seeds = set(range(args.seed, args.seed + args.episodes))
    records = {}
    for name in names:
        kept = [r for r in load(args.out_dir / f"{name}.jsonl") if r["max_steps"] == args.max_steps]
        if not args.table:
            kept = [r for r in kept if r["seed"] in seeds]
        if kept:
            records[name] = kept
    rows = {name: summary(rs) for name, rs in records.items()}
    print(f"LunarLander on the oracle model, max {args.max_steps} steps per episode")
    print(table(rows))
    if args.json is not None:
        payload = {
            name: {"setting": records[name][0]["setting"], "summary": rows[name], "episodes": rs}
            for name, rs in records.items()
        }
        args.json.write_text(json.dumps(payload, indent=1))


if __name__ == "__main__":
    main()
