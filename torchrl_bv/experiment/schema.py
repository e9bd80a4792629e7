"""Typed schema of the ``torchrl-bv`` configuration, so Hydra refuses wrong types on input.

The recipes in :mod:`torchrl_bv.recipes` are YAML; this schema is the structured base they
are merged into. A command-line override with the wrong type (``train.epochs=ten``) or an
unknown key (``train.epoch=10``) is then refused by OmegaConf with one message naming the
key, before anything is collected or trained. Component nodes (``model``, ``loss``,
``optimizer``, ``meta.policy``, ``meta.optimizer``, ``meta_objective``) are free-form
``_target_`` nodes so any class can be swapped in from the command line.

Examples:
    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.structured(TrainRunConfig)
    >>> cfg.train.batch_size
    64
    >>> cfg.train.epochs = "ten"  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    omegaconf.errors.ValidationError: Value 'ten' of type 'str' could not be converted to Integer
    ...
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore

__all__ = [
    "DatasetConfig",
    "EvalConfig",
    "MetaConfig",
    "MethodConfig",
    "SplitConfig",
    "TrainConfig",
    "TrainRunConfig",
    "CollectRunConfig",
    "register_schemas",
]

RAY_SCHEMA_MATCHING = r"\s*'hydra/launcher/ray' is validated against ConfigStore schema"


@dataclass
class DatasetConfig:
    """Where the transitions come from and how they are collected when absent."""

    path: str | None = None
    cache_dir: str = "${oc.env:TORCHRL_BV_CACHE,'~/.cache/torchrl_bv'}"
    size: int = 70394
    seed: int = 0
    num_envs: int = 16
    env_kwargs: Any = field(default_factory=dict)
    operator: Any = field(default_factory=dict)
    keyboard: Any = field(default_factory=dict)


@dataclass
class SplitConfig:
    """Train / validation / test split."""

    fractions: list[float] = field(default_factory=lambda: [0.7, 0.21, 0.09])
    by: str = "episode"
    seed: int = 0


@dataclass
class MethodConfig:
    """Which loss family and whether alpha is meta-optimised."""

    name: str = "spmo"
    label: str = "SPMO+MO"
    meta: bool = True


@dataclass
class MetaConfig:
    """Meta-optimisation of alpha (used when ``method.meta`` is true)."""

    policy: Any = field(default_factory=dict)
    optimizer: Any = field(default_factory=dict)
    entropy_coef: float = 0.0
    warmup_epochs: int = 0
    num_samples: int = 1
    meta_every: int | None = None
    per_agent: bool = False


@dataclass
class TrainConfig:
    """Epochs, mini-batches and bookkeeping of one training run."""

    epochs: int = 200
    batch_size: int = 64
    checkpoint_every: int = 1
    drop_last: bool = False
    progress: bool = True
    compile: bool = False  # one torch.compile'd graph per training step (not bitwise)


@dataclass
class EvalConfig:
    """Final evaluation of the trained model on the test split (``results.json``)."""

    horizons: list[int] = field(default_factory=lambda: [1, 10])
    num_sequences: int = 256


@dataclass
class TrainRunConfig:
    """The whole configuration of ``torchrl-bv train`` (one run)."""

    env: str = "lunar_lander"
    method: MethodConfig = field(default_factory=MethodConfig)
    seed: int = 0
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    model: Any = field(default_factory=dict)
    loss: Any = field(default_factory=dict)
    optimizer: Any = field(default_factory=dict)
    meta: MetaConfig = field(default_factory=MetaConfig)
    meta_objective: Any = field(default_factory=dict)
    val_objectives: Any = field(default_factory=dict)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    resume: bool = False
    threads: int = 1
    device: str = "cpu"
    logger: str = "csv"
    # coefficient -> list of fixed values: one stacked run of every member (open keys,
    # so `population.alpha=[0,0.5,1]` needs no `+`; checked in experiment/population.py)
    population: Any = field(default_factory=dict)


@dataclass
class CollectRunConfig:
    """The whole configuration of ``torchrl-bv collect``."""

    env: str = "lunar_lander"
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    out: str | None = None
    size: int | None = None
    seed: int | None = None
    operator: str = "scripted"
    overwrite: bool = False
    progress: bool = True


def register_schemas() -> None:
    """Stores the schemas in Hydra's ConfigStore (``_bv_train_schema``, ``_bv_collect_schema``).

    Examples:
        >>> register_schemas()
        >>> from hydra.core.config_store import ConfigStore
        >>> "_bv_train_schema.yaml" in ConfigStore.instance().list("")
        True
    """
    # recipes/hydra/launcher/ray.yaml has the name of the Ray launcher's structured config
    # on purpose (`hydra/launcher=ray` is the documented form): Hydra validates the YAML
    # against that schema, as wanted, and warns that matching by name is deprecated.
    warnings.filterwarnings("ignore", message=RAY_SCHEMA_MATCHING, category=UserWarning)
    from omegaconf import OmegaConf

    cs = ConfigStore.instance()
    train = OmegaConf.structured(TrainRunConfig)
    OmegaConf.set_struct(train.population, False)  # any declared coefficient, without `+`
    cs.store(name="_bv_train_schema", node=train)
    cs.store(name="_bv_collect_schema", node=CollectRunConfig)
