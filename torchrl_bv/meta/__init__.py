"""Meta-optimisation of the bias-variance trade-off: meta-policy, meta-objectives, twins."""

from torchrl_bv.meta._base import LOG_KEYS, EpochLogKeys
from torchrl_bv.meta._twins import per_agent_names
from torchrl_bv.meta.errors import MetaOptimizationError
from torchrl_bv.meta.fixed import FixedAlphaTrainer
from torchrl_bv.meta.objectives import (
    SHIFTS,
    ColumnMetaObjective,
    MetaObjective,
    OpenLoopError,
    OpenLoopNLL,
    WeightedMeanWorst,
    nll_statistics,
)
from torchrl_bv.meta.policy import BetaMetaPolicy
from torchrl_bv.meta.twin import TwinMetaOptimizer

__all__ = [
    "LOG_KEYS",
    "SHIFTS",
    "BetaMetaPolicy",
    "ColumnMetaObjective",
    "EpochLogKeys",
    "FixedAlphaTrainer",
    "MetaObjective",
    "MetaOptimizationError",
    "OpenLoopError",
    "OpenLoopNLL",
    "TwinMetaOptimizer",
    "WeightedMeanWorst",
    "nll_statistics",
    "per_agent_names",
]
