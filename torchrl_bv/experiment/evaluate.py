"""The ``torchrl-bv evaluate`` command: closed-loop episodes with MPC on every trained model.

For each finished run below the given directory (a run or a sweep) the world model is
rebuilt from the run's ``config.yaml`` and its checkpoint, wrapped as a
:class:`~torchrl_bv.envs.ModelEnv` with the reward and termination that the environment
registry (:mod:`torchrl_bv.environments`) names for the run's environment (LunarLander:
:class:`~torchrl_bv.envs.LunarLanderReward` and
:class:`~torchrl_bv.envs.LunarLanderTermination`; predator-prey: the predators' model with
:class:`~torchrl_bv.envs.PursuitReward`, the prey driven by the scripted controller of the
data), and flies ``episodes`` episodes in the registry's real environment with a torchrl
planner as its policy (:class:`~torchrl_bv.envs.MPCPolicy`), each scored by the registry's
scorer. Episode ``i`` starts from
``env.reset(seed=seed + i)`` with torch seeded by the same number, for every model and
yardstick alike.

``evaluation.json`` (beside ``results.json``) holds the settings, one record per episode
(outcome, return, planning time, the model's open-loop NLL along the executed trajectory)
and a summary; it is rewritten atomically after every episode, under the run's lock, so a
killed evaluation continues with the next episode when run again with the same settings.
Yardsticks (``yardsticks=[heuristic,random]``, the registry's policies without a model)
are written to ``DIR/yardsticks/<env>/<name>/evaluation.json``. The command's typed schema
is :mod:`torchrl_bv.experiment.evaluate_schema`. (Formerly
``torchrl_bv.experiment.closed_loop``, still importable; this module's former content, the
test-split metrics, is :mod:`torchrl_bv.experiment.split_metrics`, and
``evaluate_test_split`` is still importable from here.)
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torch import nn
from tqdm.auto import tqdm

from torchrl_bv._checks import check_int, is_int
from torchrl_bv.environments import YARDSTICKS, Environment, get_environment
from torchrl_bv.experiment.build import SEED_MAX, build
from torchrl_bv.experiment.device import resolve_device
from torchrl_bv.experiment.errors import ConfigError, RunDirectoryError
from torchrl_bv.experiment.rundir import CONFIG_FILE, RunDirectory
from torchrl_bv.experiment.split_metrics import evaluate_test_split  # also the former path
from torchrl_bv.files import atomic_write_text
from torchrl_bv.names import EVALUATION_FILE

__all__ = [
    "EVALUATION_FILE",
    "YARDSTICKS",
    "check_evaluate_config",
    "evaluate_task",
    "evaluate_test_split",
    "find_evaluable_runs",
    "load_world_model",
    "summarise_episodes",
]

log = logging.getLogger(__name__)

EVALUATION_FORMAT = 1
YARDSTICKS_DIR = "yardsticks"
_NOT_AVERAGED = ("episode", "seed")


# ------------------------------------------------------------------ configuration
def _int_at_least(cfg: DictConfig, key: str, low: int) -> int:
    try:
        return check_int(key, OmegaConf.select(cfg, key), low=low)
    except ValueError as err:
        raise ConfigError(f"{err}.") from None


def check_evaluate_config(cfg: DictConfig) -> None:
    """Range and choice checks of the ``evaluate`` configuration (one line each).

    The ``planner`` node is checked by :func:`torchrl_bv.envs.check_planner_options`, the
    checks of the planner factory itself; its ``ValueError`` becomes a
    :class:`~torchrl_bv.experiment.errors.ConfigError` naming the ``planner.*`` key.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from torchrl_bv.experiment.evaluate_schema import EvaluateRunConfig
        >>> cfg = OmegaConf.structured(EvaluateRunConfig(dir="runs/x"))
        >>> cfg.planner.horizon = 0
        >>> check_evaluate_config(cfg)
        Traceback (most recent call last):
        ...
        torchrl_bv.experiment.errors.ConfigError: planner.horizon: expected an integer >= 1, got 0.
    """
    from torchrl_bv.envs import check_planner_options

    if cfg.dir is None:
        raise ConfigError(
            "dir: name the run or sweep directory to evaluate (torchrl-bv evaluate DIR ...)."
        )
    options = OmegaConf.to_container(cfg.planner)
    assert isinstance(options, dict)
    try:
        check_planner_options(**options)
    except (TypeError, ValueError) as err:  # TypeError: a key the planner does not take
        raise ConfigError(f"planner.{err}") from None
    episodes = _int_at_least(cfg, "episodes", 1)
    seed = _int_at_least(cfg, "seed", 0)
    if seed + episodes - 1 > SEED_MAX:
        raise ConfigError(f"seed: seed + episodes - 1 must be at most 2**64 - 1, got {seed}.")
    if cfg.max_steps is not None:
        _int_at_least(cfg, "max_steps", 1)
    if any(not is_int(h) or h < 1 for h in cfg.horizons):
        raise ConfigError(f"horizons: expected integers >= 1, got {list(cfg.horizons)}.")
    unknown = [name for name in cfg.yardsticks if name not in YARDSTICKS]
    if unknown:
        raise ConfigError(
            f"yardsticks: expected names among {', '.join(YARDSTICKS)}, got {unknown[0]!r}."
        )
    _int_at_least(cfg, "threads", 0)


# ------------------------------------------------------------------ runs and models
def _not_evaluable(run: RunDirectory, include_diverged: bool) -> str | None:
    """Why ``run`` cannot be evaluated (``None`` when it can)."""
    from torchrl_bv.trainers import CHECKPOINT_NAME

    if not (run.checkpoint_dir / CHECKPOINT_NAME).is_file():
        return f"no trained model (no {run.checkpoint_dir.name}/{CHECKPOINT_NAME}); train it first"
    if not run.is_finished():
        return "unfinished run (no results.json); finish it with torchrl-bv train RUN_DIR"
    verdict = run.read_results().get("divergence") or {}
    if verdict.get("diverged") and not include_diverged:
        return "training diverged (results.json); include_diverged=true evaluates it anyway"
    return None


def find_evaluable_runs(directory: Path, *, include_diverged: bool = False) -> list[RunDirectory]:
    """The finished runs with a model at or below ``directory``, sorted by path.

    A run directory that cannot be evaluated is refused with the reason; in a sweep such
    runs are skipped with a warning, and a sweep without any evaluable run is refused.

    Raises:
        RunDirectoryError: see above (one line naming the directory and what is missing).
    """
    if not directory.is_dir():
        raise RunDirectoryError(f"{directory}: no such directory.")
    if (directory / CONFIG_FILE).is_file():
        run = RunDirectory(directory)
        reason = _not_evaluable(run, include_diverged)
        if reason is not None:
            raise RunDirectoryError(f"{directory}: cannot evaluate, {reason}.")
        return [run]
    found = [
        RunDirectory(p.parent)
        for p in sorted(directory.rglob(CONFIG_FILE))
        if ".hydra" not in p.relative_to(directory).parts
    ]
    if not found:
        raise RunDirectoryError(
            f"{directory}: no torchrl-bv run found (no {CONFIG_FILE} in it or below it)."
        )
    runs = []
    for run in found:
        reason = _not_evaluable(run, include_diverged)
        if reason is None:
            runs.append(run)
        else:
            log.warning("%s: skipped, %s", run.path, reason)
    if not runs:
        raise RunDirectoryError(
            f"{directory}: none of its {len(found)} runs can be evaluated (finished runs with "
            "checkpoints/last.pt are needed; the log above says why for each)."
        )
    return runs


def load_world_model(
    run: RunDirectory, device: torch.device | str = "cpu"
) -> tuple[DictConfig, nn.Module]:
    """The run's resolved configuration and its trained world model (eval mode, no grads).

    The model is built from ``config.yaml`` (``model`` node) and loaded from the trainer
    state of ``checkpoints/last.pt`` (``torch.load(weights_only=True)``, onto the CPU, so a
    checkpoint written on a GPU loads anywhere), normalisers included, then moved to
    ``device``.
    """
    from torchrl_bv.trainers import CHECKPOINT_NAME
    from torchrl_bv.trainers import load_world_model as load_trained

    cfg = run.read_config()
    model = load_trained(run.checkpoint_dir / CHECKPOINT_NAME, build("model", cfg.model))
    model.eval().requires_grad_(False)
    return cfg, model.to(device)


# ------------------------------------------------------------------ policies
@dataclass
class _Target:
    """What one ``evaluation.json`` evaluates: an environment, a policy and maybe a model."""

    directory: Path
    env_name: str
    policy_name: str
    info: dict[str, Any]
    make: Callable[[], tuple[Any, Any, Any]]  # -> (real env, policy, MPCPolicy or None)
    model: nn.Module | None = None

    @property
    def environment(self) -> Environment:
        """Its entry of the environment registry."""
        return get_environment(self.env_name)


def _planner_policy(
    environment: Environment, model: nn.Module, run_cfg: DictConfig, cfg: DictConfig
) -> tuple[Any, Any]:
    """(the real environment's policy, the MPCPolicy in it) for a run's model."""
    planner = OmegaConf.to_container(cfg.planner)
    assert isinstance(planner, dict)
    operator = run_cfg.dataset.get("operator")
    operator_config = OmegaConf.to_container(operator) if operator is not None else None
    return environment.mpc_policy(
        model, planner, sample=bool(cfg.sample), operator_config=operator_config
    )


def _check_reference_world(run: RunDirectory, run_cfg: DictConfig, env: Environment) -> None:
    """Refuses a run trained on other environment options than the planning reward reads."""
    env_kwargs = OmegaConf.to_container(run_cfg.dataset.get("env_kwargs", {}))
    assert isinstance(env_kwargs, dict)
    changed = env.non_default_options(env_kwargs)
    if changed:
        raise ConfigError(
            f"{run.path}: evaluate plans in the reference {env.name} world with its default "
            "options (the planning reward reads that observation layout, e.g. the prey's slot "
            f"of the full predator-prey observation); this run was trained with "
            f"dataset.env_kwargs {changed}."
        )


def _run_target(run: RunDirectory, cfg: DictConfig) -> _Target:
    run_cfg, model = load_world_model(run, resolve_device(cfg.device))
    env_name = str(run_cfg.env)
    environment = get_environment(env_name)
    _check_reference_world(run, run_cfg, environment)
    results = run.read_results()
    info = {
        "method": results.get("method", run_cfg.method.label),
        "run_seed": int(run_cfg.seed),
        "setting": _setting(run_cfg),
    }

    def make() -> tuple[Any, Any, Any]:
        env = environment.make_real_env()
        policy, mpc = _planner_policy(environment, model, run_cfg, cfg)
        return env, policy, mpc

    return _Target(run.path, env_name, str(cfg.planner.name), info, make, model)


def _yardstick_target(directory: Path, env_name: str, name: str) -> _Target:
    environment = get_environment(env_name)
    if name not in environment.yardsticks:
        raise ConfigError(
            f"yardsticks: {env_name} has no yardstick {name!r}; expected names among "
            f"{', '.join(environment.yardstick_names)}."
        )

    def make() -> tuple[Any, Any, Any]:
        env = environment.make_real_env()
        return env, environment.yardstick(name, env), None

    path = directory / YARDSTICKS_DIR / env_name / name
    return _Target(path, env_name, name, {"method": name}, make)


def _setting(run_cfg: DictConfig) -> str:
    mo = run_cfg.get("meta_objective") or {}
    if "w" in mo:
        return f"w={float(mo.w):g}"
    if "horizon" in mo:
        return f"H={int(mo.horizon)}"
    return str(mo.get("_target_", "-")).rsplit(".", 1)[-1]


# ------------------------------------------------------------------ episodes
def _settings(target: _Target, cfg: DictConfig) -> dict[str, Any]:
    """What an existing ``evaluation.json`` must agree on to be continued."""
    settings: dict[str, Any] = {
        "env": target.env_name,
        "policy": target.policy_name,
        "seed": int(cfg.seed),
        "max_steps": int(cfg.max_steps or target.environment.max_steps),
    }
    if target.model is not None:
        settings["planner"] = OmegaConf.to_container(cfg.planner)
        settings["sample"] = bool(cfg.sample)
        settings["horizons"] = [int(h) for h in cfg.horizons]
    return settings


def _open_loop_error(model: nn.Module, episode: TensorDictBase, horizons: list[int]) -> dict:
    """The model's raw NLL along the executed trajectory (``evaluate_test_split``'s metrics)."""
    steps = episode.shape[0]
    device = next(model.parameters()).device
    if device.type != "cpu":  # the real environment's trajectory is on the CPU
        episode = episode.to(device)
    fits = [h for h in horizons if h <= steps]
    metrics: dict[str, float | None] = {f"open_loop_nll_h{h}": None for h in horizons}
    metrics.update(evaluate_test_split(model, episode, horizons=fits, num_sequences=steps))
    return {
        f"model_{k}": None if v is None or not math.isfinite(v) else v for k, v in metrics.items()
    }


def summarise_episodes(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over the episodes: ``<flag>_rate`` for booleans, ``<number>_mean`` otherwise.

    ``planning_seconds_per_step`` and ``planning_cpu_seconds_per_step`` are pooled (total
    planning time / total steps); ``None`` entries (e.g. no capture, an open-loop horizon
    longer than the episode) are left out of their mean.

    Examples:
        >>> summarise_episodes([
        ...     {"episode": 0, "success": True, "return": 10.0, "steps": 10,
        ...      "planning_seconds": 1.0},
        ...     {"episode": 1, "success": False, "return": 20.0, "steps": 30,
        ...      "planning_seconds": 1.0}])  # doctest: +NORMALIZE_WHITESPACE
        {'episodes': 2, 'success_rate': 0.5, 'return_mean': 15.0, 'steps_mean': 20.0,
         'planning_seconds_mean': 1.0, 'planning_seconds_per_step': 0.05}
    """
    summary: dict[str, Any] = {"episodes": len(episodes)}
    keys = [k for k in episodes[0] if k not in _NOT_AVERAGED] if episodes else []
    for key in keys:
        values = [e.get(key) for e in episodes]
        if all(isinstance(v, bool) for v in values):
            summary[f"{key}_rate"] = sum(values) / len(values)
            continue
        numbers = [float(v) for v in values if isinstance(v, (int, float))]
        summary[f"{key}_mean"] = sum(numbers) / len(numbers) if numbers else None
    steps = sum(int(e["steps"]) for e in episodes)
    for key in ("planning_seconds", "planning_cpu_seconds"):
        if key in keys:
            total = sum(float(e[key]) for e in episodes)
            summary[f"{key}_per_step"] = total / steps if steps else None
    return summary


#: Planner keys added after evaluations were first written, with the value those ran with.
_PLANNER_KEYS_ADDED = {"action_repeat": 1}


def _saved_episodes(path: Path, settings: dict[str, Any], overwrite: bool) -> list[dict]:
    """The episodes already in ``path`` (none: start afresh), refused if set up otherwise."""
    if not path.is_file() or overwrite:
        return []
    try:
        record = json.loads(path.read_text())
        saved, episodes = record["settings"], list(record["episodes"])
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise RunDirectoryError(
            f"{path}: not a readable evaluation ({type(err).__name__}: {err}); delete it or "
            "pass overwrite=true."
        ) from None
    if isinstance(saved.get("planner"), dict):  # written before a planner key existed
        saved["planner"] = {**_PLANNER_KEYS_ADDED, **saved["planner"]}
    for key in sorted(set(saved) | set(settings)):
        if saved.get(key) != settings.get(key):
            raise RunDirectoryError(
                f"{path}: holds an evaluation with {key}={saved.get(key)!r}, now "
                f"{settings.get(key)!r}; use the same settings to continue it, or "
                "overwrite=true to replace it."
            )
    return episodes


def _evaluate_target(target: _Target, cfg: DictConfig) -> Path:
    from torchrl_bv.envs.episodes import scored_episode

    environment = target.environment
    bar_keys = (environment.metrics[0].summary_key, "return_mean")  # shown by the bar
    settings = _settings(target, cfg)
    path = target.directory / EVALUATION_FILE
    episodes_wanted = int(cfg.episodes)
    horizons = [int(h) for h in cfg.horizons]
    with RunDirectory(target.directory).lock():
        episodes = _saved_episodes(path, settings, bool(cfg.overwrite))
        if len(episodes) >= episodes_wanted:
            log.info("%s: %d episodes already evaluated", path, len(episodes))
            return path
        env, policy, mpc = target.make()
        label = " ".join(str(v) for v in target.info.values())
        bar = tqdm(
            range(len(episodes), episodes_wanted),
            initial=len(episodes),
            total=episodes_wanted,
            desc=f"{target.policy_name} {label}",
            unit="episode",
            disable=not cfg.progress,
        )
        try:
            for i in bar:
                episode, record = scored_episode(
                    environment,
                    env,
                    policy,
                    seed=int(cfg.seed) + i,
                    max_steps=settings["max_steps"],
                    episode=i,
                    mpc=mpc,
                )
                if target.model is not None:
                    record.update(_open_loop_error(target.model, episode, horizons))
                episodes.append(record)
                summary = summarise_episodes(episodes)
                bar.set_postfix(
                    {k: f"{v:.3g}" for k, v in summary.items() if k in bar_keys and v is not None},
                    refresh=False,
                )
                content = {
                    "format": EVALUATION_FORMAT,
                    **target.info,
                    "settings": settings,
                    "summary": summary,
                    "episodes": episodes,
                }
                atomic_write_text(path, json.dumps(content, indent=2) + "\n")
        finally:
            bar.close()
            env.close()
    return path


def evaluate_task(cfg: DictConfig) -> list[Path]:
    """Evaluates every run (and yardstick) of ``cfg.dir``; returns the ``evaluation.json`` paths.

    ``threads`` sets torch's intra-op threads for the evaluation only.
    """
    check_evaluate_config(cfg)
    resolve_device(cfg.device)  # an unavailable device is refused before any run is read
    threads = torch.get_num_threads()
    try:
        if cfg.threads > 0:
            torch.set_num_threads(int(cfg.threads))
        directory = Path(cfg.dir).expanduser()
        runs = find_evaluable_runs(directory, include_diverged=bool(cfg.include_diverged))
        targets = [_run_target(run, cfg) for run in runs]
        env_names = sorted({t.env_name for t in targets})
        targets += [
            _yardstick_target(directory, env_name, name)
            for env_name in env_names
            for name in cfg.yardsticks
        ]
        paths = [_evaluate_target(target, cfg) for target in targets]
    finally:
        torch.set_num_threads(threads)
    for path in paths:
        print(f"evaluation written to {path}")
    return paths
