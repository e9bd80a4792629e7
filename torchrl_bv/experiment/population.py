"""``torchrl-bv train ... 'population.alpha=[0,0.5,1]'``: a grid of fixed coefficients in one pass.

The members (every combination of the listed values of coefficients the loss declares)
train as one stacked model (:class:`~torchrl_bv.trainers.PopulationTrainer`) in one
process, on the mini-batches a separate run with the same seed would see, and each gets
a complete run directory of its own below the population's, named as a sweep names its
runs::

    RUN_DIR/                  the population (Hydra's run directory)
      .hydra/  .lock          the command's record (``torchrl-bv train RUN_DIR`` resumes it)
      population.yaml         the population's resolved configuration (not config.yaml, so
                              that readers of runs see the members, not the population)
      checkpoints/last.pt     the population's training state (every member, the optimiser)
      alpha=0/ alpha=0.5/ ... one run directory per member:
        config.yaml           the configuration of a separate run of it (its loss.alpha,
                              population: {})
        logs/train/scalars/   its CSV logs, as a separate run writes them
        checkpoints/last.pt   its trained model (the world model only; for `evaluate`)
        results.json          its test metrics and divergence verdict, written last

so ``torchrl-bv report``, ``torchrl-bv evaluate``, the readers of ``tune`` and
``benchmarks/bench_search_cost.py`` read the members as ordinary runs. A member's
``results.json`` also holds ``population`` (its members, their total training seconds)
and its share of the wall clock as ``train_seconds``. The population is finished when
every member's ``results.json`` exists; resume (``resume=true`` or ``torchrl-bv train
RUN_DIR``), extension (a larger ``train.epochs``) and the run lock work as for one run.

A member whose training loss becomes NaN/inf stops there (its logs end with the epoch
before) and the others go on; its ``results.json`` records it as diverged. After every
member's ``results.json`` is written, a population with a diverged member ends with one
line naming them and exit status 3 (in a sweep: a log line).
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_bv._checks import is_real
from torchrl_bv.experiment.build import build, check_horizon, check_splits, validate_config
from torchrl_bv.experiment.device import resolve_device
from torchrl_bv.experiment.divergence import MARGIN_NATS_PER_DIM, check_divergence, reference_nll
from torchrl_bv.experiment.errors import ConfigError, RunDivergedError
from torchrl_bv.experiment.rundir import TEST_META_OBJECTIVE, RunDirectory, run_name
from torchrl_bv.names import LOG_KEYS

__all__ = [
    "POPULATION_CONFIG",
    "PopulationDirectory",
    "check_population",
    "member_config",
    "train_population",
]

log = logging.getLogger(__name__)

POPULATION_CONFIG = "population.yaml"
POPULATION_KEY = "population"


class PopulationDirectory(RunDirectory):
    """The run directory of a population: its configuration, checkpoints, lock, members.

    Its configuration is ``population.yaml`` (:attr:`config_path`); it is finished when
    every member is (:meth:`is_finished`); :meth:`member` is a member's run directory.

    Examples:
        >>> import tempfile
        >>> pop = PopulationDirectory(tempfile.mkdtemp(), ["alpha=0", "alpha=1"])
        >>> pop.config_path.name, pop.member("alpha=1").path.name, pop.is_finished()
        ('population.yaml', 'alpha=1', False)
    """

    def __init__(self, path: str | Path, member_names: Sequence[str] = ()) -> None:
        super().__init__(path)
        self.member_names = list(member_names)

    @property
    def config_path(self) -> Path:
        """The population's resolved configuration (``population.yaml``)."""
        return self.path / POPULATION_CONFIG

    def member(self, name: str) -> RunDirectory:
        """The run directory of member ``name`` (``RUN_DIR/alpha=0.1``)."""
        return RunDirectory(self.path / run_name(name))

    @property
    def members(self) -> list[RunDirectory]:
        """Every member's run directory, in the population's order."""
        return [self.member(name) for name in self.member_names]

    def is_finished(self) -> bool:
        """Whether every member has its ``results.json``."""
        return bool(self.member_names) and all(m.is_finished() for m in self.members)

    def remove_leftovers(self) -> list[Path]:
        """Temporary files of interrupted writes, here and in every member's directory."""
        removed = super().remove_leftovers()
        for member in self.members:
            if member.path.is_dir():
                removed += member.remove_leftovers()
        return removed


def _population_node(cfg: DictConfig) -> dict[str, Any]:
    node = OmegaConf.to_container(cfg.population, resolve=True)
    if not isinstance(node, dict):
        raise ConfigError(
            f"population: expected coefficient -> list of values, e.g. "
            f"'population.alpha=[0,0.5,1]', got {node!r}."
        )
    for name, values in node.items():
        if not isinstance(values, list):
            raise ConfigError(
                f"population.{name}: expected a list of values in brackets, e.g. "
                f"'population.{name}=[0,0.5,1]' (quoted for the shell), got {values!r}."
            )
        if not values:
            raise ConfigError(f"population.{name}: expected at least one value, got an empty list.")
        for value in values:
            if not is_real(value):
                raise ConfigError(
                    f"population.{name}: expected numbers, got {value!r} in {values}."
                )
    return node


def check_population(cfg: DictConfig) -> list[dict[str, float]]:
    """The members of ``cfg.population``, checked against the recipe's loss.

    The loss is built (with its model, no data) to read what it declares, so a wrong
    population is refused before any data is collected.

    Raises:
        ConfigError: one line: a meta-optimised method (``method.meta``), no list or an
            empty one, a coefficient the loss does not declare, a value outside its
            bounds, or a member given twice.
    """
    from torchrl_bv.trainers.population import population_members

    node = _population_node(cfg)
    if bool(cfg.method.meta):
        raise ConfigError(
            f"population: trains fixed coefficients, but method {cfg.method.label} "
            "(method.meta=true) meta-optimises them; use a fixed-coefficient recipe, e.g. "
            "recipe=lunar_lander/spmo."
        )
    loss = build("loss", cfg.loss, build("model", cfg.model))
    try:
        return population_members(loss, node)
    except ValueError as err:
        raise ConfigError(f"{err}.") from None


def member_config(population_cfg: Any, member: dict[str, float]) -> dict[str, Any]:
    """A member's ``config.yaml``: the population's, with the member's loss coefficients.

    What a separate run of the member writes (``population`` empty), plus the
    population's record of extensions.

    Examples:
        >>> member_config({"loss": {"alpha": 0.5, "beta": 1e-4}, "population": {"alpha": [0, 1]}},
        ...               {"alpha": 1.0})
        {'loss': {'alpha': 1.0, 'beta': 0.0001}, 'population': {}}
    """
    config = OmegaConf.to_container(OmegaConf.create(population_cfg), resolve=True)
    assert isinstance(config, dict)
    config[POPULATION_KEY] = {}
    config["loss"] = {**config.get("loss", {}), **member}
    return config


def _failed_verdict(world_model: Any, validation: Any, epoch: int) -> dict[str, Any]:
    """The divergence verdict of a member whose training loss became NaN/inf."""
    target_dim = max(m.observation_dim for m in world_model.submodels())
    reference = reference_nll(world_model, validation)
    return {
        "diverged": True,
        "reason": f"the training loss became NaN/inf in epoch {epoch}; the model is that of "
        "the epoch before",
        "epoch": epoch,
        "val_nll_mean": None,
        "reference_nll": reference,
        "margin_nats_per_dim": MARGIN_NATS_PER_DIM,
        "target_dim": target_dim,
        "bound": reference + MARGIN_NATS_PER_DIM * target_dim,
    }


def _report_divergence(pop: PopulationDirectory, results: dict[str, dict[str, Any]]) -> None:
    diverged = {
        name: r["divergence"]["reason"]
        for name, r in results.items()
        if (r.get("divergence") or {}).get("diverged")
    }
    if diverged:
        first, reason = next(iter(diverged.items()))
        raise RunDivergedError(
            f"{pop.path}: training diverged for {len(diverged)} of {len(results)} members "
            f"({', '.join(diverged)}; {first}: {reason}); their results.json record it "
            "(divergence.diverged); try a smaller optimizer.lr."
        )


def _record_extension(pop: PopulationDirectory, cfg: DictConfig, extended_from: int) -> None:
    """Removes every member's ``results.json``, then records the extension (train.py)."""
    from torchrl_bv.experiment.train import _record_extension as record

    for member in pop.members:
        member.results_path.unlink(missing_ok=True)
    record(pop, cfg, extended_from)


def train_population(
    cfg: DictConfig, run_dir: RunDirectory, callbacks: Sequence[Callable] = ()
) -> dict[str, dict[str, Any]]:
    """Trains the population of ``cfg.population`` in ``run_dir`` (its lock held).

    The steps of :func:`~torchrl_bv.experiment.train.train_task`, for every member at
    once. Returns member name -> the content of its ``results.json``.
    """
    from torchrl_bv.experiment import train as single

    pop = PopulationDirectory(run_dir.path)
    fresh = not pop.has_started()
    for leftover in pop.remove_leftovers():
        log.info("removed %s, left by an interrupted write", leftover)
    try:
        validate_config(cfg)
        members = check_population(cfg)
        from torchrl_bv.trainers.population import member_name

        pop.member_names = [member_name(m) for m in members]
        for leftover in pop.remove_leftovers():
            log.info("removed %s, left by an interrupted write", leftover)
        device = resolve_device(cfg.device)
        single._check_logger(cfg)
        state = single._check_run_dir(pop, cfg)
        if state.finished:
            log.info("%s: already finished, skipped", pop.path)
            results = {m.path.name: m.read_results() for m in pop.members}
            _report_divergence(pop, results)
            return results
        single._write_hydra_record(cfg, pop)
        optimizers = single._optimizer_options(cfg)
        from torchrl_bv.experiment.dataset import prepare_dataset

        dataset = prepare_dataset(cfg, progress=bool(cfg.train.progress))
        splits = single._split(cfg, dataset)
        check_splits(cfg, splits)
        check_horizon(cfg, splits.validation)
        single.check_lowered(pop, cfg)
        torch.manual_seed(int(cfg.seed))
        population = {name: [m[name] for m in members] for name in members[0]}
        components = single._build_components(cfg, splits, optimizers, device, population)
        splits = single._to_device(splits, device)
    except BaseException:
        if fresh and pop.path.is_dir() and single._only_hydra_files(pop.path):
            shutil.rmtree(pop.path, ignore_errors=True)
            single._remove_empty_parents(pop.path)
        raise
    if state.extended_from is not None:
        _record_extension(pop, cfg, state.extended_from)
    elif not pop.config_path.is_file():
        pop.write_config(cfg)
    saved = pop.read_config()
    for name, member in zip(pop.member_names, members):  # derived: rewritten every launch
        pop.member(name).write_config(member_config(saved, member))
    start = time.perf_counter()
    history = _fit(cfg, pop, splits, components, callbacks)
    seconds = time.perf_counter() - start
    results = _write_results(cfg, pop, splits, components, history, seconds, dataset, device)
    _report_divergence(pop, results)
    return results


def _fit(
    cfg: DictConfig,
    pop: PopulationDirectory,
    splits: Any,
    c: dict[str, Any],
    callbacks: Sequence[Callable],
) -> list[dict[str, float]]:
    """:func:`~torchrl_bv.trainers.fit` with one CSV logger (and extra logger) per member.

    The population's checkpoint is ``RUN_DIR/checkpoints/last.pt``. Each member's CSV rows
    of epochs the resumed checkpoint does not hold are dropped before this launch logs
    its first epoch (as ``fit`` does for its own logger).
    """
    from torchrl.record.loggers.csv import CSVLogger

    from torchrl_bv.experiment import train as single
    from torchrl_bv.trainers import fit
    from torchrl_bv.trainers.fit import _truncate_csv_logs

    trainer = c["trainer"]
    config = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(config, dict)
    for key in (*single.IGNORED_ON_RESUME, "train"):
        config.pop(key.split(".")[0], None)
    loggers = {}
    for name in pop.member_names:
        member = pop.member(name)
        csv = CSVLogger(exp_name=single.LOGGER_NAME, log_dir=str(member.logs_dir))
        loggers[name] = (csv, single._extra_loggers(member.read_config(), member))
    trimmed = []

    def log_members(epoch: int, stats: dict[str, float]) -> None:
        if not trimmed:  # the first epoch of this launch: drop what the checkpoint lacks
            for csv, _ in loggers.values():
                _truncate_csv_logs(csv, epoch - 1)
            trimmed.append(epoch)
        for name, member_stats in trainer.split_stats(stats).items():
            csv, extra = loggers[name]
            for each in (csv, *extra):
                for key, value in member_stats.items():
                    if key != LOG_KEYS.epoch:
                        each.log_scalar(key, value, step=epoch)
                if each is not csv:
                    each.flush()

    return fit(
        trainer,
        splits.train,
        splits.validation,
        epochs=int(cfg.train.epochs),
        logger=None,
        checkpoint_dir=pop.checkpoint_dir,
        checkpoint_every=int(cfg.train.checkpoint_every),
        resume=bool(cfg.resume),
        config=config,
        progress=bool(cfg.train.progress),
        callbacks=[log_members, *callbacks],
    )


def _write_results(
    cfg: DictConfig,
    pop: PopulationDirectory,
    splits: Any,
    c: dict[str, Any],
    history: list[dict[str, float]],
    seconds: float,
    dataset: Any,
    device: torch.device,
) -> dict[str, dict[str, Any]]:
    """Evaluates every member on the test split; writes its model and ``results.json``."""
    from torchrl_bv.experiment import train as single
    from torchrl_bv.experiment.split_metrics import evaluate_test_split
    from torchrl_bv.trainers import CHECKPOINT_NAME, WORLD_MODEL_STATE, save_checkpoint

    trainer = c["trainer"]
    names = pop.member_names
    per_member = [trainer.split_stats(h) for h in history]
    objectives = {
        TEST_META_OBJECTIVE: c["meta_objective"],
        **{
            f"{TEST_META_OBJECTIVE}_{name}": objective
            for name, objective in c["val_objectives"].items()
        },
    }
    out = {}
    for index, name in enumerate(names):
        member = pop.member(name)
        model = trainer.load_member(index)
        test = evaluate_test_split(
            model,
            splits.test,
            horizons=list(cfg.eval.horizons),
            num_sequences=int(cfg.eval.num_sequences),
            seed=int(cfg.seed),
            objectives=objectives,
        )
        own = [stats[name] for stats in per_member if name in stats]
        if name in trainer.failed:
            divergence = _failed_verdict(model, splits.validation, trainer.failed[name])
        else:
            divergence = check_divergence(model, splits.validation, own, test)
        results = {
            **single.results_record(
                cfg,
                splits,
                dataset,
                device,
                test,
                divergence,
                train_seconds=seconds / len(names),
                final_hyperparameters=trainer.member_coefficients(index),
                test_shift=single._test_shifts(test, c),
            ),
            POPULATION_KEY: {
                "members": list(names),
                "train_seconds": seconds,
                "directory": "..",
            },
        }
        continued = member.read_config().get(single.CONTINUED_KEY)
        if continued:
            results[single.CONTINUED_KEY] = OmegaConf.to_container(continued)
        descriptions = single.describe_results(results, c)
        descriptions["train_seconds"] = (
            "this member's share of the population's training time (population.train_seconds "
            "/ its number of members), seconds"
        )
        descriptions[POPULATION_KEY] = (
            "trained in one stacked pass with the members (run directories beside this one) "
            "in train_seconds seconds in all; the population's checkpoint is in directory"
        )
        results["descriptions"] = descriptions
        # The trained model, where `torchrl-bv evaluate` looks for it; then results.json.
        save_checkpoint(
            member.checkpoint_dir / CHECKPOINT_NAME,
            {"epoch": int(cfg.train.epochs), "trainer": {WORLD_MODEL_STATE: model.state_dict()}},
        )
        member.write_results(results)
        if divergence["diverged"]:
            log.warning("%s: training diverged (%s)", member.path, divergence["reason"])
        out[name] = results
    trainer.load_member(0)
    print(
        f"results of {len(names)} members written to {pop.path}/<member>/results.json; "
        f"figures: torchrl-bv report {pop.path}"
    )
    return out
