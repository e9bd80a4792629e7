"""The ``torchrl-bv train`` task: one run, from the composed configuration to ``results.json``.

Order of work (so that nothing half-done looks finished):

1. checks of the configuration and of the run directory (finished? resumable?);
2. the dataset: loaded from the cache or ``dataset.path``, collected first when absent;
3. the episode split and the check that the open-loop horizon fits the validation split;
4. the components, each built from its ``_target_`` node;
5. ``config.yaml`` (the resolved configuration) is written: the run has started;
6. training with :func:`torchrl_bv.trainers.fit` (CSV logs, checkpoints, resume);
7. evaluation of the final model on the test split, written last as ``results.json``.

A failure in steps 1-4 of a fresh run removes the run directory Hydra created, so a
broken command leaves nothing behind.
"""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_bv.experiment.build import build, check_horizon, validate_config
from torchrl_bv.experiment.errors import ConfigError, RunDirectoryError
from torchrl_bv.experiment.rundir import RunDirectory

__all__ = ["train_task", "IGNORED_ON_RESUME"]

log = logging.getLogger(__name__)

LOGGER_NAME = "train"  # CSV scalars in <run>/logs/train/scalars/<name>.csv

# Keys that may differ between a run and its resumption.
IGNORED_ON_RESUME = ("resume", "threads", "train.progress")


def _output_dir() -> Path:
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir)


def _only_hydra_files(path: Path) -> bool:
    return all(p.name == ".hydra" or p.suffix == ".log" for p in path.iterdir())


def _remove_empty_parents(path: Path) -> None:
    """Removes the empty ``runs/<env>/<method>`` levels Hydra created above a failed run."""
    cwd = Path.cwd().resolve()
    for parent in path.resolve().parents:
        if parent == cwd or cwd not in parent.parents:
            return  # never above the working directory
        try:
            parent.rmdir()
        except OSError:
            return  # not empty (other runs) or not ours


def _check_same_config(run_dir: RunDirectory, cfg: DictConfig) -> None:
    saved = OmegaConf.to_container(run_dir.read_config(), resolve=True)
    now = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(saved, dict) and isinstance(now, dict)

    def flat(d: dict, prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict):
                out.update(flat(v, key + "."))
            else:
                out[key] = v
        return out

    a, b = flat(saved), flat(now)
    for key in sorted(set(a) | set(b)):
        if key in IGNORED_ON_RESUME:
            continue
        if a.get(key) != b.get(key):
            raise RunDirectoryError(
                f"{run_dir.path}: cannot resume, {key} was {a.get(key)!r} and is now "
                f"{b.get(key)!r}; use the original overrides or another run directory."
            )


def _check_run_dir(run_dir: RunDirectory, cfg: DictConfig) -> bool:
    """Returns True when the run is already finished (and ``resume`` asks to skip it)."""
    if run_dir.is_finished():
        if cfg.resume:
            if run_dir.config_path.is_file():
                _check_same_config(run_dir, cfg)
            return True
        raise RunDirectoryError(
            f"{run_dir.path}: holds a finished run (results.json); pick another directory "
            "(hydra.run.dir=...) or delete it."
        )
    if run_dir.has_started():
        if not cfg.resume:
            raise RunDirectoryError(
                f"{run_dir.path}: holds an unfinished run; continue it with resume=true "
                "(or pick another directory with hydra.run.dir=...)."
            )
        if run_dir.config_path.is_file():
            _check_same_config(run_dir, cfg)
    return False


def _split(cfg: DictConfig, dataset: Any) -> Any:
    from torchrl_bv.data import split_by_episode, split_random

    fractions = list(cfg.split.fractions)
    if cfg.split.by == "episode":
        return split_by_episode(dataset.data, fractions=fractions, seed=int(cfg.split.seed))
    return split_random(dataset.data, fractions=fractions, seed=int(cfg.split.seed))


def train_task(cfg: DictConfig) -> dict[str, Any]:
    """Runs one training run; returns the content of ``results.json``.

    ``threads`` sets torch's intra-op threads for the run only (restored afterwards, so
    calling it in-process leaves the caller's setting alone).
    """
    threads = torch.get_num_threads()
    try:
        if cfg.threads > 0:
            torch.set_num_threads(int(cfg.threads))
        return _train(cfg)
    finally:
        torch.set_num_threads(threads)


def _train(cfg: DictConfig) -> dict[str, Any]:
    run_dir = RunDirectory(_output_dir())
    fresh = not run_dir.has_started() and not run_dir.is_finished()
    try:
        validate_config(cfg)
        if _check_run_dir(run_dir, cfg):
            log.info("%s: already finished, skipped", run_dir.path)
            return run_dir.read_results()
        optimizers = _optimizer_options(cfg)  # before a possibly long collection
        from torchrl_bv.experiment.dataset import prepare_dataset

        dataset = prepare_dataset(cfg, progress=bool(cfg.train.progress))
        splits = _split(cfg, dataset)
        check_horizon(cfg, splits.validation)
        torch.manual_seed(int(cfg.seed))
        components = _build_components(cfg, splits, optimizers)
    except BaseException:
        if fresh and run_dir.path.is_dir() and _only_hydra_files(run_dir.path):
            shutil.rmtree(run_dir.path, ignore_errors=True)
            _remove_empty_parents(run_dir.path)
        raise
    if not run_dir.config_path.is_file():
        run_dir.write_config(cfg)
    start = time.perf_counter()
    model = _fit(cfg, run_dir, splits, components)
    from torchrl_bv.experiment.evaluate import evaluate_test_split

    test = evaluate_test_split(
        model,
        splits.test,
        horizons=list(cfg.eval.horizons),
        num_sequences=int(cfg.eval.num_sequences),
        seed=int(cfg.seed),
    )
    results = {
        "test": test,
        "env": cfg.env,
        "method": cfg.method.label,
        "seed": int(cfg.seed),
        "epochs": int(cfg.train.epochs),
        "split_sizes": {k: len(getattr(splits, k)) for k in ("train", "validation", "test")},
        "dataset": str(dataset.path),
        "train_seconds": time.perf_counter() - start,
    }
    run_dir.write_results(results)
    log.info("%s: finished, test metrics %s", run_dir.path, test)
    print(f"results written to {run_dir.results_path}; figures: torchrl-bv report {run_dir.path}")
    return results


TADAM = "torchrl_bv.optim.TAdam"


def _tadam_options(name: str, node: DictConfig) -> tuple[float, dict[str, Any]]:
    """``(lr, other t-Adam options)`` of an optimiser node; the trainers are built on t-Adam."""
    options = OmegaConf.to_container(node, resolve=True)
    assert isinstance(options, dict)
    target = options.pop("_target_", TADAM)
    options.pop("_partial_", None)
    if target != TADAM:
        raise ConfigError(
            f"{name}._target_: the trainers step the twin learners with {TADAM} (one stacked "
            f"optimiser for both twins); got {target!r}. Tune it with {name}.lr, {name}.k_dof, "
            f"{name}.betas, ..."
        )
    lr = options.pop("lr", 1e-4)
    try:
        from torchrl_bv.optim import TAdam

        TAdam([torch.nn.Parameter(torch.zeros(1))], lr=lr, **options)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{name}: invalid t-Adam options ({err})") from None
    return float(lr), options


def _optimizer_options(cfg: DictConfig) -> dict[str, tuple[float, dict[str, Any]]]:
    """The checked t-Adam options of the model's and (with ``method.meta``) the policy's."""
    options = {"optimizer": _tadam_options("optimizer", cfg.optimizer)}
    if cfg.method.meta:
        options["meta.optimizer"] = _tadam_options("meta.optimizer", cfg.meta.optimizer)
        if options["meta.optimizer"][1]:
            raise ConfigError(
                f"meta.optimizer: only lr is configurable for the meta-policy, got "
                f"{sorted(options['meta.optimizer'][1])}."
            )
    return options


def _build_components(
    cfg: DictConfig, splits: Any, optimizers: dict[str, tuple[float, dict[str, Any]]]
) -> dict[str, Any]:
    from torchrl_bv.meta import FixedAlphaTrainer, TwinMetaOptimizer

    model = build("model", cfg.model)
    model.fit_normalizer(splits.train)
    loss = build("loss", cfg.loss, model)
    meta_objective = build("meta_objective", cfg.meta_objective)
    lr, optimizer_kwargs = optimizers["optimizer"]
    common = {
        "lr": lr,
        "batch_size": int(cfg.train.batch_size),
        "optimizer_kwargs": optimizer_kwargs,
        "seed": int(cfg.seed),
        "drop_last": bool(cfg.train.drop_last),
    }
    try:
        if cfg.method.meta:
            trainer = TwinMetaOptimizer(
                loss,
                meta_objective,
                policy=build("meta.policy", cfg.meta.policy),
                meta_lr=optimizers["meta.optimizer"][0],
                entropy_coef=float(cfg.meta.entropy_coef),
                warmup_epochs=int(cfg.meta.warmup_epochs),
                **common,
            )
        else:
            trainer = FixedAlphaTrainer(loss, meta_objective, **common)
    except ValueError as err:
        if isinstance(err, ConfigError):
            raise
        raise ConfigError(f"trainer: {err}") from None
    return {"model": model, "loss": loss, "meta_objective": meta_objective, "trainer": trainer}


def _fit(cfg: DictConfig, run_dir: RunDirectory, splits: Any, c: dict[str, Any]) -> Any:
    from torchrl_bv.trainers import fit

    config = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(config, dict)
    for key in (*IGNORED_ON_RESUME, "train"):
        config.pop(key.split(".")[0], None)
    fit(
        c["trainer"],
        splits.train,
        splits.validation,
        epochs=int(cfg.train.epochs),
        log_dir=run_dir.logs_dir,
        exp_name=LOGGER_NAME,
        checkpoint_dir=run_dir.checkpoint_dir,
        checkpoint_every=int(cfg.train.checkpoint_every),
        resume=bool(cfg.resume),
        config=config,
        progress=bool(cfg.train.progress),
    )
    return c["model"]
