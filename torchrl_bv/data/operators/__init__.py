"""Operators that produce the actions of the datasets, as TensorDict modules."""

from torchrl_bv.data.operators.keyboard import KeyboardPilot, KeyboardPilotConfig
from torchrl_bv.data.operators.lunar_lander import LunarLanderPilot, LunarLanderPilotConfig
from torchrl_bv.data.operators.predator_prey import PredatorPreyConfig, PredatorPreyController

__all__ = [
    "KeyboardPilot",
    "KeyboardPilotConfig",
    "LunarLanderPilot",
    "LunarLanderPilotConfig",
    "PredatorPreyConfig",
    "PredatorPreyController",
]
