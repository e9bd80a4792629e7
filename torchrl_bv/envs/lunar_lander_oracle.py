"""A diagnostic "perfect model" of LunarLander: gymnasium's own Box2D simulation, batched.

**Not a world model.** :class:`LunarLanderOracle` has the planning interface of a world
model (``predict(observation, action) -> (next observation, scale)``, one group, what
:class:`~torchrl_bv.envs.ModelEnv` calls), but its prediction is no learned guess: every
row of the batch is stepped by its own copy of gymnasium's ``LunarLander-v3``
(continuous) built on the episode's terrain (``reset(seed=...)`` with the episode's seed).
Planning with it separates what the planner can do (with perfect dynamics) from what a
learned model gets wrong (``benchmarks/bench_landing.py``, issue #19).

Where a row's state comes from, before its copy steps with the row's action:

- **continuation**: a row equal to the copy's last prediction (an imagined trajectory's
  next step) continues that copy's simulation, hidden state and all (legs, contacts,
  Box2D's warm-start impulses and sleep timer);
- **the real environment** (``source``, optional): a row equal to the followed real
  environment's current observation gets the real bodies' full state (lander and legs:
  position, angle, linear and angular velocity; the leg contact flags; the shaping of
  gymnasium's reward). This is the planning root of :class:`~torchrl_bv.envs.MPCPolicy`;
- **the observation alone**: any other row (a root without ``source``) is mapped to body
  states: the lander's from the observation exactly (the inverse of gymnasium's affine
  map, to float32 rounding), the legs', which the observation cannot tell, rigidly
  attached at the joint angles where the leg motors hold them in flight
  (:func:`settled_joint_angles`; they get there in the first ~25 steps of an episode and
  leave only when pressed against the ground).

What stays hidden either way: Box2D's warm-start impulses of the joints and contacts and
the sleep timer (so an imagined lander falls asleep, gymnasium's +100, at the earliest half
a second after its root; the registry's :class:`~torchrl_bv.envs.LunarLanderReward` pays
for coming to rest from the state instead). After a row's state is set, the copy's new
contacts are found at once (Box2D would find them one step late after a teleport).

The engines' random dispersion: ``dispersion=False`` (the default) makes every copy
deterministic with the dispersion's mean (0: the impulse at its nominal point);
``dispersion=True`` draws it as gymnasium does, from each copy's own generator.
``tests/test_envs_lunar_lander_oracle.py`` measures the one-step gaps to the recorded next
observation on noisy heuristic landings and random flights: from the real state with the
real engine draws, below 1e-6 (float32 rounding) with gymnasium's reward and termination,
on every step but the one the real lander falls asleep on; the mean dispersion alone (the
engines' noise: up to +-50% of the main engine's impulse) moves it by a median of 1e-4 to
5e-3 and at most ~0.05; the observation-only map, in flight once the legs have settled, by
less than 1e-4 (in the first ~25 steps by ~1e-3, and with a leg pressed on the ground by
~0.05: the legs' hidden angles).

:attr:`~LunarLanderOracle.last_reward` and :attr:`~LunarLanderOracle.last_terminated` hold
gymnasium's own reward and termination of the last prediction; :class:`OracleReward` and
:class:`OracleTermination` hand them to a :class:`~torchrl_bv.envs.ModelEnv` (planning
with the environment's true reward instead of the registry's reward from states).

Examples:
    >>> import torch
    >>> from torchrl_bv.envs import LunarLanderReward, LunarLanderTermination, ModelEnv
    >>> from torchrl_bv.envs.episodes import make_lunar_lander
    >>> real = make_lunar_lander()
    >>> start = real.reset(seed=1000)
    >>> oracle = LunarLanderOracle(seed=1000, source=real)
    >>> action = torch.tensor([0.5, -0.8])
    >>> predicted, scale = oracle.predict(start["observation"], action)
    >>> stepped = real.step(start.clone().set("action", action))["next", "observation"]
    >>> bool((predicted - stepped).abs().max() < 0.05), torch.equal(predicted, stepped)
    (True, False)
    >>> exact = LunarLanderOracle(seed=1000, source=real, dispersion=True)
    >>> start = real.reset(seed=1000)
    >>> exact.copy_generator(real)  # the real engines' next draws
    >>> predicted, _ = exact.predict(start["observation"], action)
    >>> torch.equal(predicted, real.step(start.set("action", action))["next", "observation"])
    True
    >>> dream = ModelEnv(oracle, LunarLanderReward(), LunarLanderTermination(),
    ...                  action_bounds=(-1.0, 1.0))
    >>> rollout = dream.rollout(5, tensordict=dream.reset(start.select("observation")),
    ...                         auto_reset=False)
    >>> rollout["next", "observation"].shape
    torch.Size([5, 8])
    >>> real.close()
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_bv.data.keys import KEYS

__all__ = ["LunarLanderOracle", "OracleReward", "OracleTermination"]

OBSERVATION_DIM = 8
ACTION_DIM = 2


def _gym_lander() -> Any:
    """The gymnasium LunarLander module (imported on use: it loads Box2D)."""
    from gymnasium.envs.box2d import lunar_lander

    return lunar_lander


class _MeanDispersion:
    """Stands in for a copy's ``np_random``: ``uniform(low, high)`` is its mean, always."""

    @staticmethod
    def uniform(low: float = 0.0, high: float = 1.0, size: Any = None) -> float:
        return 0.5 * (low + high)


def _unwrapped(env: Any) -> Any:
    """The gymnasium ``LunarLander`` inside a torchrl ``GymEnv`` or a gymnasium wrapper."""
    inner = getattr(env, "_env", env)  # torchrl's GymEnv keeps the gymnasium env there
    inner = getattr(inner, "unwrapped", inner)
    if not isinstance(inner, _gym_lander().LunarLander):
        raise ValueError(
            f"source: expected a LunarLander environment (torchrl GymEnv or gymnasium), "
            f"got {type(env).__name__}."
        )
    return inner


def _terrain(env: Any) -> tuple:
    """The ground's edges of a reset LunarLander (what its seed decides)."""
    return tuple(tuple(f.shape.vertices) for f in env.moon.fixtures)


def _state(env: Any) -> list[float]:
    """The gymnasium observation of a LunarLander's bodies as Python floats (its formula)."""
    ll = _gym_lander()
    lander = env.lander
    pos, vel = lander.position, lander.linearVelocity
    half_w, half_h = ll.VIEWPORT_W / ll.SCALE / 2, ll.VIEWPORT_H / ll.SCALE / 2
    return [
        (pos.x - half_w) / half_w,
        (pos.y - (env.helipad_y + ll.LEG_DOWN / ll.SCALE)) / half_h,
        vel.x * half_w / ll.FPS,
        vel.y * half_h / ll.FPS,
        lander.angle,
        20.0 * lander.angularVelocity / ll.FPS,
        1.0 if env.legs[0].ground_contact else 0.0,
        1.0 if env.legs[1].ground_contact else 0.0,
    ]


def observe(env: Any) -> np.ndarray:
    """The gymnasium observation of a LunarLander's current bodies (its ``step``'s formula).

    Examples:
        >>> import gymnasium as gym
        >>> env = gym.make("LunarLander-v3", continuous=True)
        >>> obs, _ = env.reset(seed=0)
        >>> bool((observe(env.unwrapped) == obs).all())
        True
        >>> env.close()
    """
    return np.array(_state(env), dtype=np.float32)


@functools.cache
def settled_joint_angles() -> tuple[float, float]:
    """The legs' joint angles in flight, where their motors hold them against the limits.

    Measured once: a lander falling without thrust for 40 steps (the legs reach their
    limits ``0.4`` and ``-0.4`` within ~25 steps and stay there, thrust or not, until
    pressed against the ground). Box2D's soft limits leave them slightly inside, by up to
    ~0.005 rad depending on the flight (here about ``0.3956`` and ``-0.3998``); that
    difference moves a one-step prediction by less than 1e-4.

    Examples:
        >>> left, right = settled_joint_angles()
        >>> round(left, 2), round(right, 2)
        (0.4, -0.4)
    """
    import gymnasium as gym

    env = gym.make("LunarLander-v3", continuous=True).unwrapped
    env.reset(seed=0)
    for _ in range(40):
        env.step(np.zeros(2))
    assert not (env.legs[0].ground_contact or env.legs[1].ground_contact)
    angles = (float(env.legs[0].joint.angle), float(env.legs[1].joint.angle))
    env.close()
    return angles


def _step(env: Any, action: np.ndarray) -> tuple[list[float], float, bool]:
    """The gymnasium ``LunarLander.step`` (continuous, no wind, no rendering), lean.

    The same floating-point operations in the same order as gymnasium's ``step`` (so the
    same impulses reach Box2D and the same observation, reward and termination come out;
    the tests compare it with ``step`` bitwise), without its NumPy scalar overhead:
    ``(observation as floats, reward, terminated)``.
    """
    ll = _gym_lander()
    a0 = min(max(float(action[0]), -1.0), 1.0)
    a1 = min(max(float(action[1]), -1.0), 1.0)
    lander = env.lander
    tip0, tip1 = math.sin(lander.angle), math.cos(lander.angle)
    side0, side1 = -tip1, tip0
    rng = env.np_random
    d0, d1 = (rng.uniform(-1.0, +1.0) / ll.SCALE for _ in range(2))
    m_power = 0.0
    if a0 > 0.0:
        m_power = (min(max(a0, 0.0), 1.0) + 1.0) * 0.5
        ox = tip0 * (ll.MAIN_ENGINE_Y_LOCATION / ll.SCALE + 2 * d0) + side0 * d1
        oy = -tip1 * (ll.MAIN_ENGINE_Y_LOCATION / ll.SCALE + 2 * d0) - side1 * d1
        pos = lander.position
        impulse = (-ox * ll.MAIN_ENGINE_POWER * m_power, -oy * ll.MAIN_ENGINE_POWER * m_power)
        lander.ApplyLinearImpulse(impulse, (pos[0] + ox, pos[1] + oy), True)
    s_power = 0.0
    if abs(a1) > 0.5:
        direction = 1.0 if a1 > 0 else -1.0
        s_power = min(max(abs(a1), 0.5), 1.0)
        ox = tip0 * d0 + side0 * (3 * d1 + direction * ll.SIDE_ENGINE_AWAY / ll.SCALE)
        oy = -tip1 * d0 - side1 * (3 * d1 + direction * ll.SIDE_ENGINE_AWAY / ll.SCALE)
        pos = lander.position
        at = (
            pos[0] + ox - tip0 * 17 / ll.SCALE,
            pos[1] + oy + tip1 * ll.SIDE_ENGINE_HEIGHT / ll.SCALE,
        )
        impulse = (-ox * ll.SIDE_ENGINE_POWER * s_power, -oy * ll.SIDE_ENGINE_POWER * s_power)
        lander.ApplyLinearImpulse(impulse, at, True)
    env.world.Step(1.0 / ll.FPS, 6 * 30, 2 * 30)
    state = _state(env)
    shaping = _shaping(state)
    reward = 0.0 if env.prev_shaping is None else shaping - env.prev_shaping
    env.prev_shaping = shaping
    reward -= m_power * 0.30
    reward -= s_power * 0.03
    terminated = False
    if env.game_over or abs(state[0]) >= 1.0:
        terminated, reward = True, -100.0
    if not lander.awake:
        terminated, reward = True, +100.0
    return state, reward, terminated


def _restart(body: Any) -> None:
    """Wakes ``body`` with its sleep timer at zero (Box2D resets it only when waking a sleeper)."""
    body.awake = False
    body.awake = True


def _shaping(state: Any) -> float:
    """The gymnasium shaping potential of an observation (its reward's formula)."""
    s = [float(v) for v in state]
    return (
        -100 * math.sqrt(s[0] * s[0] + s[1] * s[1])
        - 100 * math.sqrt(s[2] * s[2] + s[3] * s[3])
        - 100 * abs(s[4])
        + 10 * s[6]
        + 10 * s[7]
    )


class LunarLanderOracle(nn.Module):
    """The gymnasium LunarLander simulation as a batched "world model", for diagnosis.

    See the module docstring: each row of a :meth:`predict` batch is stepped by its own
    copy of ``LunarLander-v3`` (continuous) on the terrain of ``seed``; rows continue their
    copy's simulation, copy the followed real environment's state, or are mapped from the
    observation. A :class:`~torchrl_bv.envs.ModelEnv` plans with it like with a
    :class:`~torchrl_bv.modules.GaussianWorldModel` (its ``scale`` is zero: a sampled step
    is the same step). It has no parameters and cannot be trained.

    Args:
        seed (int): the reset seed of the episode whose terrain the copies are built on
            (the real environment's ``reset(seed=seed)``); :meth:`reset` changes it.

    Keyword Args:
        source (EnvBase, optional): the real environment (torchrl ``GymEnv`` or gymnasium
            ``LunarLander``) whose current full state a row equal to its observation takes
            (:meth:`follow`). It must have been reset with ``seed``.
        dispersion (bool): draw the engines' random dispersion as gymnasium does (each
            copy from its own generator) instead of using its mean. Defaults to ``False``.
        dtype (torch.dtype): the dtype of the predictions (and of a ModelEnv on it).
            Defaults to ``torch.float32`` (the real observation's).

    Attributes:
        last_reward (Tensor): ``[*B, 1]``, gymnasium's reward of the last prediction's rows
            (from the copy's own shaping, so a row mapped from an observation pays from
            that observation's shaping).
        last_terminated (Tensor): ``[*B, 1]`` bool, gymnasium's termination of those rows
            (the body touched the ground, ``|x| >= 1``, or the lander fell asleep).
        counts (dict): rows predicted so far by where their state came from:
            ``continued``, ``source``, ``observation``.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of a :class:`~torchrl_bv.envs.ModelEnv` transition the oracle is read with.

        Attributes:
            observation (NestedKey): defaults to ``"observation"``.
            action (NestedKey): defaults to ``"action"``.
        """

        observation: NestedKey = KEYS.observation
        action: NestedKey = KEYS.action

    observation_dim = OBSERVATION_DIM
    action_dim = ACTION_DIM
    n_agents = None
    group = None
    num_columns = 1
    discrete_actions = False

    def __init__(
        self,
        seed: int,
        *,
        source: Any = None,
        dispersion: bool = False,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        if not isinstance(dispersion, bool):
            raise ValueError(f"dispersion: expected true or false, got {dispersion!r}.")
        self.register_buffer("_anchor", torch.zeros((), dtype=dtype), persistent=False)
        self._tensor_keys = self._AcceptedKeys()
        self.dispersion = dispersion
        self._copies: list[Any] = []
        self._fresh: list[bool] = []  # copies reset on the current terrain
        self._last = np.full((0, OBSERVATION_DIM), np.nan, dtype=np.float32)
        self._source: Any = None
        self._source_moon: Any = None
        self.counts = {"continued": 0, "source": 0, "observation": 0}
        self.last_reward = torch.zeros(0, 1, dtype=dtype)
        self.last_terminated = torch.zeros(0, 1, dtype=torch.bool)
        self.reset(seed)
        if source is not None:
            self.follow(source)

    # ------------------------------------------------------------ interface
    @property
    def tensor_keys(self) -> _AcceptedKeys:
        """The observation and action keys (the dataset layout's)."""
        return self._tensor_keys

    def submodels(self) -> list[LunarLanderOracle]:
        """``[self]``: one group, as :class:`~torchrl_bv.envs.ModelEnv` requires."""
        return [self]

    @property
    def seed(self) -> int:
        """The reset seed whose terrain the copies are built on."""
        return self._seed

    def reset(self, seed: int) -> LunarLanderOracle:
        """Rebuilds the copies (on first use) on the terrain of ``seed``; returns ``self``."""
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"seed: expected an integer, got {seed!r}.")
        self._seed = seed
        self._fresh = [False] * len(self._copies)
        self._last[:] = np.nan
        self._terrain: tuple | None = None
        self._source_moon = None
        return self

    def follow(self, source: Any) -> LunarLanderOracle:
        """Rows equal to ``source``'s current observation take its full state; returns ``self``.

        ``None`` stops following. ``source`` must be reset with the oracle's seed (its
        terrain is checked at the next prediction).
        """
        self._source = None if source is None else _unwrapped(source)
        self._source_moon = None
        return self

    def copy_generator(self, source: Any, rows: int = 1) -> None:
        """Copies ``0 .. rows-1`` draw ``source``'s next engine dispersion (``dispersion=True``).

        With it, a prediction from ``source``'s state reproduces ``source``'s next step
        bitwise (the test of the state map). The copies' generators then go on from there.
        """
        if not self.dispersion:
            raise ValueError("copy_generator: the oracle was built with dispersion=False.")
        generator = _unwrapped(source).np_random
        for index in range(rows):
            self._copy(index).np_random = copy.deepcopy(generator)

    # ------------------------------------------------------------- copies
    def _copy(self, index: int) -> Any:
        """Copy ``index``, reset on the current terrain."""
        while len(self._copies) <= index:
            import gymnasium as gym

            self._copies.append(gym.make("LunarLander-v3", continuous=True).unwrapped)
            self._fresh.append(False)
        env = self._copies[index]
        if not self._fresh[index]:
            env.reset(seed=self._seed)
            if self._terrain is None:
                self._terrain = _terrain(env)
            # the engines' dispersion: its mean, or each copy's own draws
            env.np_random = (
                np.random.default_rng((self._seed, index)) if self.dispersion else _MeanDispersion()
            )
            self._fresh[index] = True
        return env

    def _check_source(self) -> None:
        source = self._source
        if source.moon is self._source_moon:
            return
        self._copy(0)
        if _terrain(source) != self._terrain:
            raise ValueError(
                f"source: its terrain is not that of seed {self._seed}; reset the real "
                "environment with the oracle's seed (or call oracle.reset(seed))."
            )
        self._source_moon = source.moon

    @staticmethod
    def _from_source(env: Any, source: Any) -> None:
        """The full state of ``source``'s bodies into the copy ``env``."""
        for mine, theirs in zip((env.lander, *env.legs), (source.lander, *source.legs)):
            _restart(mine)
            mine.transform = (theirs.position, theirs.angle)
            mine.linearVelocity = theirs.linearVelocity
            mine.angularVelocity = theirs.angularVelocity
        for mine, theirs in zip(env.legs, source.legs):
            mine.ground_contact = theirs.ground_contact
        env.game_over = source.game_over
        env.prev_shaping = source.prev_shaping

    @staticmethod
    def _from_observation(env: Any, state: np.ndarray) -> None:
        """Body states of the observation ``state`` into ``env`` (legs at their limits)."""
        ll = _gym_lander()
        half_w, half_h = ll.VIEWPORT_W / ll.SCALE / 2, ll.VIEWPORT_H / ll.SCALE / 2
        s = [float(v) for v in state]
        x = s[0] * half_w + half_w
        y = s[1] * half_h + env.helipad_y + ll.LEG_DOWN / ll.SCALE
        vx, vy = s[2] * ll.FPS / half_w, s[3] * ll.FPS / half_h
        angle, spin = s[4], s[5] * ll.FPS / 20.0
        lander = env.lander
        _restart(lander)
        lander.transform = ((x, y), angle)
        lander.linearVelocity = (vx, vy)
        lander.angularVelocity = spin
        cx, cy = lander.worldCenter
        for i, leg, settled in zip((-1, 1), env.legs, settled_joint_angles()):
            leg_angle = angle + settled + leg.joint.GetReferenceAngle()
            ax, ay = i * ll.LEG_AWAY / ll.SCALE, ll.LEG_DOWN / ll.SCALE  # anchor on the leg
            c, sn = math.cos(leg_angle), math.sin(leg_angle)
            lx, ly = x - (c * ax - sn * ay), y - (sn * ax + c * ay)
            _restart(leg)
            leg.transform = ((lx, ly), leg_angle)
            # rigidly attached: the velocity of that point of the lander
            leg.linearVelocity = (vx - spin * (ly - cy), vy + spin * (lx - cx))
            leg.angularVelocity = spin
            leg.ground_contact = s[6 + (i > 0)] > 0.5
        env.game_over = False
        env.prev_shaping = _shaping(state)

    # ----------------------------------------------------------- stepping
    @torch.no_grad()
    def predict(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(next observation, zero scale)``, each ``[*B, 8]``, from ``[*B, 8]`` and ``[*B, 2]``.

        Also sets :attr:`last_reward` and :attr:`last_terminated` (``[*B, 1]``).
        """
        if observation.shape[-1] != OBSERVATION_DIM or action.shape[-1] != ACTION_DIM:
            raise ValueError(
                f"LunarLanderOracle.predict: expected observations [*B, 8] and actions "
                f"[*B, 2], got {tuple(observation.shape)} and {tuple(action.shape)}."
            )
        batch = torch.broadcast_shapes(observation.shape[:-1], action.shape[:-1])
        obs = observation.expand(*batch, OBSERVATION_DIM).reshape(-1, OBSERVATION_DIM)
        act = action.expand(*batch, ACTION_DIM).reshape(-1, ACTION_DIM)
        obs_np = obs.detach().cpu().to(torch.float32).numpy()
        act_np = act.detach().cpu().to(torch.float64).numpy()
        rows = obs_np.shape[0]
        if self._last.shape[0] != rows:  # another batch: no row continues
            self._last = np.full((rows, OBSERVATION_DIM), np.nan, dtype=np.float32)
        continued = (obs_np == self._last).all(-1)
        from_source = np.zeros(rows, dtype=bool)
        if self._source is not None and not continued.all():
            self._check_source()
            from_source = ~continued & (obs_np == observe(self._source)).all(-1)
        out = np.empty_like(obs_np)
        rewards = np.empty(rows)
        terminated = np.empty(rows, dtype=bool)
        for i in range(rows):
            env = self._copy(i)
            if not continued[i]:
                if from_source[i]:
                    self._from_source(env, self._source)
                else:
                    self._from_observation(env, obs_np[i])
                env.world.contactManager.FindNewContacts()
            out[i], rewards[i], terminated[i] = _step(env, act_np[i])
        self.counts["continued"] += int(continued.sum())
        self.counts["source"] += int(from_source.sum())
        self.counts["observation"] += int(rows - continued.sum() - from_source.sum())
        self._last = out.copy()
        dtype, device = self._anchor.dtype, observation.device
        next_obs = torch.from_numpy(out).to(device=device, dtype=dtype).reshape(*batch, -1)
        self.last_reward = torch.from_numpy(rewards).to(device, dtype).reshape(*batch, 1)
        self.last_terminated = torch.from_numpy(terminated).to(device).reshape(*batch, 1)
        return next_obs, torch.zeros_like(next_obs)

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The predicted next observation (:meth:`predict`'s first output)."""
        return self.predict(observation, action)[0]

    def close(self) -> None:
        """Closes every copy."""
        for env in self._copies:
            env.close()
        self._copies, self._fresh = [], []
        self._last = np.full((0, OBSERVATION_DIM), np.nan, dtype=np.float32)  # nothing continues


class _OracleOutput(nn.Module):
    """The gymnasium own reward or termination of the oracle's last prediction."""

    def __init__(self, oracle: LunarLanderOracle) -> None:
        super().__init__()
        if not isinstance(oracle, LunarLanderOracle):
            raise ValueError(f"oracle: expected a LunarLanderOracle, got {type(oracle).__name__}.")
        self._oracle = [oracle]  # not a submodule

    def _read(self, transition: TensorDictBase, value: torch.Tensor) -> torch.Tensor:
        if value.shape[:-1] != transition.batch_size:
            raise RuntimeError(
                "the oracle's last prediction is not of this transition's batch: call it "
                "right after the oracle's predict (ModelEnv does)."
            )
        return value


class OracleReward(_OracleOutput):
    """A :data:`~torchrl_bv.envs.RewardFn`: gymnasium's reward of the oracle's last step.

    :class:`~torchrl_bv.envs.ModelEnv` calls the reward right after the model's
    prediction of the same transition, so this is the reward gymnasium paid the copy.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.envs import ModelEnv
        >>> oracle = LunarLanderOracle(seed=1000)
        >>> env = ModelEnv(oracle, OracleReward(oracle), OracleTermination(oracle),
        ...                action_bounds=(-1.0, 1.0))
        >>> start = torch.tensor([0.0, 1.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        >>> step = env.rand_step(env.reset(TensorDict(observation=start, batch_size=[])))
        >>> torch.equal(step["next", "reward"], oracle.last_reward)
        True
    """

    def forward(self, transition: TensorDictBase) -> torch.Tensor:
        """``[*B, 1]``: the copies' rewards."""
        return self._read(transition, self._oracle[0].last_reward)


class OracleTermination(_OracleOutput):
    """A :data:`~torchrl_bv.envs.TerminationFn`: gymnasium's termination of the last step."""

    def forward(self, transition: TensorDictBase) -> torch.Tensor:
        """``[*B, 1]`` bool: the copies' terminations."""
        return self._read(transition, self._oracle[0].last_terminated)
