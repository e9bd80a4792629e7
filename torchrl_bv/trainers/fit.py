"""The plain epoch loop used by the recipes: logging, progress bar, checkpoints, resume."""

from __future__ import annotations

import csv
import importlib.util
import io
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from tensordict import TensorDictBase
from torchrl.record.loggers import Logger, get_logger
from torchrl.record.loggers.csv import CSVLogger
from tqdm.auto import tqdm

from torchrl_bv._checks import is_int
from torchrl_bv.files import BackgroundWriter, atomic_write_text
from torchrl_bv.names import LOG_KEYS
from torchrl_bv.trainers.checkpoint import (
    CHECKPOINT_NAME,
    get_rng_state,
    load_checkpoint,
    run_fingerprint,
    save_checkpoint,
    set_rng_state,
)
from torchrl_bv.trainers.errors import CheckpointError
from torchrl_bv.trainers.protocol import EpochTrainer, check_trainer

__all__ = ["CHECKPOINT_NAME", "missing_logger_package", "fit", "scalars_dir"]

_ENTRIES = ("fingerprint", "epoch", "trainer", "rng", "history")
_LOGGER_TYPES = ("csv", "tensorboard", "wandb")


def scalars_dir(log_dir: str | os.PathLike, exp_name: str = "train") -> Path:
    """Where :func:`fit`'s default CSV logger writes: ``log_dir/exp_name/scalars``.

    Each statistic is one file ``<name>.csv`` of lines ``epoch,value`` (torchrl's
    :class:`~torchrl.record.loggers.csv.CSVLogger` layout; no header).
    """
    return Path(log_dir) / exp_name / "scalars"


def _make_logger(logger: Logger | str | None, log_dir: str | os.PathLike, exp_name: str):
    if logger is None or isinstance(logger, Logger):
        return logger
    if logger not in _LOGGER_TYPES:
        raise ValueError(
            f"logger must be a torchrl Logger, None or one of {_LOGGER_TYPES}, got {logger!r}"
        )
    if logger == "csv":
        return CSVLogger(exp_name=exp_name, log_dir=str(log_dir))
    missing = missing_logger_package(logger)
    if missing is not None:
        raise ImportError(
            f"logger={logger!r} needs the {missing} package, which is not installed "
            f"(pip install {missing})"
        )
    return get_logger(logger, logger_name=str(log_dir), experiment_name=exp_name)


def missing_logger_package(logger: str) -> str | None:
    """The package a logger type needs when it is not installed, else ``None``.

    ``"tensorboard"`` needs ``tensorboard``, ``"wandb"`` needs ``wandb``; ``"csv"`` needs
    nothing beyond torchrl.

    Examples:
        >>> missing_logger_package("csv") is None
        True
    """
    package = {"tensorboard": "tensorboard", "wandb": "wandb"}.get(logger)
    if package is not None and importlib.util.find_spec(package) is None:
        return package
    return None


def _step(row: list[str]) -> float:
    try:
        return float(row[0]) if len(row) == 2 else math.inf
    except ValueError:
        return math.inf  # a row cut short by a kill: drop it


def _truncate_csv_logs(logger: CSVLogger, last_step: int) -> None:
    """Drops rows logged after ``last_step``: epochs the resumed checkpoint does not hold.

    ``last_step = -1`` (no checkpoint: the run starts afresh) empties the files. A row cut
    short by a kill is dropped too. Each file is rewritten atomically.
    """
    folder = Path(logger.experiment.log_dir) / "scalars"
    # rglob: a PopulationTrainer's statistics are "<member>/<name>", one folder per member
    for path in sorted(folder.rglob("*.csv")) if folder.is_dir() else ():
        with open(path, newline="") as f:
            text = f.read()
        rows = [row for row in csv.reader(io.StringIO(text)) if row and _step(row) <= last_step]
        out = io.StringIO()
        csv.writer(out, lineterminator="\n").writerows(rows)
        if out.getvalue() != text:
            atomic_write_text(path, out.getvalue())


def _check_positive(name: str, value: int) -> None:
    if not is_int(value) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")


def fit(
    trainer: EpochTrainer,
    train_data: TensorDictBase,
    val_data: TensorDictBase | None,
    *,
    epochs: int,
    logger: Logger | str | None = "csv",
    log_dir: str | os.PathLike = "logs",
    exp_name: str = "train",
    checkpoint_dir: str | os.PathLike | None = None,
    checkpoint_every: int = 1,
    resume: bool = True,
    config: Mapping[str, Any] | None = None,
    progress: bool = True,
    callbacks: Sequence[Callable[[int, dict[str, float]], None]] = (),
    extra_loggers: Sequence[Logger | str] = (),
) -> list[dict[str, float]]:
    """Trains for ``epochs`` epochs with logging, a progress bar and resumable checkpoints.

    Every epoch calls ``trainer.train_epoch(train_data, val_data)``, logs each statistic
    with ``logger.log_scalar(name, value, step=epoch)`` (names: :data:`~torchrl_bv.meta.LOG_KEYS`,
    e.g. ``alpha_mean``, ``val_meta``, ``train_nll_mean``), shows a tqdm bar with the epoch,
    the policy mean and the validation meta-objective, then calls ``callbacks``.

    With ``checkpoint_dir``, a checkpoint ``checkpoint_dir/last.pt`` is written atomically
    every ``checkpoint_every`` epochs and after the last one: the trainer's full state (both
    twins, their optimiser, meta-policy and its optimiser, batch-order RNG), the epoch, the
    global RNG states (torch, numpy, Python), the logger's position and the history. With
    ``resume=True`` an existing checkpoint is loaded (``weights_only=True``) and training
    continues from the epoch after it, so a killed run resumed with the same seed ends
    exactly like an uninterrupted one: rows a CSV logger wrote after that checkpoint are
    dropped, and without a checkpoint (killed before the first one) the CSV files are
    emptied and training starts afresh. A checkpoint of another recipe or model is refused with a
    :class:`~torchrl_bv.trainers.CheckpointError` naming what differs. If training fails
    (e.g. :class:`~torchrl_bv.trainers.TrainingError`), the last good checkpoint stays.

    Durability: a checkpoint is serialised when its epoch ends (a snapshot) and written,
    ``fsync``-ed and renamed into place by a background thread
    (:class:`~torchrl_bv.files.BackgroundWriter`) while the next epoch trains, so the disk's
    latency (an ``fsync`` beside other runs' writes) is not added to the epoch. At most one
    write is in flight: the checkpoint of epoch ``k`` is on disk before the one of a later
    epoch is started, and before ``fit`` returns or raises. A process killed at any moment
    (``kill -9`` included) leaves the previous complete checkpoint (never half of one); its
    CSV rows of later epochs are dropped on resume, which then repeats those epochs
    exactly. A write error (disk full) is raised at the next checkpoint or when ``fit``
    ends, one epoch later than the write itself, the previous checkpoint left intact.

    Args:
        trainer: an :class:`~torchrl_bv.trainers.EpochTrainer`, e.g. a
            :class:`~torchrl_bv.meta.TwinMetaOptimizer` or a
            :class:`~torchrl_bv.trainers.FixedAlphaTrainer`.
        train_data: training transitions ``[N]``.
        val_data: validation transitions (required by the twins).

    Keyword Args:
        epochs: total number of epochs of the run (including resumed ones).
        logger: a torchrl :class:`~torchrl.record.loggers.Logger`, ``"csv"`` (default:
            ``CSVLogger`` writing ``log_dir/exp_name/scalars/<name>.csv``, lines
            ``epoch,value``), ``"tensorboard"``, ``"wandb"`` or ``None``.
        log_dir: logger directory. Defaults to ``"logs"``.
        exp_name: logger experiment name. Defaults to ``"train"``.
        checkpoint_dir: where ``last.pt`` is written; ``None`` disables checkpoints.
        checkpoint_every: epochs between checkpoints. Defaults to ``1``.
        resume: continue from ``checkpoint_dir/last.pt`` when it exists.
        config: the run's configuration, hashed into the checkpoint's fingerprint (leave
            out what may change on resume, e.g. ``epochs``).
        progress: show the tqdm bar.
        callbacks: ``f(epoch, stats)`` called after each epoch, before its checkpoint
            (so the RNG state a checkpoint stores includes what the callbacks drew).
        extra_loggers: more loggers (instances, or ``"csv"``, ``"tensorboard"``,
            ``"wandb"`` made like ``logger``) that receive every scalar too, e.g.
            TensorBoard beside the CSV logs. Only ``logger`` is part of the checkpoint
            and trimmed on resume: after a resume, an extra logger may hold the repeated
            epochs twice (a new W&B run per launch).

    Returns:
        The statistics of every epoch of the run, resumed ones included.

    Examples:
        >>> import tempfile
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.meta import TwinMetaOptimizer, WeightedMeanWorst
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import IDMOLoss
        >>> def transitions(n):
        ...     obs = torch.randn(n, 2)
        ...     return TensorDict(observation=obs, action=torch.zeros(n, 1),
        ...                       next=TensorDict(observation=obs * 0.5, batch_size=[n]),
        ...                       batch_size=[n])
        >>> train, val = transitions(128), transitions(32)
        >>> model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(train)
        >>> twins = TwinMetaOptimizer(IDMOLoss(model), WeightedMeanWorst(0.5))
        >>> run = tempfile.mkdtemp()
        >>> history = fit(twins, train, val, epochs=2, log_dir=f"{run}/logs",
        ...               checkpoint_dir=f"{run}/ckpt", progress=False)
        >>> [h["epoch"] for h in history]
        [0.0, 1.0]
        >>> sorted(p.name for p in scalars_dir(f"{run}/logs").glob("alpha*.csv"))
        ['alpha_concentration.csv', 'alpha_mean.csv', 'alpha_sample.csv']
    """
    check_trainer(trainer)
    _check_positive("epochs", epochs)
    _check_positive("checkpoint_every", checkpoint_every)
    if not isinstance(resume, bool):
        raise ValueError(f"resume must be a bool, got {resume!r}")
    logger = _make_logger(logger, log_dir, exp_name)
    extra = [_make_logger(extra_logger, log_dir, exp_name) for extra_logger in extra_loggers]
    loggers = [lg for lg in (logger, *extra) if lg is not None]
    fingerprint = run_fingerprint(trainer, config)
    ckpt_path = None if checkpoint_dir is None else Path(checkpoint_dir) / CHECKPOINT_NAME
    history: list[dict[str, float]] = []
    start = 0
    if ckpt_path is not None and resume and ckpt_path.exists():
        state = load_checkpoint(ckpt_path, fingerprint=fingerprint, required=_ENTRIES)
        try:
            trainer.load_state_dict(state["trainer"])
            set_rng_state(state["rng"])
            history = [dict(h) for h in state["history"]]
            start = int(state["epoch"])
            if logger is not None and state.get("logger") is not None:
                logger.load_state_dict(state["logger"])
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as err:
            reason = " ".join(str(err).split())[:200] or type(err).__name__
            raise CheckpointError(
                f"{ckpt_path}: damaged checkpoint, its state does not fit this run "
                f"({type(err).__name__}: {reason}); delete it to restart from epoch 0"
            ) from None
        if start != len(history):  # one history entry per finished epoch
            raise CheckpointError(
                f"{ckpt_path}: damaged checkpoint, epoch {start} with {len(history)} epochs "
                "of history; delete it to restart from epoch 0"
            )
    if isinstance(logger, CSVLogger):
        _truncate_csv_logs(logger, start - 1)

    writer = BackgroundWriter()

    def checkpoint(finished: int) -> None:
        save_checkpoint(
            ckpt_path,
            {
                "fingerprint": fingerprint,
                "epoch": finished,
                "trainer": trainer.state_dict(),
                "rng": get_rng_state(),
                "logger": None if logger is None else logger.state_dict(),
                "history": history,
            },
            writer=writer,
        )

    # The progress bar shows the hyperparameters (the meta-policy's, or the loss's own).
    names = list(trainer.hyperparameter_names)
    bar = tqdm(
        range(start, epochs), initial=start, total=epochs, disable=not progress, desc="epoch"
    )
    # Checkpoints are written (and fsync-ed) by the writer's thread while the next epoch
    # trains; leaving the block waits for the last one, also when training fails.
    with writer:
        for epoch in bar:
            stats = trainer.train_epoch(train_data, val_data)
            history.append(stats)
            for each in loggers:
                for key, value in stats.items():
                    if key != LOG_KEYS.epoch:
                        each.log_scalar(key, value, step=epoch)
                if each is not logger:
                    each.flush()  # TensorBoard's writer would otherwise flush every 2 minutes
            postfix = {f"{n}_bar": stats.get(LOG_KEYS.mean(n), math.nan) for n in names}
            postfix[LOG_KEYS.val_meta] = stats.get(LOG_KEYS.val_meta, math.nan)
            bar.set_postfix({k: f"{v:.4g}" for k, v in postfix.items()}, refresh=False)
            for callback in callbacks:
                callback(epoch, stats)
            finished = epoch + 1
            if ckpt_path is not None and (finished % checkpoint_every == 0 or finished == epochs):
                checkpoint(finished)
    bar.close()
    return history
