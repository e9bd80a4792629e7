"""World models: diagonal-Gaussian transition models for one or several agent groups."""

from torchrl_bv.modules.agent_mlp import AgentMLP
from torchrl_bv.modules.gaussian_world_model import GaussianWorldModel
from torchrl_bv.modules.multi_group import MultiGroupWorldModel
from torchrl_bv.modules.normalizer import Normalizer
from torchrl_bv.modules.protocol import (
    DistributionWorldModel,
    ProbabilisticWorldModel,
    WorldModelGroup,
    check_world_model,
)
from torchrl_bv.modules.transition import GaussianTransition, transition_module

__all__ = [
    "AgentMLP",
    "DistributionWorldModel",
    "GaussianTransition",
    "GaussianWorldModel",
    "MultiGroupWorldModel",
    "Normalizer",
    "ProbabilisticWorldModel",
    "WorldModelGroup",
    "check_world_model",
    "transition_module",
]
