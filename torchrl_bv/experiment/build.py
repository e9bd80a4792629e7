"""Checks of the configuration and construction of the components from their ``_target_``.

Everything user-facing fails here, before data are collected or a model trains, with a
:class:`~torchrl_bv.experiment.errors.ConfigError` naming the key.

The components' constructors are the single source of their checks: a node that can be
built before the data (the meta-objectives) is built by :func:`validate_config` and
:func:`constructor_error` translates its ``ValueError``/``TypeError`` into the one-line
error naming the recipe key. What no constructor checks before the data are loaded (seeds,
the split, the epochs, the evaluation, the trainer's options, which are only passed on
once the dataset is there) is checked here with :mod:`torchrl_bv._checks`.
"""

from __future__ import annotations

import inspect
import logging
import re
from typing import Any

from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from torchrl_bv._checks import SEED_MAX, check_int, check_real, is_int, is_real
from torchrl_bv.environments import ENV_NAMES
from torchrl_bv.experiment.errors import ConfigError

__all__ = [
    "ENVS",
    "SEED_MAX",
    "build",
    "check_horizon",
    "check_splits",
    "constructor_error",
    "validate_config",
]

ENVS = ENV_NAMES  # the registry's names (torchrl_bv.environments)
SPLITS = ("episode", "transition")

log = logging.getLogger(__name__)

# "<argument> must be <what>, got <value>" (the Python API's wording) or
# "<argument>: expected <what>, got <value>" (torchrl_bv._checks' wording)
_ARGUMENT_MESSAGE = re.compile(
    r"^(?P<arg>\w+)(?: must be |: expected )(?P<what>.+), got (?P<got>.+)$"
)
# the Python API's words for a value and the recipe's (YAML) words
_CONFIG_WORDS = (
    (re.compile(r"\ba positive int\b"), "an integer >= 1"),
    (re.compile(r"\ban int\b"), "an integer"),
    (re.compile(r"\ba float\b"), "a number"),
    (re.compile(r"^None or "), "null or "),
)


def _config_words(what: str) -> str:
    """``what`` a constructor expects, in the recipe's words.

    Examples:
        >>> _config_words("a float in [0, 1]"), _config_words("None or a positive int")
        ('a number in [0, 1]', 'null or an integer >= 1')
        >>> _config_words("one of 'utopia', 'none'")
        'one of utopia, none'
    """
    for pattern, words in _CONFIG_WORDS:
        what = pattern.sub(words, what)
    if what.startswith("one of "):
        what = "one of " + ", ".join(c.strip().strip("'\"") for c in what[7:].split(","))
    return what


def constructor_error(key: str, error: BaseException, node: Any = None) -> ConfigError:
    """The one-line error of a component the recipe node ``key`` could not be built with.

    A message about one argument of the node, whose value it quotes (``"w must be a float
    in [0, 1], got 1.5"``), names the recipe key of that argument: ``key.w``. Any other
    message names the node and its ``_target_``.

    Args:
        key: the recipe key of the node, e.g. ``meta_objective``.
        error: what the constructor raised (``ValueError``, ``TypeError``, ...).
        node: the node (``_target_`` and the arguments given), to attribute the error.

    Examples:
        >>> node = {"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": 1.5}
        >>> err = ValueError("w must be a float in [0, 1], got 1.5")
        >>> print(constructor_error("meta_objective", err, node))
        meta_objective.w: expected a number in [0, 1], got 1.5.

        A message about another value (here the tuple made of the list given) keeps the
        constructor's words:

        >>> err = ValueError("hidden_sizes must be positive ints, got (0,)")
        >>> print(constructor_error("model", err, {"_target_": "M", "hidden_sizes": [0]}))
        model: cannot build 'M' (ValueError: hidden_sizes must be positive ints, got (0,))
    """
    message = " ".join(str(error).split())
    target = node.get("_target_") if hasattr(node, "get") else None
    match = _ARGUMENT_MESSAGE.match(message.rstrip("."))
    if match and hasattr(node, "get") and match["arg"] in node:
        given = node.get(match["arg"])
        if OmegaConf.is_config(given):
            given = OmegaConf.to_container(given)
        if repr(given) == match["got"]:  # the value the recipe gave, not a derived one
            return ConfigError(
                f"{key}.{match['arg']}: expected {_config_words(match['what'])}, "
                f"got {match['got']}."
            )
    if target is None:
        return ConfigError(f"{key}: {message}")
    return ConfigError(f"{key}: cannot build {target!r} ({type(error).__name__}: {message})")


def _check(check: Any, key: str, value: Any, **bounds: Any) -> None:
    """Runs a :mod:`torchrl_bv._checks` check of the recipe key ``key``, as a ConfigError."""
    try:
        check(key, value, **bounds)
    except ValueError as err:
        raise ConfigError(f"{err}.") from None


SEED_KEYS = ("seed", "split.seed", "dataset.seed")


def _check_seeds(cfg: DictConfig) -> None:
    for key in SEED_KEYS:
        value = OmegaConf.select(cfg, key, default=None)
        if value is not None and (not is_int(value) or not 0 <= value <= SEED_MAX):
            raise ConfigError(
                f"{key}: expected an integer in [0, 2**64 - 1] (the seeds torch and gymnasium "
                f"accept), got {value!r}."
            )


def _check_fractions(cfg: DictConfig) -> None:
    fractions = list(cfg.split.fractions)
    if (
        len(fractions) != 3
        or not all(is_real(f) and 0.0 < float(f) <= 1.0 for f in fractions)
        or abs(sum(float(f) for f in fractions) - 1.0) > 1e-6
    ):
        raise ConfigError(
            "split.fractions: expected 3 shares (train, validation, test), each > 0 and "
            f"together 1: the model trains, is meta-optimised and is tested on them, got "
            f"{fractions}."
        )


# (key, lowest value): integers read before their consumer runs, i.e. after the dataset
# is loaded or collected (fit, the trainer, the test-split evaluation) or not at all (the
# number of collector environments names the cached dataset).
_INTEGER_KEYS = {
    "train": (("train.epochs", 1), ("train.batch_size", 1), ("train.checkpoint_every", 1)),
    "eval": (("eval.num_sequences", 1),),
    "dataset": (("dataset.size", 1), ("dataset.num_envs", 1)),
    "threads": (("threads", 0),),
    "meta": (("meta.warmup_epochs", 0),),
}


def _build_objectives(cfg: DictConfig) -> None:
    """Builds the meta-objective nodes once, so that their constructors check them now.

    They need no data, so a bad value fails before a dataset is collected; the run builds
    them again with its components.
    """
    mo = cfg.get("meta_objective")
    if hasattr(mo, "get") and mo.get("_target_"):
        build("meta_objective", mo)
    tracked = cfg.get("val_objectives")
    if hasattr(tracked, "items"):
        for name, node in tracked.items():
            if hasattr(node, "get") and node.get("_target_"):
                build(f"val_objectives.{name}", node)


def validate_config(cfg: DictConfig) -> None:
    """The checks of the configuration that come before the data (see the module's text).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> node = {"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": 1.5}
        >>> cfg = OmegaConf.create({"env": "lunar_lander", "meta_objective": node})
        >>> validate_config(cfg)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_bv.experiment.errors.ConfigError: meta_objective.w: expected a number in [0, 1], ...
    """
    if cfg.get("env") not in ENVS:
        raise ConfigError(f"env: expected one of {', '.join(ENVS)}, got {cfg.get('env')!r}.")
    mo = cfg.get("meta_objective") or {}
    if str(mo.get("_target_", "")).endswith(".ClosedLoopScore"):  # meta_objective=closed_loop
        _check_closed_loop(mo)
    if "split" in cfg and cfg.split.by not in SPLITS:
        raise ConfigError(f"split.by: expected one of {', '.join(SPLITS)}, got {cfg.split.by!r}.")
    if "split" in cfg:
        _check_fractions(cfg)
    _check_seeds(cfg)
    for section, keys in _INTEGER_KEYS.items():
        if section in cfg:
            for key, low in keys:
                _check(check_int, key, OmegaConf.select(cfg, key), low=low)
    if "eval" in cfg:
        for h in cfg.eval.horizons:
            if not is_int(h) or h < 1:
                raise ConfigError(
                    f"eval.horizons: expected integers >= 1, got {list(cfg.eval.horizons)}."
                )
    if "meta" in cfg:  # TwinMetaOptimizer's options, passed to it after the data
        if "num_samples" in cfg.meta:
            _check(check_int, "meta.num_samples", cfg.meta.num_samples, low=1)
        if cfg.meta.get("meta_every") is not None:
            _check(check_int, "meta.meta_every", cfg.meta.meta_every, low=1)
        _check(check_real, "meta.entropy_coef", cfg.meta.entropy_coef, low=0.0, finite=True)
    _build_objectives(cfg)


def _check_closed_loop(mo: DictConfig) -> None:
    """The options of the closed-loop meta-objective, refused as ``meta_objective.<key>``."""
    from torchrl_bv.meta.closed_loop import check_closed_loop_options

    options = OmegaConf.to_container(mo, resolve=True)
    assert isinstance(options, dict)
    options = {k: v for k, v in options.items() if not str(k).startswith("_")}
    known = inspect.signature(check_closed_loop_options).parameters
    for key in options:
        if key not in known:
            raise ConfigError(
                f"meta_objective.{key}: not an option of the closed-loop meta-objective; "
                f"expected among {', '.join(known)}."
            )
    try:
        check_closed_loop_options(**options)
    except ValueError as err:
        raise ConfigError(f"meta_objective.{err}") from None


def check_splits(cfg: DictConfig, splits: Any) -> None:
    """Every split holds transitions (a tiny share of a small dataset may round to none)."""
    for name, part in zip(("train", "validation", "test"), splits):
        if len(part) == 0:
            raise ConfigError(
                f"split.fractions={list(cfg.split.fractions)}: the {name} split of this "
                f"dataset is empty (split.by={cfg.split.by}); give it a larger share or use "
                "a larger dataset."
            )


def check_horizon(cfg: DictConfig, validation: Any) -> None:
    """The open-loop meta-objective needs a validation episode of ``horizon`` transitions.

    ``horizon`` is the number of steps ahead of the scored prediction (``1``: the one-step
    NLL), so a window of ``horizon`` consecutive transitions is needed.

    ``meta_objective.num_sequences`` is lowered (with a warning) to the number of distinct
    validation windows when it asks for more, and so is the ``num_sequences`` of every
    tracked open-loop objective (``val_objectives``): the objective scores every distinct
    window then anyway, and the resolved config records the estimate computed, the same
    for a tracked objective as for the meta-objective it stands for (the report compares
    runs by it: ``torchrl_bv.report.grid.objective_key``).
    """
    nodes = []
    mo = cfg.get("meta_objective") or {}
    if "horizon" in mo:
        nodes.append(("meta_objective", mo))
    tracked = cfg.get("val_objectives") or {}
    for name, node in tracked.items() if hasattr(tracked, "items") else ():
        if hasattr(node, "get") and node.get("horizon") is not None:
            nodes.append((f"val_objectives.{name}", node))
    for where, node in nodes:
        available = _windows(validation, int(node.horizon))
        if available == 0:
            import torch

            from torchrl_bv.data.keys import KEYS

            horizon = int(node.horizon)
            episode = validation.get(KEYS.episode)
            longest = int(torch.unique(episode, return_counts=True)[1].max()) if len(episode) else 0
            raise ConfigError(
                f"{where}.horizon={horizon} is longer than every validation episode "
                f"(needs {horizon} consecutive transitions, the longest has {longest})."
            )
        _lower_num_sequences(where, node, available)


def _windows(validation: Any, horizon: int) -> int:
    from torchrl_bv.data.windows import window_starts

    return int(window_starts(validation, horizon=horizon).numel())


def _lower_num_sequences(where: str, node: Any, available: int) -> None:
    wanted = node.get("num_sequences")
    if wanted is not None and wanted > available:
        log.warning(
            "%s.num_sequences=%d exceeds the %d distinct validation windows for "
            "horizon=%d: using %d",
            where,
            wanted,
            available,
            int(node.horizon),
            available,
        )
        node.num_sequences = available


def build(name: str, node: Any, *args: Any, **kwargs: Any) -> Any:
    """``hydra.utils.instantiate(node, *args, **kwargs)`` with errors naming the config key.

    Examples:
        >>> import torch
        >>> node = {"_target_": "torch.optim.SGD", "_partial_": True, "lr": 0.1}
        >>> make_opt = build("optimizer", node)
        >>> make_opt([torch.nn.Parameter(torch.zeros(1))]).defaults["lr"]
        0.1
        >>> build("model", {"_target_": "torchrl_bv.modules.NoSuchModel"})  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_bv.experiment.errors.ConfigError: model: cannot build '...NoSuchModel' (...)
    """
    target = node.get("_target_") if hasattr(node, "get") else None
    if not target:
        raise ConfigError(f"{name}: expected a node with a _target_, got {node!r}.")
    try:
        return instantiate(node, *args, **kwargs)
    except InstantiationException as err:
        cause = err.__cause__
        if isinstance(cause, (ValueError, TypeError)) and not isinstance(cause, ConfigError):
            raise constructor_error(name, cause, node) from None
        detail = f"{type(cause).__name__}: {cause}" if cause is not None else str(err)
        detail = " ".join(detail.split())
        raise ConfigError(f"{name}: cannot build {target!r} ({detail})") from None
