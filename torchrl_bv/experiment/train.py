"""The ``torchrl-bv train`` task: one run, from the composed configuration to ``results.json``.

Order of work (so that nothing half-done looks finished):

0. the run directory's lock is taken for the whole run (a second process is refused);
   temporary files of a killed earlier holder are removed;
1. checks of the configuration (``device``, ``logger`` included) and of the run directory
   (finished? resumable? extended to a larger ``train.epochs``?);
2. the dataset: loaded from the cache or ``dataset.path``, collected first when absent;
3. the episode split and the check that the open-loop horizon fits the validation split;
4. the components, each built from its ``_target_`` node;
5. ``config.yaml`` (the resolved configuration) is written: the run has started; an
   extension of a finished run records itself there (``continued``) and removes the old
   ``results.json``, so the run is unfinished until it ends;
6. training with :func:`torchrl_bv.trainers.fit` (CSV logs, checkpoints, resume), on
   ``device``, with the ``logger=tensorboard|wandb`` copy of the scalars;
7. evaluation of the final model on the test split, written last as ``results.json``
   (with ``test_shift``, ``descriptions`` and ``final_hyperparameters``), with the verdict
   of :func:`~torchrl_bv.experiment.divergence.check_divergence`; a diverged run is logged
   as such and raises :class:`~torchrl_bv.experiment.errors.RunDivergedError` (exit status
   3) after ``results.json`` is written, or only logs it in a sweep.

A failure in steps 1-4 of a fresh run removes the run directory Hydra created, so a
broken command leaves nothing behind.
"""

from __future__ import annotations

import inspect
import logging
import math
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_bv._checks import is_real
from torchrl_bv.experiment.build import build, check_horizon, check_splits, validate_config
from torchrl_bv.experiment.device import resolve_device
from torchrl_bv.experiment.divergence import check_divergence, report_divergence
from torchrl_bv.experiment.errors import ConfigError, RunDirectoryError
from torchrl_bv.experiment.rundir import (
    HYDRA_RECORD,
    LOCK_FILE,
    TEST_META_OBJECTIVE,
    RunDirectory,
)
from torchrl_bv.files import atomic_write_text
from torchrl_bv.optim import TAdam

__all__ = ["train_task", "IGNORED_ON_RESUME"]

log = logging.getLogger(__name__)

LOGGER_NAME = "train"  # CSV scalars in <run>/logs/train/scalars/<name>.csv

# Keys that may differ between a run and its resumption (where it runs and what else it
# logs to; the CSV logs are always written). A config.yaml written before ``device`` and
# ``logger`` existed resumes too.
IGNORED_ON_RESUME = ("resume", "threads", "train.progress", "device", "logger")

# config.yaml: the record of a run's extensions (``train RUN_DIR train.epochs=N``), a list
# of ``{from_epochs, to_epochs}`` (train.epochs before and after); copied to results.json.
CONTINUED_KEY = "continued"
EXTENDABLE = "train.epochs"  # the one key a resumed run may change (upwards only)
LOGGERS = ("csv", "tensorboard", "wandb")


def _output_dir() -> Path:
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir)


def _only_hydra_files(path: Path) -> bool:
    return all(p.name in (HYDRA_RECORD, LOCK_FILE) or p.suffix == ".log" for p in path.iterdir())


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


def _check_same_config(run_dir: RunDirectory, cfg: DictConfig) -> int | None:
    """Refuses a resumption with another configuration; returns the saved epochs of an extension.

    Only ``train.epochs`` may change, and only upwards (the run is then continued to the
    new number of epochs); the return value is the saved ``train.epochs`` in that case,
    else ``None``.
    """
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
    extended_from = None
    for key in sorted(set(a) | set(b)):
        if key in IGNORED_ON_RESUME or key == CONTINUED_KEY:
            continue
        if key == EXTENDABLE and a.get(key) != b.get(key):
            before, after = a.get(key), b.get(key)
            if isinstance(before, int) and isinstance(after, int) and after > before:
                extended_from = before
                continue
            raise RunDirectoryError(
                f"{run_dir.path}: cannot resume, {key} was {before!r} and is now {after!r}; "
                "a run can be extended (a larger train.epochs), not shortened."
            )
        if _lowered(key, a.get(key), b.get(key)):
            continue  # check_horizon lowers it again; check_lowered compares then
        if a.get(key) != b.get(key):
            raise RunDirectoryError(
                f"{run_dir.path}: cannot resume, {key} was {a.get(key)!r} and is now "
                f"{b.get(key)!r}; use the original overrides or another run directory."
            )
    return extended_from


def _lowerable(key: str) -> bool:
    """Whether ``key`` is a ``num_sequences`` that :func:`check_horizon` may lower."""
    parts = key.split(".")
    return parts[-1] == "num_sequences" and (
        parts[:-1] == ["meta_objective"] or (len(parts) == 3 and parts[0] == "val_objectives")
    )


def _lowered(key: str, saved: Any, now: Any) -> bool:
    return _lowerable(key) and isinstance(saved, int) and isinstance(now, int) and saved < now


def check_lowered(run_dir: RunDirectory, cfg: DictConfig) -> None:
    """After :func:`check_horizon`: a resumed run's ``num_sequences`` are the ones it saved.

    The saved configuration records the values :func:`check_horizon` lowered to the
    split's windows, so :func:`_check_same_config` lets a larger value asked again pass
    (the same command reruns the run) and this compares once the split is known.
    """
    if not run_dir.config_path.is_file():
        return
    saved = OmegaConf.to_container(run_dir.read_config(), resolve=True)
    now = OmegaConf.to_container(cfg, resolve=True)
    nodes = [("meta_objective", saved.get("meta_objective"), now.get("meta_objective"))]
    for name, node in (now.get("val_objectives") or {}).items():
        nodes.append(
            (f"val_objectives.{name}", (saved.get("val_objectives") or {}).get(name), node)
        )
    for where, before, after in nodes:
        before, after = (before or {}).get("num_sequences"), (after or {}).get("num_sequences")
        if before != after:
            raise RunDirectoryError(
                f"{run_dir.path}: cannot resume, {where}.num_sequences was {before!r} and is "
                f"now {after!r} (for this split's windows); use the original overrides or "
                "another run directory."
            )


class _RunState(NamedTuple):
    """What :func:`_check_run_dir` found: skip a finished run, or extend it from N epochs."""

    finished: bool
    extended_from: int | None = None


def _check_run_dir(run_dir: RunDirectory, cfg: DictConfig) -> _RunState:
    """Whether the run is finished (and ``resume`` asks to skip it) or is being extended."""
    if run_dir.is_finished():
        if cfg.resume:
            extended_from = None
            if run_dir.config_path.is_file():
                extended_from = _check_same_config(run_dir, cfg)
            return _RunState(finished=extended_from is None, extended_from=extended_from)
        raise RunDirectoryError(
            f"{run_dir.path}: holds a finished run (results.json); pick another directory "
            "(hydra.run.dir=...), delete it, or extend it with `torchrl-bv train RUN_DIR "
            "train.epochs=N`."
        )
    if run_dir.has_started():
        if not cfg.resume:
            raise RunDirectoryError(
                f"{run_dir.path}: holds an unfinished run; continue it with resume=true "
                "(or pick another directory with hydra.run.dir=...)."
            )
        if run_dir.config_path.is_file():
            return _RunState(finished=False, extended_from=_check_same_config(run_dir, cfg))
    return _RunState(finished=False)


def _check_logger(cfg: DictConfig) -> None:
    from torchrl_bv.trainers.fit import missing_logger_package

    if cfg.logger not in LOGGERS:
        raise ConfigError(f"logger: expected one of {', '.join(LOGGERS)}, got {cfg.logger!r}.")
    missing = missing_logger_package(str(cfg.logger))
    if missing is not None:
        raise ConfigError(
            f"logger: {cfg.logger} needs the {missing} package, which is not installed "
            f"(pip install {missing}), or use logger=csv (the CSV logs are always written)."
        )


def _extra_loggers(cfg: DictConfig, run_dir: RunDirectory) -> list[Any]:
    """The logger of ``logger=tensorboard|wandb``, beside the CSV logs (none for ``csv``)."""
    if cfg.logger == "tensorboard":  # event files in logs/train/, beside scalars/
        from torchrl.record.loggers.tensorboard import TensorboardLogger

        return [TensorboardLogger(exp_name=LOGGER_NAME, log_dir=str(run_dir.logs_dir))]
    if cfg.logger == "wandb":  # one W&B run per launch, named after the run directory
        from torchrl.record.loggers.wandb import WandbLogger

        return [
            WandbLogger(
                exp_name=run_dir.path.name,
                save_dir=str(run_dir.logs_dir),
                project="torchrl_bv",
                config=OmegaConf.to_container(cfg, resolve=True),
            )
        ]
    return []


def _record_extension(run_dir: RunDirectory, cfg: DictConfig, extended_from: int) -> list:
    """Writes the extension into ``config.yaml`` and makes the run unfinished again.

    ``results.json`` is removed first, so that a kill in between leaves an unfinished run
    (which the same command continues), never a finished-looking one with more epochs asked.
    """
    saved = OmegaConf.to_container(run_dir.read_config(), resolve=True)
    assert isinstance(saved, dict)
    record = list(saved.get(CONTINUED_KEY) or [])
    record.append({"from_epochs": extended_from, "to_epochs": int(cfg.train.epochs)})
    run_dir.results_path.unlink(missing_ok=True)
    config = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(config, dict)
    config[CONTINUED_KEY] = record
    run_dir.write_config(config)
    log.info(
        "%s: extending the run from train.epochs=%d to %d, from its last checkpoint",
        run_dir.path,
        extended_from,
        int(cfg.train.epochs),
    )
    return record


def _split(cfg: DictConfig, dataset: Any) -> Any:
    from torchrl_bv.data import split_by_episode, split_random

    fractions = list(cfg.split.fractions)
    if cfg.split.by == "episode":
        return split_by_episode(dataset.data, fractions=fractions, seed=int(cfg.split.seed))
    return split_random(dataset.data, fractions=fractions, seed=int(cfg.split.seed))


def train_task(
    cfg: DictConfig, *, callbacks: Sequence[Callable[[int, dict[str, float]], None]] = ()
) -> dict[str, Any]:
    """Runs one training run; returns the content of ``results.json``.

    ``threads`` sets torch's intra-op threads for the run only (restored afterwards, so
    calling it in-process leaves the caller's setting alone). ``callbacks`` are passed to
    :func:`torchrl_bv.trainers.fit` (``f(epoch, stats)`` after every epoch), e.g. the
    pruning of ``torchrl-bv tune``.
    """
    threads = torch.get_num_threads()
    try:
        if cfg.threads > 0:
            torch.set_num_threads(int(cfg.threads))
        run_dir = RunDirectory(_output_dir())
        # Held for the whole run; refused (before anything is touched or cleaned up) while
        # another process trains here.
        with run_dir.lock():
            return _train_locked(cfg, run_dir, callbacks)
    finally:
        torch.set_num_threads(threads)


def _write_hydra_record(cfg: DictConfig, run_dir: RunDirectory) -> None:
    """Hydra's ``.hydra/`` record (config, hydra and overrides YAML), under the run's lock.

    ``train.yaml`` sets ``hydra.output_subdir: null`` so that Hydra does not write it
    before the task starts: a second process refused by the lock would otherwise have
    replaced the running one's record with its own overrides.
    """
    from hydra.core.hydra_config import HydraConfig

    hydra_cfg = HydraConfig.get()
    record = run_dir.path / HYDRA_RECORD
    # overrides.yaml first: it is what `torchrl-bv train RUN_DIR` reads back
    atomic_write_text(record / "overrides.yaml", OmegaConf.to_yaml(hydra_cfg.overrides.task))
    atomic_write_text(record / "config.yaml", OmegaConf.to_yaml(cfg))
    atomic_write_text(record / "hydra.yaml", OmegaConf.to_yaml({"hydra": hydra_cfg}))


def _train_locked(
    cfg: DictConfig, run_dir: RunDirectory, callbacks: Sequence[Callable]
) -> dict[str, Any]:
    if cfg.get("population"):  # several fixed-coefficient runs in one stacked pass
        from torchrl_bv.experiment.population import train_population

        return train_population(cfg, run_dir, callbacks)
    fresh = not run_dir.has_started() and not run_dir.is_finished()
    for leftover in run_dir.remove_leftovers():
        log.info("removed %s, left by an interrupted write", leftover)
    try:
        validate_config(cfg)
        device = resolve_device(cfg.device)
        _check_logger(cfg)
        state = _check_run_dir(run_dir, cfg)
        if state.finished:
            log.info("%s: already finished, skipped", run_dir.path)
            results = run_dir.read_results()
            report_divergence(run_dir, results)
            return results
        _write_hydra_record(cfg, run_dir)  # the checks passed: this command is the run's
        optimizers = _optimizer_options(cfg)  # before a possibly long collection
        from torchrl_bv.experiment.dataset import prepare_dataset

        dataset = prepare_dataset(cfg, progress=bool(cfg.train.progress))
        splits = _split(cfg, dataset)
        check_splits(cfg, splits)
        check_horizon(cfg, splits.validation)
        check_lowered(run_dir, cfg)
        torch.manual_seed(int(cfg.seed))
        components = _build_components(cfg, splits, optimizers, device)
        splits = _to_device(splits, device)
    except BaseException:
        if fresh and run_dir.path.is_dir() and _only_hydra_files(run_dir.path):
            shutil.rmtree(run_dir.path, ignore_errors=True)
            _remove_empty_parents(run_dir.path)
        raise
    if state.extended_from is not None:
        _record_extension(run_dir, cfg, state.extended_from)
    elif not run_dir.config_path.is_file():
        run_dir.write_config(cfg)
    start = time.perf_counter()
    model, history = _fit(cfg, run_dir, splits, components, callbacks)
    from torchrl_bv.experiment.split_metrics import evaluate_test_split

    test = evaluate_test_split(
        model,
        splits.test,
        horizons=list(cfg.eval.horizons),
        num_sequences=int(cfg.eval.num_sequences),
        seed=int(cfg.seed),
        objectives={
            TEST_META_OBJECTIVE: components["meta_objective"],
            **{
                f"{TEST_META_OBJECTIVE}_{name}": objective
                for name, objective in components["val_objectives"].items()
            },
        },
    )
    divergence = check_divergence(model, splits.validation, history, test)
    results = results_record(
        cfg,
        splits,
        dataset,
        device,
        test,
        divergence,
        train_seconds=time.perf_counter() - start,
        final_hyperparameters=final_hyperparameters(components["trainer"]),
        test_shift=_test_shifts(test, components),
    )
    continued = run_dir.read_config().get(CONTINUED_KEY)
    if continued:
        results[CONTINUED_KEY] = OmegaConf.to_container(continued)
    results["descriptions"] = describe_results(results, components)
    run_dir.write_results(results)
    if divergence["diverged"]:
        log.warning(
            "%s: training diverged (%s); test metrics %s", run_dir.path, divergence["reason"], test
        )
        print(
            f"results written to {run_dir.results_path} (a diverged run: torchrl-bv report "
            "lists it under 'Diverged runs', outside its tables and figures)"
        )
    else:
        log.info("%s: finished, test metrics %s", run_dir.path, test)
        print(
            f"results written to {run_dir.results_path}; figures: torchrl-bv report {run_dir.path}"
        )
    report_divergence(run_dir, results)
    return results


def _plain(value: Any) -> Any:
    """A float for a one-element tensor, a list of floats for a vector."""
    t = torch.as_tensor(value).detach().cpu().double()
    return float(t) if t.numel() == 1 else t.reshape(-1).tolist()


def final_hyperparameters(trainer: Any) -> dict[str, Any]:
    """The hyperparameters the model ends with, as ``results.json`` stores them.

    A meta-optimised run: the meta-policy's mean ``E[pi]`` of every hyperparameter at the
    end of training (after its last step), e.g. the final alpha-bar ``{"alpha": 0.47}``; a
    fixed-coefficient run: the loss's coefficients (Mean and Worst their implied
    ``alpha``/``beta``), e.g. ``{"alpha": 0.3, "beta": 0.0001}``.

    Examples:
        >>> from torchrl_bv.meta import FixedAlphaTrainer
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import SPMOLoss
        >>> loss = SPMOLoss(GaussianWorldModel(2, 1, hidden_sizes=(4,)), alpha=0.25, beta=0.5)
        >>> final_hyperparameters(FixedAlphaTrainer(loss))
        {'alpha': 0.25, 'beta': 0.5}
    """
    policy = getattr(trainer, "policy", None)
    if policy is not None:
        with torch.no_grad():
            mean = policy.mean()
        return {name: _plain(v) for name, v in zip(policy.names, mean.unbind(-1))}
    loss = trainer.loss_module
    values = {**getattr(loss, "fixed_coefficients", {}), **loss.coefficient_values()}
    return {name: _plain(v) for name, v in values.items()}


def _objective_of(key: str, components: dict[str, Any]) -> Any:
    if key == TEST_META_OBJECTIVE:
        return components["meta_objective"]
    return components["val_objectives"].get(key[len(TEST_META_OBJECTIVE) + 1 :])


def results_record(
    cfg: DictConfig,
    splits: Any,
    dataset: Any,
    device: Any,
    test: dict[str, float | None],
    divergence: dict[str, Any],
    *,
    train_seconds: float,
    final_hyperparameters: dict[str, Any],
    test_shift: dict[str, str],
) -> dict[str, Any]:
    """The entries of a run's ``results.json`` (a single run's, or a population member's)."""
    return {
        "test": {k: v if v is None or math.isfinite(v) else None for k, v in test.items()},
        "divergence": divergence,
        "env": cfg.env,
        "method": cfg.method.label,
        "seed": int(cfg.seed),
        "epochs": int(cfg.train.epochs),
        "split_sizes": {k: len(getattr(splits, k)) for k in ("train", "validation", "test")},
        "dataset": str(dataset.path),
        "train_seconds": train_seconds,
        "device": str(device),
        "final_hyperparameters": final_hyperparameters,
        "test_shift": test_shift,
    }


def _test_shifts(test: dict[str, Any], components: dict[str, Any]) -> dict[str, str | None]:
    """Per ``test`` entry: ``"none"`` (raw NLL) or ``"utopia"`` (utopia-shifted NLL).

    ``None`` for an objective of another package that does not say (no ``shift``).
    """
    shifts: dict[str, str | None] = {}
    for key in test:
        if key == TEST_META_OBJECTIVE or key.startswith(f"{TEST_META_OBJECTIVE}_"):
            shift = getattr(_objective_of(key, components), "shift", None)
            shifts[key] = None if shift is None else str(shift)
        else:
            shifts[key] = "none"
    return shifts


_SHIFT_TEXT = {
    "none": "raw NLL (no shift)",
    "utopia": "utopia-shifted NLL (each agent's NLL minus its utopia point, the smallest "
    "NLL of that agent in the scored data), as the meta-objectives use it by default",
    None: "shift not stated by the objective",
}


def describe_results(results: dict[str, Any], components: dict[str, Any]) -> dict[str, str]:
    """``results.json``'s ``descriptions``: dotted key -> what the entry is (units, shift)."""
    test = results["test"]
    shifts = results["test_shift"]
    out = {}
    for key in test:
        shift = _SHIFT_TEXT[shifts.get(key)]
        if key == "nll_mean":
            text = "mean per-sample NLL of the test split, nats (per agent, then averaged)"
        elif key == "nll_worst":
            text = "largest per-sample NLL of the test split, nats (per agent, then averaged)"
        elif key.startswith("open_loop_nll_h"):
            h = key[len("open_loop_nll_h") :]
            text = (
                f"mean NLL of the prediction {h} step(s) ahead on test windows of {h} "
                "transition(s), nats (eval.horizons)"
            )
        else:
            objective = _objective_of(key, components)
            where = (
                "the run's meta-objective"
                if key == TEST_META_OBJECTIVE
                else f"val_objectives.{key[len(TEST_META_OBJECTIVE) + 1 :]}"
            )
            text = f"{where}, {objective!r}, on the test split"
        out[f"test.{key}"] = f"{text}; {shift}; null: not computable or not finite"
    out["test_shift"] = "per test entry: none (raw NLL) or utopia (utopia-shifted NLL)"
    out["final_hyperparameters"] = (
        "meta-optimised run: the meta-policy's mean E[pi] of every hyperparameter at the end "
        "of training (alpha: the final alpha-bar); fixed run: the loss's coefficients"
    )
    out["epochs"] = "train.epochs, the epochs trained (extensions included)"
    out["divergence"] = "the divergence verdict (torchrl_bv.experiment.divergence)"
    out["device"] = "where the run trained (the device key)"
    if CONTINUED_KEY in results:
        out[CONTINUED_KEY] = (
            "the run's extensions: train.epochs before (from_epochs) and after (to_epochs)"
        )
    return out


TADAM = "torchrl_bv.optim.TAdam"


class OptimizerOptions(NamedTuple):
    """An optimiser node of the recipe, checked: ``(class, lr, other keyword arguments)``."""

    optimizer_class: type[torch.optim.Optimizer]
    lr: float
    kwargs: dict[str, Any]


def _optimizer_class(name: str, target: Any, stacked: bool) -> type[torch.optim.Optimizer]:
    from hydra.utils import get_class

    from torchrl_bv.optim.stacked import ELEMENTWISE, check_optimizer_class, public_name

    hydra_log = logging.getLogger("hydra.utils")
    disabled, hydra_log.disabled = hydra_log.disabled, True  # it logs the error over lines
    try:
        cls = get_class(str(target))
    except Exception:  # Hydra raises ImportError/ValueError/... for a bad path
        raise ConfigError(
            f"{name}._target_: cannot import {target!r}; expected the dotted path of a "
            "torch.optim.Optimizer class, e.g. torch.optim.Adam."
        ) from None
    finally:
        hydra_log.disabled = disabled
    if not issubclass(cls, torch.optim.Optimizer):
        raise ConfigError(
            f"{name}._target_: expected a torch.optim.Optimizer class, got {target!r}."
        )
    if stacked and cls not in ELEMENTWISE:
        accepted = ", ".join(public_name(c) for c in ELEMENTWISE)
        raise ConfigError(
            f"{name}._target_: the twins of a meta-optimised method are stepped as one stacked "
            f"learner and need an element-wise optimiser ({accepted}), got {target!r}."
        )
    try:
        check_optimizer_class(cls, stacked=False)
    except ValueError as err:
        raise ConfigError(f"{name}._target_={target}: {err}.") from None
    return cls


def _unknown_options(cls: type, options: dict[str, Any]) -> list[str]:
    parameters = inspect.signature(cls.__init__).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        return []
    return sorted(set(options) - set(parameters) | ({"params"} & set(options)))


def _is_finite_number(x: Any) -> bool:
    return is_real(x) and math.isfinite(x)


def _optimizer_node(name: str, node: DictConfig, stacked: bool) -> OptimizerOptions:
    """The optimiser class of ``node._target_`` and its options (``lr`` apart), checked."""
    from torchrl_bv.optim.stacked import make_optimizer

    options = OmegaConf.to_container(node, resolve=True)
    assert isinstance(options, dict)
    target = options.pop("_target_", TADAM)
    options.pop("_partial_", None)
    cls = _optimizer_class(name, target, stacked)
    unknown = _unknown_options(cls, options)
    if unknown:
        drop = " ".join(f"~{name}.{k}" for k in unknown)
        raise ConfigError(
            f"{name}.{unknown[0]}: {target} has no option {unknown[0]!r} (remove "
            f"{'it' if len(unknown) == 1 else 'them'} with {drop})."
        )
    lr = options.pop("lr", 1e-4)
    if not _is_finite_number(lr):
        raise ConfigError(f"{name}.lr: expected a finite number >= 0, got {lr!r}.")
    try:
        make_optimizer(
            cls, [torch.nn.Parameter(torch.zeros(2, 1))], lr=lr, kwargs=options, stacked=stacked
        )
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{name}: invalid options of {target} ({err})") from None
    return OptimizerOptions(cls, float(lr), options)


def _optimizer_options(cfg: DictConfig) -> dict[str, OptimizerOptions]:
    """The checked options of the model's optimiser and (``method.meta``) the policy's.

    The model's optimiser is any ``torch.optim.Optimizer`` (an element-wise one for the
    twins of ``method.meta``); the meta-policy is always stepped by t-Adam, only its ``lr``
    is configurable.
    """
    options = {"optimizer": _optimizer_node("optimizer", cfg.optimizer, bool(cfg.method.meta))}
    if cfg.method.meta:
        meta = _optimizer_node("meta.optimizer", cfg.meta.optimizer, stacked=False)
        if meta.optimizer_class is not TAdam or meta.kwargs:
            raise ConfigError(
                f"meta.optimizer: the meta-policy is stepped by {TADAM} and only "
                f"meta.optimizer.lr is configurable, got _target_="
                f"{cfg.meta.optimizer.get('_target_', TADAM)} and {sorted(meta.kwargs)}."
            )
        options["meta.optimizer"] = meta
    return options


def _to_device(splits: Any, device: torch.device) -> Any:
    """The splits on ``device`` (unchanged on the CPU, where the data already is)."""
    if device == torch.device("cpu"):
        return splits
    return type(splits)(*(part.to(device) for part in splits))


def _build_components(
    cfg: DictConfig,
    splits: Any,
    optimizers: dict[str, OptimizerOptions],
    device: torch.device | None = None,
    population: dict[str, list[float]] | None = None,
) -> dict[str, Any]:
    """Model, loss, objectives and trainer of the run, with everything on ``device``.

    The model is initialised and its normalisers fitted on the CPU (the same values on
    every device), then moved; the loss's coefficient buffers, the twins and the model's
    optimiser follow it. The meta-policy, its t-Adam state and the batch-order generator
    stay on the CPU (one small network evaluated once per meta round; its draws are moved
    to the twins' device). With ``population`` (coefficient -> values), the trainer is a
    :class:`~torchrl_bv.trainers.PopulationTrainer` of those members.
    """
    moved = device is not None and device != torch.device("cpu")
    from torchrl_bv.meta import BetaMetaPolicy, TwinMetaOptimizer
    from torchrl_bv.trainers import FixedAlphaTrainer

    model = build("model", cfg.model)
    try:
        model.fit_normalizer(splits.train)
    except ValueError as err:  # a layout other than the model's (e.g. dataset.env_kwargs)
        sizes = ", ".join(
            f"{key}: {splits.train.get(key).shape[-1]}"
            for key in splits.train.keys(include_nested=True, leaves_only=True)
            if (key if isinstance(key, str) else key[-1]) == "observation" and key[0] != "next"
        )
        raise ConfigError(
            f"model: does not fit the dataset ({err.args[0].rstrip('.')}); the dataset's "
            f"observation sizes are {sizes}: set the model's observation_dim to them."
        ) from None
    if moved:
        model.to(device)
    loss = build("loss", cfg.loss, model)
    if moved:
        loss.to(device)  # its coefficient buffers (alpha, beta, ...)
    meta_objective = build("meta_objective", cfg.meta_objective)
    tracked = cfg.get("val_objectives") or {}
    if not hasattr(tracked, "items"):
        raise ConfigError(
            f"val_objectives: expected a mapping name -> meta-objective node, got {tracked!r}."
        )
    val_objectives = {
        str(name): build(f"val_objectives.{name}", node) for name, node in tracked.items()
    }
    model_optimizer = optimizers["optimizer"]
    common = {
        "lr": model_optimizer.lr,
        "batch_size": int(cfg.train.batch_size),
        "optimizer_class": model_optimizer.optimizer_class,
        "optimizer_kwargs": model_optimizer.kwargs,
        "seed": int(cfg.seed),
        "drop_last": bool(cfg.train.drop_last),
        "compile": bool(cfg.train.get("compile", False)),
        "val_objectives": val_objectives,
    }
    try:
        if cfg.method.meta:
            per_agent = bool(cfg.meta.per_agent)
            # The loss's default hyperparameters (BetaMetaPolicy.for_loss), unless
            # meta.policy.ranges names them; per agent: one per agent, each from its own
            # network.
            policy_node = OmegaConf.to_container(cfg.meta.policy)
            if per_agent or policy_node.get("ranges") is None:
                ranges = BetaMetaPolicy.default_ranges(loss, per_agent=per_agent)
                policy_node["ranges"] = {n: list(r) for n, r in ranges.items()}
            if per_agent:
                policy_node.setdefault("independent", True)
            trainer = TwinMetaOptimizer(
                loss,
                meta_objective,
                policy=build("meta.policy", policy_node),
                meta_lr=optimizers["meta.optimizer"].lr,
                entropy_coef=float(cfg.meta.entropy_coef),
                warmup_epochs=int(cfg.meta.warmup_epochs),
                num_samples=int(cfg.meta.num_samples),
                meta_every=None if cfg.meta.meta_every is None else int(cfg.meta.meta_every),
                per_agent=per_agent,
                **common,
            )
        elif population:
            from torchrl_bv.trainers import PopulationTrainer

            trainer = PopulationTrainer(loss, population, meta_objective, **common)
        else:
            trainer = FixedAlphaTrainer(loss, meta_objective, **common)
    except ValueError as err:
        if isinstance(err, ConfigError):
            raise
        raise ConfigError(f"trainer: {err}") from None
    return {
        "model": model,
        "loss": loss,
        "meta_objective": meta_objective,
        "val_objectives": val_objectives,
        "trainer": trainer,
    }


def _fit(
    cfg: DictConfig,
    run_dir: RunDirectory,
    splits: Any,
    c: dict[str, Any],
    callbacks: Sequence[Callable] = (),
) -> tuple[Any, list[dict[str, float]]]:
    from torchrl_bv.trainers import fit

    config = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(config, dict)
    for key in (*IGNORED_ON_RESUME, "train"):
        config.pop(key.split(".")[0], None)
    history = fit(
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
        callbacks=callbacks,
        extra_loggers=_extra_loggers(cfg, run_dir),
    )
    return c["model"], history
