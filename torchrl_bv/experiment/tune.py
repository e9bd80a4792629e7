"""``torchrl-bv tune``: an Optuna search over a fixed loss coefficient, the baseline to the twins.

What a user would otherwise run instead of meta-optimising alpha: Optuna's TPE sampler over
one coefficient (``loss.alpha`` in [0, 1] by default), each trial a full ``torchrl-bv train``
run with that value fixed, scored by its validation meta-objective (the mean of ``val_meta``
over its final ``last_epochs`` epochs, lower is better), with Optuna's median pruner
stopping trials whose ``val_meta`` falls behind the median of earlier trials at the same
epoch.

The study lives in ``DIR/optuna.db`` (SQLite), every trial in ``DIR/trial_<n>``, and
``DIR/tune.json`` (rewritten atomically after every trial) lists the trials, their value,
state, epochs trained and seconds, the best trial and the total cost in model-epochs.
Running the same command again continues: finished trials are kept, a trial killed while
it trained is resumed from its last checkpoint with the value it was given, and new
trials are asked for until ``trials`` are finished. Every new trial is drawn by a TPE
sampler seeded from ``sampler_seed`` and the trial's number (:func:`trial_sampler_seed`),
so a continued or resumed study draws exactly the values an uninterrupted one would.

Optuna is an optional dependency: ``pip install "torchrl_bv[optuna]"``.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchrl_bv._checks import check_int
from torchrl_bv.experiment.errors import ConfigError
from torchrl_bv.files import atomic_write_text
from torchrl_bv.names import LOG_KEYS

__all__ = ["TrialPruned", "TuneSettings", "run_train_trial", "trial_sampler_seed", "tune"]

log = logging.getLogger(__name__)

STUDY_NAME = "torchrl-bv"
STORAGE_FILE = "optuna.db"
SUMMARY_FILE = "tune.json"
VAL_META = LOG_KEYS.val_meta  # the logged statistic that scores a trial


class TrialPruned(BaseException):  # noqa: N818 (Optuna's name for the same event)
    """Raised in a trial's epoch callback when the median pruner stops it.

    A ``BaseException`` so that it passes Hydra's ``run_job`` (which catches ``Exception``)
    and the training loop's error handling unchanged, as ``KeyboardInterrupt`` does.
    """

    def __init__(self, epoch: int) -> None:
        super().__init__(f"pruned after epoch {epoch}")
        self.epoch = epoch


@dataclass(frozen=True)
class TuneSettings:
    """Options of :func:`tune` (the ``--`` flags of ``torchrl-bv tune``).

    Attributes:
        trials: finished trials (complete, pruned or failed) to reach.
        param: the config key searched, e.g. ``loss.alpha``.
        low: lower end of the search interval.
        high: upper end of the search interval.
        sampler_seed: seed of the TPE sampler; trial ``n`` is drawn with
            ``TPESampler(seed=trial_sampler_seed(sampler_seed, n))``.
        startup_trials: trials run to the end before the pruner may stop one
            (``MedianPruner(n_startup_trials=...)``).
        warmup_epochs: epochs of every trial before it may be pruned
            (``MedianPruner(n_warmup_steps=...)``).
        last_epochs: final epochs whose ``val_meta`` is averaged into a trial's value.
    """

    trials: int = 11
    param: str = "loss.alpha"
    low: float = 0.0
    high: float = 1.0
    sampler_seed: int = 0
    startup_trials: int = 5
    warmup_epochs: int = 10
    last_epochs: int = 5

    def __post_init__(self) -> None:
        for name, low in (
            ("trials", 1),
            ("last_epochs", 1),
            ("startup_trials", 0),
            ("warmup_epochs", 0),
            ("sampler_seed", 0),
        ):
            try:
                check_int(f"--{name.replace('_', '-')}", getattr(self, name), low=low)
            except ValueError as err:
                raise ConfigError(f"{err}.") from None
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ConfigError(
                "--low/--high: expected finite numbers with low < high, got "
                f"{self.low}, {self.high}."
            )
        if not self.param or "=" in self.param:
            raise ConfigError(
                f"--param: expected a config key such as loss.alpha, got {self.param!r}."
            )


# run_trial(overrides, run_dir, epoch_callback) trains one run (raising TrialPruned from the
# callback when pruned) and returns the run's per-epoch val_meta, {epoch: value}.
TrialRunner = Callable[
    [Sequence[str], Path, Callable[[int, dict[str, float]], None]], dict[int, float]
]


TPE_STARTUP_TRIALS = 10  # TPESampler's default n_startup_trials: random draws before TPE


def trial_sampler_seed(seed: int, number: int) -> int:
    """The seed of the sampler that draws trial ``number`` of a study seeded with ``seed``.

    Independent streams per trial (numpy's ``SeedSequence`` with the trial number as its
    spawn key), so that trial ``n`` of seed ``s`` is not trial ``n - 1`` of seed ``s + 1``.

    Examples:
        >>> trial_sampler_seed(0, 0) == trial_sampler_seed(0, 0)
        True
        >>> len({trial_sampler_seed(s, n) for s in range(3) for n in range(3)})
        9
    """
    import numpy as np

    return int(np.random.SeedSequence(seed, spawn_key=(number,)).generate_state(1)[0])


def _sampler(optuna: Any, seed: int, number: int) -> Any:
    return optuna.samplers.TPESampler(
        seed=trial_sampler_seed(seed, number), n_startup_trials=TPE_STARTUP_TRIALS
    )


def run_train_trial(
    overrides: Sequence[str], run_dir: Path, callback: Callable[[int, dict[str, float]], None]
) -> dict[int, float]:
    """One trial as a ``torchrl-bv train`` run in this process: the CLI's :data:`TrialRunner`.

    The run lives in ``run_dir`` (continued with ``resume=true`` when a killed earlier
    process left it unfinished), ``callback`` is called after every epoch (it raises
    :class:`TrialPruned` to stop the trial), and a diverged run still returns its curve.

    Returns:
        The run's per-epoch ``val_meta``, ``{epoch: value}`` (its CSV log).
    """
    from torchrl_bv.experiment.errors import RunDivergedError
    from torchrl_bv.experiment.hydra_glue import UserAbort, guard, hydra_quote, run_hydra
    from torchrl_bv.experiment.rundir import RunDirectory
    from torchrl_bv.experiment.train import LOGGER_NAME, train_task
    from torchrl_bv.report import read_scalar_csv
    from torchrl_bv.trainers import scalars_dir

    def task(cfg: Any) -> Any:
        return guard(lambda c: train_task(c, callbacks=[callback]), cfg)

    hydra_args = [
        *overrides,
        f"hydra.run.dir={hydra_quote(str(run_dir))}",
        "resume=true",
        "train.progress=false",
    ]
    try:
        run_hydra("train", "train", task, hydra_args)
    except UserAbort as abort:
        if not isinstance(abort.error, RunDivergedError):
            raise
    csv_file = scalars_dir(RunDirectory(run_dir).logs_dir, LOGGER_NAME) / f"{VAL_META}.csv"
    return read_scalar_csv(csv_file)


def _import_optuna() -> Any:
    try:
        import optuna
    except ImportError:
        raise ConfigError(
            'torchrl-bv tune needs Optuna: pip install "torchrl_bv[optuna]" (optuna>=4,<6).'
        ) from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def _trial_row(trial: Any, param: str, directory: Path) -> dict[str, Any]:
    return {
        "number": trial.number,
        "state": trial.state.name.lower(),
        param: trial.params.get(param),
        "value": trial.value if trial.value is not None else None,
        "epochs": int(trial.user_attrs.get("epochs", 0)),
        "seconds": float(trial.user_attrs.get("seconds", 0.0)),
        "run_dir": str(directory / f"trial_{trial.number:03d}"),
    }


def _write_summary(
    study: Any, settings: TuneSettings, directory: Path, overrides: Sequence[str]
) -> dict:
    rows = [_trial_row(t, settings.param, directory) for t in study.get_trials(deepcopy=False)]
    complete = [r for r in rows if r["state"] == "complete" and r["value"] is not None]
    best = min(complete, key=lambda r: r["value"]) if complete else None
    summary = {
        "param": settings.param,
        "interval": [settings.low, settings.high],
        "sampler": (
            f"TPESampler(seed=trial_sampler_seed({settings.sampler_seed}, trial number)), "
            f"n_startup_trials={TPE_STARTUP_TRIALS}"
        ),
        "pruner": (
            f"MedianPruner(n_startup_trials={settings.startup_trials}, "
            f"n_warmup_steps={settings.warmup_epochs})"
        ),
        "score": f"mean {VAL_META} of the final {settings.last_epochs} epochs (lower is better)",
        "overrides": list(overrides),
        "trials": rows,
        "best": best,
        "model_epochs": sum(r["epochs"] for r in rows),
        "seconds": sum(r["seconds"] for r in rows),
    }
    atomic_write_text(directory / SUMMARY_FILE, json.dumps(summary, indent=2) + "\n")
    return summary


def tune(
    directory: str | Path,
    overrides: Sequence[str],
    run_trial: TrialRunner,
    settings: TuneSettings = TuneSettings(),
    *,
    verbose: bool = False,
) -> dict[str, Any]:
    """Runs (or continues) the Optuna study of ``directory``; returns the ``tune.json`` content.

    Args:
        directory: where the study, its trials and ``tune.json`` are kept.
        overrides: the ``torchrl-bv train`` overrides shared by every trial (recipe, data,
            seed, meta-objective, ...).
        run_trial: trains one trial, ``(overrides, run_dir, epoch_callback) -> {epoch:
            val_meta}``; the CLI runs ``torchrl-bv train`` in-process.
        settings: the search and pruning options.
        verbose: print one line per finished trial (the CLI does).

    Examples:
        >>> import tempfile
        >>> def run_trial(overrides, run_dir, callback):  # a stand-in for a training run
        ...     alpha = float(overrides[-1].split("=")[1])
        ...     curve = {}
        ...     for epoch in range(12):
        ...         curve[epoch] = (alpha - 0.3) ** 2 + 1.0 / (epoch + 1)
        ...         callback(epoch, {"val_meta": curve[epoch]})
        ...     return curve
        >>> out = tune(tempfile.mkdtemp(), ["seed=0"], run_trial, TuneSettings(trials=8))
        >>> len([t for t in out["trials"] if t["state"] in ("complete", "pruned")])
        8
        >>> abs(out["best"]["loss.alpha"] - 0.3) < 0.3
        True
    """
    optuna = _import_optuna()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    study = optuna.create_study(
        study_name=STUDY_NAME,
        storage=f"sqlite:///{(directory / STORAGE_FILE).resolve()}",
        load_if_exists=True,
        direction="minimize",
        sampler=_sampler(optuna, settings.sampler_seed, 0),
        pruner=optuna.pruners.MedianPruner(
            n_startup_trials=settings.startup_trials, n_warmup_steps=settings.warmup_epochs
        ),
    )
    recorded = study.user_attrs.get("overrides")
    if recorded is None:
        study.set_user_attr("overrides", list(overrides))
    elif list(recorded) != list(overrides):
        raise ConfigError(
            f"{directory}: holds a study of other overrides ({' '.join(recorded)}); use the "
            "same overrides or another directory."
        )
    states = optuna.trial.TrialState

    def finished() -> int:  # a failed trial counts too, or a study of failures never ends
        done = (states.COMPLETE, states.PRUNED, states.FAIL)
        return len(study.get_trials(deepcopy=False, states=done))

    # Trials a killed process left RUNNING are resumed with their value; then new ones.
    pending = [
        optuna.trial.Trial(study, t._trial_id)
        for t in study.get_trials(deepcopy=False, states=(states.RUNNING,))
    ]
    while finished() < settings.trials:
        if pending:
            trial = pending.pop(0)  # its value was drawn before: suggest_float returns it
        else:
            # A sampler seeded for this trial number: the draw depends on the seed, the
            # number and the earlier trials only, not on how many processes ran them.
            number = len(study.get_trials(deepcopy=False))  # the number ask() gives
            study.sampler = _sampler(optuna, settings.sampler_seed, number)
            trial = study.ask()
        value = trial.suggest_float(settings.param, settings.low, settings.high)
        run_dir = directory / f"trial_{trial.number:03d}"

        def report(epoch: int, stats: dict[str, float], trial: Any = trial) -> None:
            score = stats.get(VAL_META, math.nan)
            if math.isfinite(score):
                trial.report(score, epoch)
            if trial.should_prune():
                raise TrialPruned(epoch)

        start = time.perf_counter()
        try:
            curve = run_trial([*overrides, f"{settings.param}={value!r}"], run_dir, report)
        except TrialPruned as pruned:
            trial.set_user_attr("epochs", pruned.epoch + 1)
            trial.set_user_attr("seconds", time.perf_counter() - start)
            study.tell(trial, state=states.PRUNED)
            line = f"pruned at epoch {pruned.epoch}"
        else:
            tail = [curve[k] for k in sorted(curve)[-settings.last_epochs :]]
            score = sum(tail) / len(tail) if tail else math.nan
            trial.set_user_attr("epochs", len(curve))
            trial.set_user_attr("seconds", time.perf_counter() - start)
            if math.isfinite(score):
                study.tell(trial, score)
                line = f"{VAL_META}={score:.6g}"
            else:
                study.tell(trial, state=states.FAIL)
                line = "failed (non-finite score)"
        if verbose:
            print(f"trial {trial.number}: {settings.param}={value:.4g} {line}")
        _write_summary(study, settings, directory, overrides)
    return _write_summary(study, settings, directory, overrides)
