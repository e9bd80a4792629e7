"""Typed schema of ``torchrl-bv evaluate`` (closed-loop planning), so Hydra refuses wrong types.

Examples:
    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.structured(EvaluateRunConfig)
    >>> cfg.planner.horizon, cfg.episodes
    (10, 20)
    >>> cfg.episodes = "many"  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    omegaconf.errors.ValidationError: Value 'many' of type 'str' could not be converted to Integer
    ...
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore

__all__ = ["EvaluateRunConfig", "PlannerConfig", "register_evaluate_schema"]


@dataclass
class PlannerConfig:
    """A torchrl planner on the world model (``torchrl_bv.envs.make_planner``)."""

    name: str = "cem"
    horizon: int = 10
    population: int = 100
    iterations: int = 3
    elites: int = 10
    temperature: float = 1.0
    particles: int = 1
    risk_q: float = 1.0
    action_repeat: int = 1  # cem_warm only (recipes/planner/landing.yaml sets it)


@dataclass
class EvaluateRunConfig:
    """The whole configuration of ``torchrl-bv evaluate``."""

    dir: str | None = None
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    episodes: int = 20
    seed: int = 1000
    max_steps: int | None = None
    sample: bool = False
    horizons: list[int] = field(default_factory=lambda: [1, 10])
    yardsticks: list[str] = field(default_factory=list)
    include_diverged: bool = False
    overwrite: bool = False
    progress: bool = True
    threads: int = 1
    device: str = "cpu"


def register_evaluate_schema() -> None:
    """Stores :class:`EvaluateRunConfig` in Hydra's ConfigStore as ``_bv_evaluate_schema``.

    Examples:
        >>> register_evaluate_schema()
        >>> from hydra.core.config_store import ConfigStore
        >>> "_bv_evaluate_schema.yaml" in ConfigStore.instance().list("")
        True
    """
    ConfigStore.instance().store(name="_bv_evaluate_schema", node=EvaluateRunConfig)
