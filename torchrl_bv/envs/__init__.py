"""Planning with the learned world models: the model as a torchrl environment, and MPC.

- :class:`ModelEnv`: a trained world model as a batched torchrl environment (a
  :class:`~torchrl.envs.model_based.ModelBasedEnvBase`) with a pluggable reward and
  termination computed from the imagined transitions;
- :class:`LunarLanderReward`, :class:`LunarLanderTermination`: LunarLander-v3's reward and
  termination from the state (where they differ from gymnasium's: :mod:`.lunar_lander`);
  :class:`PursuitReward`: the predators' reward of MPE predator-prey;
- :func:`make_planner`, :class:`MPCPolicy`: torchrl's ``CEMPlanner`` / ``MPPIPlanner`` on a
  :class:`ModelEnv`, as the policy of the real environment.
"""

from torchrl_bv.envs.lunar_lander import (
    LunarLanderReward,
    LunarLanderTermination,
    lunar_lander_fuel,
    lunar_lander_outcome,
    lunar_lander_shaping,
)
from torchrl_bv.envs.model_env import ModelEnv, RewardFn, TerminationFn
from torchrl_bv.envs.mpc import PLANNERS, MPCPolicy, PlannedReturn, make_planner
from torchrl_bv.envs.pursuit import CAPTURE_RADIUS, PursuitReward, prey_distances

__all__ = [
    "CAPTURE_RADIUS",
    "LunarLanderReward",
    "LunarLanderTermination",
    "MPCPolicy",
    "ModelEnv",
    "PLANNERS",
    "PlannedReturn",
    "PursuitReward",
    "RewardFn",
    "TerminationFn",
    "lunar_lander_fuel",
    "lunar_lander_outcome",
    "lunar_lander_shaping",
    "make_planner",
    "prey_distances",
]
