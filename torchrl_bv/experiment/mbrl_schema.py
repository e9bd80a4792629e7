"""Typed schema of ``torchrl-bv mbrl``: the ``train`` schema plus ``mbrl`` and ``planner``.

``recipes/mbrl.yaml`` composes ``train.yaml`` (its config groups and settings) and adds
the two nodes. ``train.yaml`` names its schema ``_bv_train_schema``; while an ``mbrl``
command composes its configuration, that name holds :class:`MbrlRunConfig` (a subclass of
:class:`~torchrl_bv.experiment.schema.TrainRunConfig`), so the typed checks of ``train``
apply unchanged and ``mbrl.*`` / ``planner.*`` are typed too (:func:`mbrl_schema`).

Examples:
    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.structured(MbrlRunConfig)
    >>> cfg.mbrl.iterations, cfg.planner.name, cfg.train.batch_size
    (10, 'cem_warm', 64)
    >>> cfg.mbrl.episodes = "five"  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    omegaconf.errors.ValidationError: Value 'five' of type 'str' could not be converted to Integer
    ...
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Optional

from hydra.core.config_store import ConfigStore

from torchrl_bv.experiment.evaluate_schema import PlannerConfig
from torchrl_bv.experiment.schema import TrainRunConfig, register_schemas

__all__ = ["MbrlConfig", "MbrlPlannerConfig", "MbrlRunConfig", "mbrl_schema"]

# ``Optional`` from typing (not ``X | None``): OmegaConf reads the annotations at runtime.


@dataclass
class MbrlConfig:
    """The online loop (``recipes/mbrl.yaml`` comments every key)."""

    iterations: int = 10
    episodes: int = 5
    epochs: int = 10
    initial_size: int = 20000
    initial_episodes: int = 10
    initial_epochs: int = 40
    noise: float = 0.0
    max_steps: Optional[int] = None  # noqa: UP045 (OmegaConf reads the annotation)
    seed: int = 0


@dataclass
class MbrlPlannerConfig(PlannerConfig):
    """``planner``: a :func:`~torchrl_bv.envs.make_planner` node with ``cem_warm``'s options."""

    name: str = "cem_warm"
    action_repeat: int = 1
    fill: str = "repeat"
    reset_std: bool = True
    init_std: float = 1.0


@dataclass
class MbrlRunConfig(TrainRunConfig):
    """The whole configuration of ``torchrl-bv mbrl``."""

    mbrl: MbrlConfig = field(default_factory=MbrlConfig)
    planner: MbrlPlannerConfig = field(default_factory=MbrlPlannerConfig)


def register_mbrl_schema() -> None:
    """Stores :class:`MbrlRunConfig` under ``_bv_train_schema`` (what ``train.yaml`` reads)."""
    ConfigStore.instance().store(name="_bv_train_schema", node=MbrlRunConfig)


@contextlib.contextmanager
def mbrl_schema() -> Iterator[None]:
    """:class:`MbrlRunConfig` is ``_bv_train_schema`` inside; ``TrainRunConfig`` again after.

    Examples:
        >>> from hydra.core.config_store import ConfigStore
        >>> def schema():
        ...     return ConfigStore.instance().load("_bv_train_schema.yaml").node
        >>> with mbrl_schema():
        ...     "mbrl" in schema()
        True
        >>> "mbrl" in schema()
        False
    """
    register_mbrl_schema()
    try:
        yield
    finally:
        register_schemas()
