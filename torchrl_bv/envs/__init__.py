"""Planning with the learned world models: the model as a torchrl environment, and MPC.

- :class:`ModelEnv`: a trained world model as a batched torchrl environment (a
  :class:`~torchrl.envs.model_based.ModelBasedEnvBase`) with a pluggable reward and
  termination computed from the imagined transitions;
- :class:`LunarLanderReward`, :class:`LunarLanderTermination`: LunarLander-v3's reward and
  termination from the state (where they differ from gymnasium's: :mod:`.lunar_lander`);
  :class:`PursuitReward`: the predators' reward of MPE predator-prey;
- :func:`make_planner`, :class:`MPCPolicy`: torchrl's ``CEMPlanner`` / ``MPPIPlanner`` on a
  :class:`ModelEnv`, as the policy of the real environment (:func:`check_planner_options`:
  the checks of their options);
- :class:`WarmCEMPlanner` (``make_planner(env, "cem_warm")``): CEM started from the
  previous step's plan shifted by one step; :class:`ResetPlannerOnInit` forgets that plan
  when an episode starts (:mod:`.warm_cem`);
- :mod:`.episodes`: seeded episodes in the real environments, their scores and the
  yardsticks (imported on use: it loads gymnasium and mpe2);
- :mod:`.lunar_lander_oracle`: a diagnostic, not a world model: gymnasium's LunarLander
  simulation with the planning interface of one, to plan with perfect dynamics
  (imported on use).

Which reward, termination, real environment and scores an environment uses is declared in
the environment registry, :mod:`torchrl_bv.environments`.
"""

from torchrl_bv.envs.lunar_lander import (
    LunarLanderReward,
    LunarLanderTermination,
    lunar_lander_engines_off,
    lunar_lander_fuel,
    lunar_lander_outcome,
    lunar_lander_shaping,
    lunar_lander_still,
)
from torchrl_bv.envs.model_env import ModelEnv, RewardFn, TerminationFn
from torchrl_bv.envs.mpc import (
    PLANNERS,
    MPCPolicy,
    PlannedReturn,
    check_planner_options,
    make_planner,
)
from torchrl_bv.envs.pursuit import CAPTURE_RADIUS, PursuitReward, prey_distances
from torchrl_bv.envs.warm_cem import ResetPlannerOnInit, WarmCEMPlanner

__all__ = [
    "CAPTURE_RADIUS",
    "LunarLanderReward",
    "LunarLanderTermination",
    "MPCPolicy",
    "ModelEnv",
    "PLANNERS",
    "PlannedReturn",
    "PursuitReward",
    "ResetPlannerOnInit",
    "RewardFn",
    "TerminationFn",
    "WarmCEMPlanner",
    "check_planner_options",
    "lunar_lander_engines_off",
    "lunar_lander_fuel",
    "lunar_lander_outcome",
    "lunar_lander_shaping",
    "lunar_lander_still",
    "make_planner",
    "prey_distances",
]
