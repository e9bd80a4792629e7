"""Checks of the configuration and construction of the components from their ``_target_``.

Everything user-facing fails here, before data are collected or a model trains, with a
:class:`~torchrl_bv.experiment.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import inspect
import logging
import numbers
from typing import Any

from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from torchrl_bv.environments import ENV_NAMES
from torchrl_bv.experiment.errors import ConfigError

__all__ = ["ENVS", "SEED_MAX", "build", "check_horizon", "check_splits", "validate_config"]

ENVS = ENV_NAMES  # the registry's names (torchrl_bv.environments)
SPLITS = ("episode", "transition")

log = logging.getLogger(__name__)


def _is_int(x: Any) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def _is_real(x: Any) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def _int_at_least(cfg: DictConfig, key: str, low: int) -> None:
    value = OmegaConf.select(cfg, key)
    if not _is_int(value) or value < low:
        raise ConfigError(f"{key}: expected an integer >= {low}, got {value!r}.")


# torch.manual_seed takes [-2**63, 2**64); gymnasium refuses negative seeds.
SEED_MAX = 2**64 - 1
SEED_KEYS = ("seed", "split.seed", "dataset.seed")


def _check_seeds(cfg: DictConfig) -> None:
    for key in SEED_KEYS:
        value = OmegaConf.select(cfg, key, default=None)
        if value is not None and (not _is_int(value) or not 0 <= value <= SEED_MAX):
            raise ConfigError(
                f"{key}: expected an integer in [0, 2**64 - 1] (the seeds torch and gymnasium "
                f"accept), got {value!r}."
            )


def _check_fractions(cfg: DictConfig) -> None:
    fractions = list(cfg.split.fractions)
    if (
        len(fractions) != 3
        or not all(_is_real(f) and 0.0 < float(f) <= 1.0 for f in fractions)
        or abs(sum(float(f) for f in fractions) - 1.0) > 1e-6
    ):
        raise ConfigError(
            "split.fractions: expected 3 shares (train, validation, test), each > 0 and "
            f"together 1: the model trains, is meta-optimised and is tested on them, got "
            f"{fractions}."
        )


def validate_config(cfg: DictConfig) -> None:
    """Range and choice checks that the typed schema cannot express.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.create({"env": "lunar_lander", "meta_objective": {"w": 1.5}})
        >>> validate_config(cfg)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_bv.experiment.errors.ConfigError: meta_objective.w: expected a number in [0, 1], ...
    """
    if cfg.get("env") not in ENVS:
        raise ConfigError(f"env: expected one of {', '.join(ENVS)}, got {cfg.get('env')!r}.")
    mo = cfg.get("meta_objective") or {}
    if "w" in mo and (not _is_real(mo.w) or not 0.0 <= float(mo.w) <= 1.0):
        raise ConfigError(f"meta_objective.w: expected a number in [0, 1], got {mo.w!r}.")
    if "horizon" in mo:  # steps ahead of the scored prediction: 1 is the one-step NLL
        _int_at_least(cfg, "meta_objective.horizon", 1)
    if "shift" in mo and str(mo.get("_target_", "")).startswith("torchrl_bv.meta."):
        from torchrl_bv.meta.objectives import SHIFTS

        if mo.shift not in SHIFTS:
            raise ConfigError(
                f"meta_objective.shift: expected one of {', '.join(SHIFTS)}, got {mo.shift!r}."
            )
    if "num_sequences" in mo and mo.num_sequences is not None:
        _int_at_least(cfg, "meta_objective.num_sequences", 1)
    if str(mo.get("_target_", "")).endswith(".ClosedLoopScore"):  # meta_objective=closed_loop
        _check_closed_loop(mo)
    if "split" in cfg and cfg.split.by not in SPLITS:
        raise ConfigError(f"split.by: expected one of {', '.join(SPLITS)}, got {cfg.split.by!r}.")
    if "split" in cfg:
        _check_fractions(cfg)
    _check_seeds(cfg)
    if "train" in cfg:
        for key in ("train.epochs", "train.batch_size", "train.checkpoint_every"):
            _int_at_least(cfg, key, 1)
    if "eval" in cfg:
        _int_at_least(cfg, "eval.num_sequences", 1)
        for h in cfg.eval.horizons:
            if not _is_int(h) or h < 1:
                raise ConfigError(
                    f"eval.horizons: expected integers >= 1, got {list(cfg.eval.horizons)}."
                )
    if "dataset" in cfg:
        _int_at_least(cfg, "dataset.size", 1)
        _int_at_least(cfg, "dataset.num_envs", 1)
    if "threads" in cfg:
        _int_at_least(cfg, "threads", 0)
    if "meta" in cfg:
        _int_at_least(cfg, "meta.warmup_epochs", 0)
        if "num_samples" in cfg.meta:
            _int_at_least(cfg, "meta.num_samples", 1)
        if cfg.meta.get("meta_every") is not None:
            _int_at_least(cfg, "meta.meta_every", 1)
        coef = cfg.meta.entropy_coef
        if not _is_real(coef) or not 0.0 <= float(coef) < float("inf"):
            raise ConfigError(f"meta.entropy_coef: expected a finite number >= 0, got {coef!r}.")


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
    validation windows when it asks for more.
    """
    mo = cfg.get("meta_objective") or {}
    if "horizon" not in mo:
        return
    import torch

    from torchrl_bv.data.keys import KEYS
    from torchrl_bv.data.windows import window_starts

    horizon = int(mo.horizon)
    available = int(window_starts(validation, horizon=horizon).numel())
    if available == 0:
        episode = validation.get(KEYS.episode)
        longest = int(torch.unique(episode, return_counts=True)[1].max()) if len(episode) else 0
        raise ConfigError(
            f"meta_objective.horizon={horizon} is longer than every validation episode "
            f"(needs {horizon} consecutive transitions, the longest has {longest})."
        )
    wanted = mo.get("num_sequences")
    if wanted is not None and wanted > available:
        log.warning(
            "meta_objective.num_sequences=%d exceeds the %d distinct validation windows for "
            "horizon=%d: using %d",
            wanted,
            available,
            horizon,
            available,
        )
        mo.num_sequences = available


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
        detail = f"{type(cause).__name__}: {cause}" if cause is not None else str(err)
        detail = " ".join(detail.split())
        raise ConfigError(f"{name}: cannot build {target!r} ({detail})") from None
