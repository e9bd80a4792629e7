"""Model-predictive control in a real environment with torchrl's planners on a :class:`ModelEnv`."""

from __future__ import annotations

import math
import time

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.modules import CEMPlanner, MPPIPlanner
from torchrl.modules.planners.common import MPCPlannerBase

from torchrl_bv._checks import is_int
from torchrl_bv.envs.model_env import ModelEnv, check_particles

__all__ = ["PLANNERS", "MPCPolicy", "PlannedReturn", "check_planner_options", "make_planner"]

#: Planner names understood by :func:`make_planner` (``cem_warm``: :mod:`.warm_cem`).
PLANNERS = ("cem", "mppi", "cem_warm")


class PlannedReturn(TensorDictModuleBase):
    """MPPI's "advantage" without a value network: each candidate's return over the horizon.

    :class:`~torchrl.modules.MPPIPlanner` weighs its ``top_k`` candidates by
    ``exp(temperature * advantage)`` at the first step of the plan. This module writes, for
    every imagined step, the undiscounted reward-to-go of the candidate (the planner has
    already zeroed the rewards after a candidate's end) **minus the best candidate's
    return**, so the weights are at most 1: the ranking and the normalised weights are those
    of the plain returns, but ``exp`` cannot overflow on returns of a hundred or more (as
    LunarLander's are), which it does in float32 beyond about 88.

    Examples:
        >>> reward = torch.tensor([[1.0, 2.0], [0.0, 5.0]]).unsqueeze(-1)  # [K=2, H=2, 1]
        >>> td = TensorDict({("next", "reward"): reward}, batch_size=[2, 2])
        >>> PlannedReturn()(td)["advantage"].squeeze(-1)  # returns to go 3, 2 and 5, 5
        tensor([[-2., -3.],
                [ 0.,  0.]])
    """

    def __init__(self, reward_key: NestedKey = ("next", "reward")) -> None:
        super().__init__()
        self.reward_key = reward_key
        self.in_keys = [reward_key]
        self.out_keys = ["advantage"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``"advantage"`` (shaped like the reward, ``[*B, K, H, 1]``)."""
        reward = tensordict.get(self.reward_key)
        to_go = reward.flip(-2).cumsum(-2).flip(-2)
        best = to_go[..., :1, :].amax(-3, keepdim=True)
        tensordict.set("advantage", to_go - best)
        return tensordict


def check_planner_options(
    name: str = "cem",
    *,
    horizon: int = 12,
    population: int = 64,
    iterations: int = 3,
    elites: int = 8,
    temperature: float = 1.0,
    particles: int = 1,
    risk_q: float = 1.0,
    **warm: object,
) -> None:
    """Refuses the options that :func:`make_planner` cannot build a planner with.

    The one place these options are checked: :func:`make_planner` calls it, and
    ``torchrl-bv evaluate`` calls it before loading any model (its ``planner.*`` keys).

    Raises:
        ValueError: one line that starts with the option's name, e.g.
            ``"horizon: expected an integer >= 1, got 0."``.

    Examples:
        >>> check_planner_options("cem", horizon=10, population=100, elites=10)
        >>> check_planner_options("cem", population=4, elites=8)
        Traceback (most recent call last):
        ...
        ValueError: elites: expected at most population (4), got 8.
    """
    if name not in PLANNERS:
        raise ValueError(f"name: expected one of {', '.join(PLANNERS)}, got {name!r}.")
    for key, value in (
        ("horizon", horizon),
        ("population", population),
        ("iterations", iterations),
        ("elites", elites),
    ):
        if not is_int(value) or value < 1:
            raise ValueError(f"{key}: expected an integer >= 1, got {value!r}.")
    if elites > population:
        raise ValueError(f"elites: expected at most population ({population}), got {elites}.")
    if (
        isinstance(temperature, bool)
        or not isinstance(temperature, (int, float))
        or not math.isfinite(temperature)
        or temperature <= 0
    ):
        raise ValueError(f"temperature: expected a finite number > 0, got {temperature!r}.")
    check_particles(particles, risk_q)
    _check_warm(name, warm)


def _check_warm(name: str, warm: dict[str, object]) -> None:
    """The options of ``cem_warm`` (:func:`~torchrl_bv.envs.warm_cem.check_warm_options`)."""
    from torchrl_bv.envs.warm_cem import check_warm_options

    check_warm_options(**warm)  # a TypeError names an option no planner takes
    if name != "cem_warm" and warm.get("action_repeat", 1) != 1:
        raise ValueError(
            f"action_repeat: only the cem_warm planner repeats actions, got "
            f"{warm['action_repeat']!r} for {name}."
        )


def make_planner(
    env: ModelEnv,
    name: str = "cem",
    *,
    horizon: int = 12,
    population: int = 64,
    iterations: int = 3,
    elites: int = 8,
    temperature: float = 1.0,
    particles: int | None = None,
    risk_q: float | None = None,
    **warm: object,
) -> MPCPlannerBase:
    """A :class:`~torchrl.modules.CEMPlanner` or :class:`~torchrl.modules.MPPIPlanner` of torchrl.

    Args:
        env (ModelEnv): the imagined environment the planner rolls out.
        name (str): ``"cem"`` or ``"mppi"`` (with :class:`PlannedReturn` as its advantage).

    Keyword Args:
        horizon (int): imagined steps per candidate (torchrl's ``planning_horizon``).
        population (int): candidates per iteration (``num_candidates``).
        iterations (int): refinements of the action distribution (``optim_steps``).
        elites (int): best candidates that refit it (``top_k``), at most ``population``.
        temperature (float): MPPI's inverse temperature on the returns (MPPI only; a
            finite number > 0 either way).
        particles (int, optional): sampled trajectories per candidate (PETS), ``>= 1``;
            ``None`` keeps ``env``'s (:class:`ModelEnv` ``particles``).
        risk_q (float, optional): a candidate scores the mean of its particles' worst
            ``risk_q``-fraction of returns, in ``(0, 1]``; ``None`` keeps ``env``'s.
            When either differs from ``env``'s, the planner rolls out
            ``env.with_particles(particles, risk_q)`` (``planner.env``) and ``env`` is left
            as it is.
        **warm: ``cem_warm``'s options (``action_repeat``, ``fill``, ``reset_std``,
            ``init_std``) of :class:`~torchrl_bv.envs.warm_cem.WarmCEMPlanner`; the other
            planners take ``action_repeat=1`` only.

    Raises:
        ValueError: ``env`` is not a :class:`ModelEnv`, or an option is refused by
            :func:`check_planner_options`.

    Examples:
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> env = ModelEnv(GaussianWorldModel(3, 1, hidden_sizes=(8,)),
        ...                lambda t: -t["next", "observation"].norm(dim=-1, keepdim=True))
        >>> type(make_planner(env, "mppi", horizon=5, population=16, elites=4)).__name__
        'MPPIPlanner'
        >>> pets = make_planner(env, horizon=5, population=16, elites=4, particles=5, risk_q=0.2)
        >>> (pets.env.particles, pets.env.risk_q, env.particles)
        (5, 0.2, 1)
    """
    if not isinstance(env, ModelEnv):
        raise ValueError(f"env must be a ModelEnv, got {type(env).__name__}.")
    check_planner_options(
        name,
        horizon=horizon,
        population=population,
        iterations=iterations,
        elites=elites,
        temperature=temperature,
        **warm,
    )
    if particles is not None or risk_q is not None:
        wanted = (
            env.particles if particles is None else particles,
            env.risk_q if risk_q is None else risk_q,
        )
        check_particles(*wanted)
        if wanted != (env.particles, env.risk_q):
            env = env.with_particles(*wanted)
    reward_key = ("next", env.tensor_keys.reward)
    if name == "cem_warm":
        from torchrl_bv.envs.warm_cem import WarmCEMPlanner

        return WarmCEMPlanner(
            env, horizon, iterations, population, elites, reward_key=reward_key, **warm
        )
    warm.pop("action_repeat", None)  # 1: checked above
    if name == "cem":
        return CEMPlanner(env, horizon, iterations, population, elites, reward_key=reward_key)
    return MPPIPlanner(
        env,
        PlannedReturn(reward_key),
        float(temperature),
        horizon,
        iterations,
        population,
        elites,
        reward_key=reward_key,
    )


class MPCPolicy(TensorDictModuleBase):
    """A planner as the policy of the real environment (torchrl ``rollout`` or ``Collector``).

    Every call plans from the real observation (cast to the world model's dtype and device)
    with the planner's imagined rollouts, and writes the first action of the plan in the
    real environment's layout: a continuous action in the observation's dtype, or for
    discrete actions each agent's move index (the argmax of its planned scores). The
    planner runs under :func:`torch.no_grad`. :attr:`planning_seconds` (wall clock),
    :attr:`planning_cpu_seconds` (this process's CPU time) and :attr:`planning_calls` add up
    the planning; the :class:`ModelEnv`'s counters give the model calls behind them.

    Args:
        planner (MPCPlannerBase): a torchrl planner on a :class:`ModelEnv`, e.g. from
            :func:`make_planner`.

    Keyword Args:
        observation_key (NestedKey, optional): the real observation; defaults to the
            model's observation key.
        action_key (NestedKey, optional): where the real environment reads its action;
            defaults to the model's action key.
        compile (bool, optional): ``True`` runs the planner's imagined steps through
            :func:`torch.compile` (:meth:`ModelEnv.compile`; equal to eager within float32
            rounding, not bitwise), ``False`` runs them eagerly (:meth:`ModelEnv.eager`);
            ``None`` (default) leaves the environment as it is (eager unless compiled).

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> from torchrl_bv.envs import LunarLanderReward, LunarLanderTermination
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(8, 2, hidden_sizes=(16,))
        >>> dream = ModelEnv(model, LunarLanderReward(), LunarLanderTermination(),
        ...                  action_bounds=(-1.0, 1.0))
        >>> policy = MPCPolicy(make_planner(dream, horizon=4, population=8, elites=2))
        >>> real = GymEnv("LunarLander-v3", continuous=True)
        >>> real.rollout(3, policy)["action"].shape
        torch.Size([3, 2])
        >>> policy.planning_calls
        3
        >>> real.close()
    """

    def __init__(
        self,
        planner: MPCPlannerBase,
        *,
        observation_key: NestedKey | None = None,
        action_key: NestedKey | None = None,
        compile: bool | None = None,  # noqa: A002 (torchrl's name for it)
    ) -> None:
        if compile is not None and not isinstance(compile, bool):
            raise ValueError(f"compile must be a bool or None, got {compile!r}.")
        if not isinstance(planner, MPCPlannerBase) or not isinstance(planner.env, ModelEnv):
            raise ValueError(
                "planner must be a torchrl MPCPlannerBase (CEMPlanner, MPPIPlanner) on a "
                f"ModelEnv, got {type(planner).__name__}."
            )
        super().__init__()
        self.planner = planner
        env: ModelEnv = planner.env
        if compile is not None:
            env.compile() if compile else env.eager()
        self.observation_key = env.observation_key if observation_key is None else observation_key
        self.action_key = env.model_action_key if action_key is None else action_key
        self.in_keys = [self.observation_key]
        self.out_keys = [self.action_key]
        self.reset_timing()

    @property
    def env(self) -> ModelEnv:
        """The imagined environment the planner rolls out."""
        return self.planner.env

    def reset_timing(self) -> None:
        """Sets the planning counters (and the model env's call counters) back to zero."""
        self.planning_seconds = 0.0
        self.planning_cpu_seconds = 0.0
        self.planning_calls = 0
        self.env.model_calls = 0
        self.env.model_samples = 0

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Plans from ``tensordict``'s observation and writes the action into it."""
        env = self.env
        real_obs = tensordict.get(self.observation_key)
        start = TensorDict(
            {env.observation_key: real_obs.to(device=env.device, dtype=env.dtype)},
            batch_size=tensordict.batch_size,
            device=env.device,
        )
        begin, begin_cpu = time.perf_counter(), time.process_time()
        action = env.action_spec.project(self.planner.planning(start))
        self.planning_seconds += time.perf_counter() - begin
        self.planning_cpu_seconds += time.process_time() - begin_cpu
        self.planning_calls += 1
        action = env.model_action(action)
        if action.is_floating_point():
            action = action.to(real_obs.dtype)
        tensordict.set(self.action_key, action.to(real_obs.device))
        return tensordict
