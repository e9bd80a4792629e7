"""The ``torchrl-bv mbrl`` task: online model-based RL with a recipe's model, loss and trainer.

It builds what ``train`` builds (the model, its normalisers fitted on the training split of
the starting data, the loss, the trainer; :mod:`torchrl_bv.experiment.train`), the planning
policy of the environment registry (:meth:`~torchrl_bv.environments.Environment.mpc_policy`
with the ``planner`` node, e.g. the warm-started CEM) and runs
:class:`~torchrl_bv.trainers.OnlineLoop` in the run directory::

    config.yaml   the resolved configuration (the run has started)
    dataset/      the run's own dataset: the starting data, then every iteration's episodes
    logs/         the CSV logs of every epoch (train/scalars/*.csv), epochs continuing
    checkpoints/  last.pt, written every iteration (and every train.checkpoint_every epochs)
    mbrl.json     one record per finished iteration (the report reads it)

The starting data are the first ``mbrl.initial_size`` transitions (whole episodes) of the
recipe's dataset (``dataset.*``: the cache, collected when absent, or ``dataset.path``), or
with ``mbrl.initial_size=0`` ``mbrl.initial_episodes`` episodes of the environment's
``random`` yardstick. Every check that can fail (the configuration, the planner, the
dataset's environment, the split) runs before anything is written, and a fresh run that
fails leaves no run directory behind.
"""

from __future__ import annotations

import copy
import logging
import math
import shutil
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_bv._checks import is_int, is_real
from torchrl_bv.experiment.build import SEED_MAX, check_horizon, check_splits, validate_config
from torchrl_bv.experiment.device import resolve_device
from torchrl_bv.experiment.errors import ConfigError, RunDirectoryError
from torchrl_bv.experiment.rundir import RunDirectory
from torchrl_bv.experiment.train import (
    IGNORED_ON_RESUME,
    _build_components,
    _check_logger,
    _extra_loggers,
    _lowered,
    _only_hydra_files,
    _optimizer_options,
    _output_dir,
    _remove_empty_parents,
    _write_hydra_record,
    check_lowered,
)
from torchrl_bv.names import MBRL_DATASET_DIR, MBRL_FILE

__all__ = ["MBRL_IGNORED_ON_RESUME", "check_mbrl_config", "mbrl_task"]

log = logging.getLogger(__name__)

#: Keys that may differ when an ``mbrl`` run resumes (``mbrl.iterations`` only upwards).
MBRL_IGNORED_ON_RESUME = (*IGNORED_ON_RESUME, "mbrl.iterations")
_INTEGERS = (
    ("iterations", 1),
    ("episodes", 1),
    ("epochs", 1),
    ("initial_size", 0),
    ("initial_episodes", 1),
    ("initial_epochs", 0),
)


def check_mbrl_config(cfg: DictConfig) -> None:
    """The checks of the ``mbrl`` and ``planner`` nodes (one line each, a ConfigError).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from torchrl_bv.experiment.mbrl_schema import MbrlRunConfig
        >>> cfg = OmegaConf.structured(MbrlRunConfig)
        >>> cfg.mbrl.iterations = 0
        >>> check_mbrl_config(cfg)
        Traceback (most recent call last):
        ...
        torchrl_bv.experiment.errors.ConfigError: mbrl.iterations: expected an integer >= 1, got 0.
        >>> cfg.mbrl.iterations, cfg.planner.elites = 1, 200
        >>> check_mbrl_config(cfg)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_bv.experiment.errors.ConfigError: planner.elites: expected at most population ...
    """
    from torchrl_bv.envs import check_planner_options

    node = cfg.mbrl
    for key, low in _INTEGERS:
        value = node.get(key)
        if not is_int(value) or value < low:
            raise ConfigError(f"mbrl.{key}: expected an integer >= {low}, got {value!r}.")
    if node.max_steps is not None and (not is_int(node.max_steps) or node.max_steps < 1):
        raise ConfigError(
            f"mbrl.max_steps: expected null or an integer >= 1, got {node.max_steps!r}."
        )
    if not is_real(node.noise) or not math.isfinite(node.noise) or node.noise < 0:
        raise ConfigError(f"mbrl.noise: expected a finite number >= 0, got {node.noise!r}.")
    if not is_int(node.seed) or not 0 <= node.seed <= SEED_MAX - node.iterations - 1:
        raise ConfigError(
            f"mbrl.seed: expected an integer in [0, 2**64 - 2 - mbrl.iterations] (iteration i "
            f"seeds with mbrl.seed + 1 + i), got {node.seed!r}."
        )
    if cfg.split.by != "episode":
        raise ConfigError(
            f"split.by: mbrl splits whole episodes (new episodes keep their split as the "
            f"dataset grows): expected episode, got {cfg.split.by!r}."
        )
    options = OmegaConf.to_container(cfg.planner, resolve=True)
    assert isinstance(options, dict)
    try:
        check_planner_options(**options)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"planner.{err}") from None


def _validate(cfg: DictConfig) -> None:
    check_mbrl_config(cfg)
    if cfg.get("population"):  # OnlineLoop plans with one model
        raise ConfigError(
            "population: torchrl-bv mbrl trains one world model; run one mbrl per "
            "coefficient (e.g. a sweep over loss.alpha) instead."
        )
    if cfg.mbrl.initial_size == 0:  # dataset.size follows it: unused, but train checks it
        cfg = copy.deepcopy(cfg)
        cfg.dataset.size = 1
    validate_config(cfg)


def _flat(node: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in node.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _check_run_dir(run_dir: RunDirectory, cfg: DictConfig) -> bool:
    """Whether the run is finished (and skipped); refuses what cannot be continued."""
    from torchrl_bv.trainers.online import read_records

    records = read_records(run_dir.path / MBRL_FILE)
    started = run_dir.has_started() or (run_dir.path / MBRL_DATASET_DIR).exists()
    if not started:
        return False
    if not cfg.resume:
        what = "a finished" if len(records) >= cfg.mbrl.iterations else "an unfinished"
        raise RunDirectoryError(
            f"{run_dir.path}: holds {what} mbrl run ({len(records)} iterations in {MBRL_FILE}); "
            "continue or extend it with resume=true (torchrl-bv mbrl RUN_DIR "
            "[mbrl.iterations=N]), or pick another directory with hydra.run.dir=..."
        )
    if run_dir.config_path.is_file():
        saved = _flat(OmegaConf.to_container(run_dir.read_config(), resolve=True))
        now = _flat(OmegaConf.to_container(cfg, resolve=True))
        for key in sorted(set(saved) | set(now)):
            if key in MBRL_IGNORED_ON_RESUME or _lowered(key, saved.get(key), now.get(key)):
                continue  # a lowered num_sequences is compared by check_lowered, split known
            if saved.get(key) != now.get(key):
                raise RunDirectoryError(
                    f"{run_dir.path}: cannot resume, {key} was {saved.get(key)!r} and is now "
                    f"{now.get(key)!r}; use the original overrides or another run directory."
                )
    if len(records) > cfg.mbrl.iterations:
        raise RunDirectoryError(
            f"{run_dir.path}: cannot resume, it holds {len(records)} iterations and "
            f"mbrl.iterations={cfg.mbrl.iterations}; a run can be extended, not shortened."
        )
    return len(records) == cfg.mbrl.iterations


def _starting_data(cfg: DictConfig, environment: Any) -> tuple[Any, Any, dict[str, Any]]:
    """(transitions, metadata, source) of the data the loop starts from (module docstring)."""
    from torchrl_bv.data import DatasetMetadata
    from torchrl_bv.data.online import first_episodes
    from torchrl_bv.experiment.dataset import prepare_dataset
    from torchrl_bv.trainers.online import collect_episodes, online_env, stored_keys

    size = int(cfg.mbrl.initial_size)
    if size > 0:
        dataset = prepare_dataset(cfg, progress=bool(cfg.train.progress))
        data = first_episodes(dataset.data, size).to_tensordict()
        meta = copy.deepcopy(dataset.metadata)
        meta.requested_size = size
        source = {
            "dataset": str(dataset.path),
            "checksum": dataset.metadata.checksum,
            "transitions": int(data.shape[0]),
        }
        return data, meta, source
    episodes, seed = int(cfg.mbrl.initial_episodes), int(cfg.mbrl.seed)
    env = online_env(environment.make_real_env, cfg.mbrl.max_steps)
    try:
        env.set_seed(seed)
        torch.manual_seed(seed)
        policy = environment.yardstick("random", env)
        data = collect_episodes(env, policy, episodes=episodes, keys=stored_keys(cfg.env))
    finally:
        env.close()
    meta = DatasetMetadata(
        env_name=str(cfg.env),
        operator="random",
        seed=seed,
        requested_size=int(data.shape[0]),
        collection={"collector": "torchrl.collectors.Collector", "policy": "random yardstick"},
    )
    return data, meta, {"random_episodes": episodes, "seed": seed}


def _check_reference_world(cfg: DictConfig, environment: Any) -> None:
    node = cfg.dataset.get("env_kwargs")
    env_kwargs = OmegaConf.to_container(node, resolve=True) if node else {}
    changed = environment.non_default_options(env_kwargs)
    if changed:
        raise ConfigError(
            f"dataset.env_kwargs: mbrl plans and flies in the reference {environment.name} "
            f"world (the planning reward reads its observation layout), got {changed}."
        )


def _policy(cfg: DictConfig, environment: Any, model: Any) -> tuple[Any, Any]:
    """(the real environment's policy, the MPCPolicy in it) on ``model``."""
    planner = OmegaConf.to_container(cfg.planner, resolve=True)
    operator = OmegaConf.to_container(cfg.dataset.operator, resolve=True) or None
    return environment.mpc_policy(model, planner, operator_config=operator)


def _check_noise(cfg: DictConfig, environment: Any, mpc: Any) -> None:
    """``mbrl.noise`` fits the planned action (a probability for discrete moves)."""
    from torchrl_bv.trainers.online import ExplorationNoise

    env = environment.make_real_env()
    try:
        ExplorationNoise(env.full_action_spec[mpc.action_key], float(cfg.mbrl.noise))
    except ValueError as err:
        raise ConfigError(f"mbrl.noise: {str(err).partition(': ')[2]}.") from None
    finally:
        env.close()


def mbrl_task(cfg: DictConfig) -> list[dict[str, Any]]:
    """Runs (or continues) one online model-based RL run; returns the ``mbrl.json`` records.

    ``threads`` sets torch's intra-op threads for the run only.
    """
    threads = torch.get_num_threads()
    try:
        if cfg.threads > 0:
            torch.set_num_threads(int(cfg.threads))
        run_dir = RunDirectory(_output_dir())
        with run_dir.lock():
            return _mbrl_locked(cfg, run_dir)
    finally:
        torch.set_num_threads(threads)


def _fingerprint_config(cfg: DictConfig) -> dict[str, Any]:
    config = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(config, dict)
    for key in MBRL_IGNORED_ON_RESUME:
        head, _, tail = key.partition(".")
        if tail and isinstance(config.get(head), dict):
            config[head].pop(tail, None)
        elif not tail:
            config.pop(head, None)
    return config


def _mbrl_locked(cfg: DictConfig, run_dir: RunDirectory) -> list[dict[str, Any]]:
    from torchrl_bv.data import load_dataset
    from torchrl_bv.data.errors import SplitError
    from torchrl_bv.data.online import online_record, online_splits, start_online_dataset
    from torchrl_bv.data.storage import remove_partial_writes
    from torchrl_bv.environments import get_environment
    from torchrl_bv.trainers.online import OnlineLoop, read_records

    dataset_dir = run_dir.path / MBRL_DATASET_DIR
    fresh = not run_dir.has_started() and not dataset_dir.exists()
    for leftover in run_dir.remove_leftovers():
        log.info("removed %s, left by an interrupted write", leftover)
    try:
        _validate(cfg)
        device = resolve_device(cfg.device)
        _check_logger(cfg)
        if _check_run_dir(run_dir, cfg):
            log.info(
                "%s: already finished (%d iterations), skipped", run_dir.path, cfg.mbrl.iterations
            )
            return read_records(run_dir.path / MBRL_FILE)
        _write_hydra_record(cfg, run_dir)
        optimizers = _optimizer_options(cfg)
        environment = get_environment(str(cfg.env))
        _check_reference_world(cfg, environment)
        for leftover in remove_partial_writes(dataset_dir):
            log.info("removed %s, left by an interrupted write", leftover)
        if dataset_dir.exists():
            dataset = load_dataset(dataset_dir, env_name=str(cfg.env))
            start = dataset.data[: int(online_record(dataset.metadata)["initial_transitions"])]
            start_meta = None
        else:
            start, start_meta, source = _starting_data(cfg, environment)
        record = {"initial_transitions": int(start.shape[0])}
        fractions = [float(f) for f in cfg.split.fractions]
        try:
            splits = online_splits(start, record, fractions=fractions, seed=int(cfg.split.seed))
        except SplitError as err:
            raise ConfigError(
                f"mbrl.initial_size={cfg.mbrl.initial_size}, mbrl.initial_episodes="
                f"{cfg.mbrl.initial_episodes}: the starting data are too small to split by "
                f"episode ({err.problem}); start from more."
            ) from None
        check_splits(cfg, splits)
        check_horizon(cfg, splits.validation)
        check_lowered(run_dir, cfg)
        torch.manual_seed(int(cfg.seed))
        components = _build_components(cfg, splits, optimizers, device)
        _check_noise(cfg, environment, _policy(cfg, environment, components["model"])[1])
    except BaseException:
        if fresh and run_dir.path.is_dir() and _only_hydra_files(run_dir.path):
            shutil.rmtree(run_dir.path, ignore_errors=True)
            _remove_empty_parents(run_dir.path)
        raise
    run_dir.write_config(cfg)  # the run has started (an extension records its iterations)
    if start_meta is not None:
        start_online_dataset(dataset_dir, start, start_meta, source=source)
    policy, mpc = _policy(cfg, environment, components["model"])
    loop = OnlineLoop(
        components["trainer"],
        dataset_dir,
        environment.make_real_env,
        policy,
        run_dir=run_dir.path,
        episodes=int(cfg.mbrl.episodes),
        epochs=int(cfg.mbrl.epochs),
        initial_epochs=int(cfg.mbrl.initial_epochs),
        fractions=fractions,
        split_seed=int(cfg.split.seed),
        seed=int(cfg.mbrl.seed),
        noise=float(cfg.mbrl.noise),
        action_key=mpc.action_key,
        max_steps=None if cfg.mbrl.max_steps is None else int(cfg.mbrl.max_steps),
        mpc=mpc,
        score=environment.score,
        metrics=environment.metrics,
        horizons=[int(h) for h in cfg.eval.horizons],
        config=_fingerprint_config(cfg),
        checkpoint_every=int(cfg.train.checkpoint_every),
        extra_loggers=_extra_loggers(cfg, run_dir),
        progress=bool(cfg.train.progress),
    )
    records = loop.run(int(cfg.mbrl.iterations))
    print(
        f"{len(records)} iterations recorded in {Path(run_dir.path) / MBRL_FILE}; "
        f"curves: torchrl-bv report {run_dir.path}"
    )
    return records
