"""The ``torchrl-bv collect`` task: one dataset directory, written atomically, under its lock."""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from torchrl_bv.environments import get_environment
from torchrl_bv.experiment.build import validate_config
from torchrl_bv.experiment.dataset import (
    collect_dataset,
    collected_line,
    dataset_lock,
    dataset_path,
    env_arguments,
)
from torchrl_bv.experiment.errors import ConfigError

__all__ = ["collect_task"]

log = logging.getLogger(__name__)


def collect_task(cfg: DictConfig) -> Path:
    """Collects the dataset described by ``cfg`` and returns its directory."""
    if cfg.size is not None:
        cfg.dataset.size = cfg.size
    if cfg.seed is not None:
        cfg.dataset.seed = cfg.seed
    validate_config(cfg)
    operators = get_environment(cfg.env).operators
    if cfg.operator not in operators:
        raise ConfigError(
            f"operator: expected one of {', '.join(operators)} for {cfg.env}, got {cfg.operator!r}."
        )
    out = Path(cfg.out).expanduser() if cfg.out is not None else dataset_path(cfg)
    try:  # fail before a long collection, not when saving it
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"out={out}: cannot create {out.parent} ({err.strerror}).") from None
    node = cfg.dataset.operator if cfg.operator == "scripted" else cfg.dataset.keyboard
    params = OmegaConf.to_container(node, resolve=True) or {}
    # The lock train takes to collect into the cache: a second collection of the same
    # dataset is refused at once instead of collecting in full and failing at the end.
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(dataset_lock(out, wait=False))
        except OSError:  # no write access beside out: first say if out is in the way
            from torchrl_bv.data.storage import check_writable

            check_writable(out, overwrite=bool(cfg.overwrite))
            raise
        path = collect_dataset(
            cfg.env,
            out,
            size=int(cfg.dataset.size),
            seed=int(cfg.dataset.seed),
            operator=cfg.operator,
            operator_params=params,
            env_kwargs=env_arguments(cfg),
            num_envs=int(cfg.dataset.num_envs),
            overwrite=bool(cfg.overwrite),
            progress=bool(cfg.progress),
        )
    print(f"dataset written to {path}: {collected_line(path, int(cfg.dataset.size))}")
    return path
