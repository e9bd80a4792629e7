"""LunarLander-v3's reward and termination computed from the state, for imagined rollouts.

gymnasium's ``LunarLander-v3`` (continuous) pays, per step,

    shaping(s) = -100 |(x, y)| - 100 |(vx, vy)| - 100 |angle| + 10 leg_1 + 10 leg_2
    r = shaping(s') - shaping(s) - 0.3 m_power(a) - 0.03 s_power(a)

with the throttles ``m_power = (clip(a_0, 0, 1) + 1) / 2`` when ``a_0 > 0`` (else 0) and
``s_power = clip(|a_1|, 0.5, 1)`` when ``|a_1| > 0.5`` (else 0), the action first clipped to
[-1, 1]. An episode ends with ``r = -100`` when the lander's body touches the ground
(``game_over``) or ``|x| >= 1``, and with ``r = +100`` when Box2D puts the body to sleep.

What is equal and what is not (``tests/test_envs_lunar_lander.py`` checks it on recorded
transitions):

- **equal**: the shaping and fuel terms of every non-terminal step (to float32 rounding,
  about 1e-5), the out-of-bounds termination ``|x'| >= 1`` and its -100;
- **crash, approximated**: gymnasium ends the episode on a contact of the body with the
  ground, which the state does not show. Here the body is taken to touch the ground when
  its lowest corner (the hull polygon rotated by the angle) is less than
  ``contact_margin`` above the landing pad's height. Over the pad (where the ground is flat
  at that height) every recorded crash is found on gymnasium's terminal step, and often
  one or two steps before it (Box2D begins a contact at the start of the step after the
  overlap, and the state shows the overlap). The
  terrain beside the pad is random, so there a descent below the pad's height counts as
  a crash even over lower ground, and a crash into higher ground is missed (most crashes
  of a random pilot, which touch down away from the pad);
- **coming to rest, approximated**: gymnasium pays +100 once Box2D lets the body sleep,
  after half a second below its sleep tolerances; here the lander is at rest as soon as a
  leg touches the ground and every speed (``vx``, ``vy`` and the angular velocity, in the
  observation's units) is at most ``rest_speed``: earlier than gymnasium, without the
  timer the state does not hold. A recorded sleeping lander (speeds exactly 0) is at rest.
  **The engines must be off** on that step (``a_0 <= 0`` and ``|a_1| <= 0.5``, when the
  transition's action is known): every firing of an engine wakes the body in gymnasium
  (its impulses are applied with ``wake=True``), so a lander that keeps firing never
  sleeps and never gets the +100. Without this condition a planner, whose imagined episode
  ended at rest, was free to fire the side engines at random while standing still, and the
  real episode timed out (``benchmarks/bench_landing.py``, issue #19).

As in gymnasium, coming to rest takes precedence over a crash.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_bv._checks import is_real
from torchrl_bv.data.keys import KEYS

__all__ = [
    "LUNAR_LANDER_PAD_HALF_WIDTH",
    "LunarLanderReward",
    "LunarLanderTermination",
    "lunar_lander_engines_off",
    "lunar_lander_fuel",
    "lunar_lander_outcome",
    "lunar_lander_shaping",
    "lunar_lander_still",
]

# gymnasium.envs.box2d.lunar_lander constants, in the observation's units.
_SCALE = 30.0
_HALF_HEIGHT = 400 / _SCALE / 2  # y_obs = (pos.y - pad_y - LEG_DOWN / SCALE) / _HALF_HEIGHT
_LEG_DOWN = 18 / _SCALE
_HULL = ((-14, 17), (-17, 0), (-17, -10), (17, -10), (17, 0), (14, 17))  # LANDER_POLY, pixels
#: Half-width of the landing pad in the observation's x (between the two flags).
LUNAR_LANDER_PAD_HALF_WIDTH = 0.2
TERMINAL_REWARD = 100.0


def lunar_lander_shaping(observation: torch.Tensor) -> torch.Tensor:
    """The shaping potential of gymnasium of an observation ``[*B, 8]``, shape ``[*B]``.

    Examples:
        >>> s = torch.tensor([0.3, 0.4, 0.0, -0.5, 0.1, 0.0, 1.0, 0.0])
        >>> round(lunar_lander_shaping(s).item(), 4)  # -100*0.5 - 100*0.5 - 100*0.1 + 10
        -100.0
    """
    x, y, vx, vy, angle = observation[..., :5].unbind(-1)
    legs = observation[..., 6] + observation[..., 7]
    return (
        -100.0 * torch.sqrt(x * x + y * y)
        - 100.0 * torch.sqrt(vx * vx + vy * vy)
        - 100.0 * angle.abs()
        + 10.0 * legs
    )


def lunar_lander_fuel(action: torch.Tensor) -> torch.Tensor:
    """Fuel cost ``0.3 m_power + 0.03 s_power`` of actions ``[*B, 2]`` (gymnasium's), ``[*B]``.

    Examples:
        >>> lunar_lander_fuel(torch.tensor([[1.0, 0.0], [0.0, -0.7], [-1.0, 0.4]]))
        tensor([0.3000, 0.0210, 0.0000])
    """
    a = action.clamp(-1.0, 1.0)
    main, side = a[..., 0], a[..., 1].abs()
    m_power = torch.where(main > 0, (main.clamp(0.0, 1.0) + 1.0) * 0.5, torch.zeros_like(main))
    s_power = torch.where(side > 0.5, side.clamp(0.5, 1.0), torch.zeros_like(side))
    return 0.3 * m_power + 0.03 * s_power


def lunar_lander_engines_off(action: torch.Tensor) -> torch.Tensor:
    """``[*B]`` bool: actions ``[*B, 2]`` that fire no engine (``a_0 <= 0``, ``|a_1| <= 0.5``).

    gymnasium fires the main engine for ``a_0 > 0`` and a side engine for ``|a_1| > 0.5``
    (the action clipped to [-1, 1]), and every firing wakes the lander's body.

    Examples:
        >>> lunar_lander_engines_off(torch.tensor([[0.0, 0.5], [0.1, 0.0], [-1.0, -0.6]]))
        tensor([ True, False, False])
    """
    a = action.clamp(-1.0, 1.0)
    return (a[..., 0] <= 0) & (a[..., 1].abs() <= 0.5)


def lunar_lander_still(observation: torch.Tensor, *, rest_speed: float = 0.01) -> torch.Tensor:
    """``[*B]`` bool: a leg down and every speed (``vx``, ``vy``, spin) at most ``rest_speed``.

    Examples:
        >>> still = torch.tensor([0.0, 0.0, 0.005, 0.0, 0.0, -0.01, 0.0, 1.0])
        >>> lunar_lander_still(torch.stack([still, still.clone().fill_(0.0)])).tolist()
        [True, False]
    """
    vx, vy, spin = observation[..., 2], observation[..., 3], observation[..., 5]
    speed = torch.maximum(torch.maximum(vx.abs(), vy.abs()), spin.abs())
    leg_down = (observation[..., 6] > 0.5) | (observation[..., 7] > 0.5)
    return leg_down & (speed <= rest_speed)


def lunar_lander_outcome(
    observation: torch.Tensor,
    action: torch.Tensor | None = None,
    *,
    rest_speed: float = 0.01,
    contact_margin: float = 0.01,
) -> dict[str, torch.Tensor]:
    """Which terminal condition a (next) observation ``[*B, 8]`` meets, each ``[*B]`` bool.

    Returns ``out_of_bounds`` (``|x| >= 1``), ``crashed`` (the body's lowest corner less
    than ``contact_margin`` above the pad's height, see the module docstring) and
    ``at_rest`` (a leg down, every speed at most ``rest_speed`` and, when the step's
    ``action`` ``[*B, 2]`` is given, no engine fired: :func:`lunar_lander_engines_off`).

    Examples:
        >>> landed = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0])
        >>> hull_down = torch.tensor([0.0, -0.05, 0.0, -0.2, 0.0, 0.0, 1.0, 1.0])
        >>> outcome = lunar_lander_outcome(torch.stack([landed, hull_down]))
        >>> {k: v.tolist() for k, v in outcome.items()}
        {'out_of_bounds': [False, False], 'crashed': [False, True], 'at_rest': [True, False]}
        >>> side_engine = torch.tensor([[0.0, 0.8], [0.0, 0.0]])
        >>> lunar_lander_outcome(torch.stack([landed, landed]), side_engine)["at_rest"].tolist()
        [False, True]
    """
    x, y, vx, vy, angle, spin = observation[..., :6].unbind(-1)
    hull = _hull(observation.dtype, observation.device)
    # height of each hull corner above the body's centre: (px, py) rotated by the angle
    corner_dy = torch.stack([torch.sin(angle), torch.cos(angle)], -1) @ hull
    height_above_pad = y * _HALF_HEIGHT + _LEG_DOWN + corner_dy.amin(-1)
    at_rest = lunar_lander_still(observation, rest_speed=rest_speed)
    if action is not None:
        at_rest = at_rest & lunar_lander_engines_off(action)
    return {
        "out_of_bounds": x.abs() >= 1.0,
        "crashed": height_above_pad < contact_margin,
        "at_rest": at_rest,
    }


_HULLS: dict[tuple[torch.dtype, torch.device], torch.Tensor] = {}


def _hull(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """The hull's corners as a ``[2, 6]`` matrix ``(px, py)`` in metres, cached per dtype."""
    key = (dtype, device)
    if key not in _HULLS:
        _HULLS[key] = torch.tensor(_HULL, dtype=dtype, device=device).T / _SCALE
    return _HULLS[key]


def _check_nonnegative(name: str, value: float) -> float:
    if not is_real(value) or not value >= 0:
        raise ValueError(f"{name} must be a number >= 0, got {value!r}.")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}.")
    return float(value)


class _FromState(nn.Module):
    """Keys and outcome options shared by the reward and the termination."""

    def __init__(
        self,
        *,
        observation_key: NestedKey,
        action_key: NestedKey,
        rest_speed: float,
        contact_margin: float,
    ) -> None:
        super().__init__()
        self.observation_key = observation_key
        self.action_key = action_key
        self.rest_speed = _check_nonnegative("rest_speed", rest_speed)
        self.contact_margin = _check_nonnegative("contact_margin", contact_margin)

    def outcome(self, transition: TensorDictBase) -> dict[str, torch.Tensor]:
        """:func:`lunar_lander_outcome` of the transition's next observation and action."""
        return lunar_lander_outcome(
            transition.get(("next", self.observation_key)),
            transition.get(self.action_key, None),
            rest_speed=self.rest_speed,
            contact_margin=self.contact_margin,
        )


#: Where :class:`LunarLanderTermination` writes the outcome it decided on (in ``"next"``).
OUTCOME_KEYS = ("out_of_bounds", "crashed", "at_rest")
#: Where it writes whether a still lander was woken by an engine (in ``"next"``).
WOKEN_KEY = "woken"


class LunarLanderTermination(_FromState):
    """Terminated when out of bounds, crashed or at rest (:func:`lunar_lander_outcome`).

    A :data:`~torchrl_bv.envs.TerminationFn` for :class:`~torchrl_bv.envs.ModelEnv`.

    **Woken** (``end_when_woken=True``, the default): a transition that fires an engine
    from a still lander (:func:`lunar_lander_still` of the *current* observation) also ends
    the imagined episode, without the rest's +100 (:class:`LunarLanderReward` pays it no
    bonus: it is not at rest). gymnasium pays the +100 only after half a second of rest
    without a firing (each firing wakes the body and restarts Box2D's sleep timer), while
    the rest here comes at the first still step. Without this ending a trajectory that
    fires at a still lander and is still again a few steps later earned the same +100 as
    one that does not fire, so a planner's first action at rest was free; it fired the
    side engines at random, and the real lander stood awake until the episode timed out
    (``benchmarks/bench_landing.py``, issue #19).

    Keyword Args:
        observation_key (NestedKey): defaults to ``"observation"``.
        action_key (NestedKey): defaults to ``"action"`` (a lander firing an engine is not
            at rest; a transition without it is judged on the state alone).
        rest_speed (float): largest speed of a lander at rest. Defaults to ``0.01``.
        contact_margin (float): height of the hull above the pad counted as contact.
            Defaults to ``0.01`` (Box2D's polygon skin).
        end_when_woken (bool): end a transition that fires an engine from a still lander
            (see above). Defaults to ``True``.

    Examples:
        >>> from tensordict import TensorDict
        >>> s = torch.zeros(2, 8); s2 = torch.zeros(2, 8); s2[0, 0] = 1.2; s2[1, 1] = 0.5
        >>> t = TensorDict(observation=s, action=torch.zeros(2, 2), batch_size=[2])
        >>> t["next", "observation"] = s2
        >>> LunarLanderTermination()(t).squeeze(-1).tolist()
        [True, False]

        A still lander that fires its side engine is woken:

        >>> still = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0]]).expand(2, 8)
        >>> t = TensorDict(observation=still, action=torch.tensor([[0.0, 1.0], [0.0, 0.0]]),
        ...                batch_size=[2])
        >>> t["next", "observation"] = still
        >>> LunarLanderTermination()(t).squeeze(-1).tolist(), t["next", "woken"].tolist()
        ([True, True], [True, False])
        >>> [round(r, 4) for r in LunarLanderReward()(t).squeeze(-1).tolist()]  # woken: fuel
        [-0.03, 100.0]
    """

    def __init__(
        self,
        *,
        observation_key: NestedKey = KEYS.observation,
        action_key: NestedKey = KEYS.action,
        rest_speed: float = 0.01,
        contact_margin: float = 0.01,
        end_when_woken: bool = True,
    ) -> None:
        super().__init__(
            observation_key=observation_key,
            action_key=action_key,
            rest_speed=rest_speed,
            contact_margin=contact_margin,
        )
        if not isinstance(end_when_woken, bool):
            raise ValueError(f"end_when_woken must be a bool, got {end_when_woken!r}.")
        self.end_when_woken = end_when_woken

    def forward(self, transition: TensorDictBase) -> torch.Tensor:
        """``[*B, 1]`` bool: the transition ends the episode.

        Also writes the three flags of :func:`lunar_lander_outcome` into ``transition``
        (``("next", "out_of_bounds")``, ...), so that :class:`LunarLanderReward`, called
        after it by :class:`~torchrl_bv.envs.ModelEnv`, pays for the same outcome, and
        ``("next", "woken")`` (always false with ``end_when_woken=False``).
        """
        outcome = self.outcome(transition)
        for name in OUTCOME_KEYS:
            transition.set(("next", name), outcome[name])
        ended = outcome["out_of_bounds"] | outcome["crashed"] | outcome["at_rest"]
        action = transition.get(self.action_key, None)
        if self.end_when_woken and action is not None:
            still = lunar_lander_still(
                transition.get(self.observation_key), rest_speed=self.rest_speed
            )
            woken = still & ~lunar_lander_engines_off(action)
            ended = ended | woken
        else:
            woken = torch.zeros_like(ended)
        transition.set(("next", WOKEN_KEY), woken)
        return ended.unsqueeze(-1)


class LunarLanderReward(_FromState):
    """gymnasium's LunarLander-v3 reward from ``(s, a, s')`` (see the module docstring).

    ``shaping(s') - shaping(s) - fuel(a)``, replaced by -100 (out of bounds, crashed) or +100
    (at rest, which takes precedence) on a terminal step, as in gymnasium. A
    :data:`~torchrl_bv.envs.RewardFn` for :class:`~torchrl_bv.envs.ModelEnv`. The terminal
    outcome is the one :class:`LunarLanderTermination` wrote into the transition when it
    ran first (so reward and termination agree), else computed with this module's options.

    Keyword Args:
        observation_key (NestedKey): defaults to ``"observation"``.
        action_key (NestedKey): defaults to ``"action"``.
        rest_speed (float): as :class:`LunarLanderTermination`. Defaults to ``0.01``.
        contact_margin (float): as :class:`LunarLanderTermination`. Defaults to ``0.01``.
        terminal_reward (float): the size of the terminal reward. Defaults to ``100.0``
            (gymnasium's).

    Examples:
        >>> from tensordict import TensorDict
        >>> s = torch.tensor([[0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
        >>> s2 = torch.tensor([[0.0, 0.9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
        >>> t = TensorDict(observation=s, action=torch.tensor([[1.0, 0.0]]), batch_size=[1])
        >>> t["next", "observation"] = s2
        >>> LunarLanderReward()(t)  # 10 closer, main engine full: 10 - 0.3
        tensor([[9.7000]])
    """

    def __init__(
        self,
        *,
        observation_key: NestedKey = KEYS.observation,
        action_key: NestedKey = KEYS.action,
        rest_speed: float = 0.01,
        contact_margin: float = 0.01,
        terminal_reward: float = TERMINAL_REWARD,
    ) -> None:
        super().__init__(
            observation_key=observation_key,
            action_key=action_key,
            rest_speed=rest_speed,
            contact_margin=contact_margin,
        )
        self.terminal_reward = _check_nonnegative("terminal_reward", terminal_reward)

    def forward(self, transition: TensorDictBase) -> torch.Tensor:
        """``[*B, 1]``: the reward of each transition."""
        obs = transition.get(self.observation_key)
        next_obs = transition.get(("next", self.observation_key))
        reward = (
            lunar_lander_shaping(next_obs)
            - lunar_lander_shaping(obs)
            - lunar_lander_fuel(transition.get(self.action_key).to(obs.dtype))
        )
        written = [transition.get(("next", name), None) for name in OUTCOME_KEYS]
        if any(flag is None for flag in written):
            outcome = self.outcome(transition)
        else:  # the termination's verdict (LunarLanderTermination ran first)
            outcome = dict(zip(OUTCOME_KEYS, written))
        failed = outcome["out_of_bounds"] | outcome["crashed"]
        reward = torch.where(failed, torch.full_like(reward, -self.terminal_reward), reward)
        reward = torch.where(
            outcome["at_rest"], torch.full_like(reward, self.terminal_reward), reward
        )
        return reward.unsqueeze(-1)
