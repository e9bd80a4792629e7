"""A competent but human LunarLander pilot, as a TensorDict module.

The control law is gymnasium's ``heuristic`` for the continuous lander (a PD controller
that points the lander towards the pad and holds a hover height proportional to the
horizontal offset). The human part, all seeded and set in :class:`LunarLanderPilotConfig`:

* **reaction delay**: the pilot acts on the observation of ``reaction_delay`` steps ago;
* **noisy inputs**: a slowly drifting error (AR(1) with ``noise_correlation``) plus white
  noise is added to both inputs;
* **saturating inputs**: the command is amplified by ``input_gain`` and clipped to the
  stick range [-1, 1], so corrections are often full deflection;
* **occasional over-correction**: with probability ``overcorrection_prob`` per step the
  pilot starts an over-correction of ``overcorrection_steps`` steps in which the corrective
  part of the command is multiplied by ``overcorrection_gain``.

The pilot's memory (pending observations, drift, over-correction counter) is carried in
the TensorDict under :data:`~torchrl_bv.data.keys.OPERATOR_KEYS` like a recurrent policy's
state: :meth:`LunarLanderPilot.make_tensordict_primer` declares it to the environment and the
``InitTracker`` flag resets it at each episode start. Batched environments are handled in
one vectorised call.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> pilot = LunarLanderPilot(LunarLanderPilotConfig(reaction_delay=2), seed=0)
    >>> start = torch.ones(4, 1, dtype=torch.bool)  # first step of an episode
    >>> td = pilot(TensorDict({"observation": torch.zeros(4, 8), "is_init": start}, [4]))
    >>> td["action"].shape, bool(td["action"].abs().max() <= 1)
    (torch.Size([4, 2]), True)
    >>> td["next", "operator", "history"].shape
    torch.Size([4, 3, 8])
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Unbounded
from torchrl.envs import TensorDictPrimer

from torchrl_bv.data.keys import KEYS, OPERATOR_KEYS

__all__ = ["LunarLanderPilot", "LunarLanderPilotConfig", "PilotState", "heuristic_command"]


class PilotState(NamedTuple):
    """The pilot's memory between steps.

    Attributes:
        history: observations not reacted to yet, ``[*B, delay + 1, 8]``, oldest first.
        noise: the drifting input error, ``[*B, 2]``.
        overcorrection: steps left in the current over-correction, ``[*B, 1]``.
    """

    history: torch.Tensor
    noise: torch.Tensor
    overcorrection: torch.Tensor


@dataclass
class LunarLanderPilotConfig:
    """Parameters of :class:`LunarLanderPilot` (mirrored in the LunarLander recipe).

    Attributes:
        reaction_delay: steps (at 50 frames/s) between seeing a state and reacting to it.
        noise_std: std of the slowly drifting input error (stationary std of the AR(1)).
        noise_correlation: per-step autocorrelation of the drift, in [0, 1).
        tremor_std: std of the white noise added to the inputs each step.
        input_gain: amplification of the command before clipping to [-1, 1] (>= 1
            saturates more often).
        overcorrection_prob: per-step probability of starting an over-correction.
        overcorrection_steps: length of an over-correction, in steps.
        overcorrection_gain: factor on the corrective command during an over-correction.
    """

    reaction_delay: int = 4
    noise_std: float = 0.2
    noise_correlation: float = 0.95
    tremor_std: float = 0.05
    input_gain: float = 1.5
    overcorrection_prob: float = 0.02
    overcorrection_steps: int = 10
    overcorrection_gain: float = 2.0

    def __post_init__(self) -> None:
        checks = {
            "reaction_delay": (
                self.reaction_delay,
                isinstance(self.reaction_delay, int) and self.reaction_delay >= 0,
                "an integer >= 0",
            ),
            "noise_std": (self.noise_std, self.noise_std >= 0, ">= 0"),
            "noise_correlation": (
                self.noise_correlation,
                0 <= self.noise_correlation < 1,
                "in [0, 1)",
            ),
            "tremor_std": (self.tremor_std, self.tremor_std >= 0, ">= 0"),
            "input_gain": (self.input_gain, self.input_gain > 0, "> 0"),
            "overcorrection_prob": (
                self.overcorrection_prob,
                0 <= self.overcorrection_prob <= 1,
                "in [0, 1]",
            ),
            "overcorrection_steps": (
                self.overcorrection_steps,
                isinstance(self.overcorrection_steps, int) and self.overcorrection_steps >= 1,
                "an integer >= 1",
            ),
            "overcorrection_gain": (self.overcorrection_gain, self.overcorrection_gain > 0, "> 0"),
        }
        for name, (value, ok, expected) in checks.items():
            if not ok:
                raise ValueError(
                    f"LunarLanderPilotConfig.{name}: expected {expected}, got {value!r}"
                )

    def to_dict(self) -> dict:
        """Plain dict of the parameters (for metadata and recipes)."""
        return dataclasses.asdict(self)


def heuristic_command(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Gymnasium's continuous ``heuristic``, split into baseline and corrective command.

    Returns ``(base, correction)`` with ``heuristic = clip(base + correction, -1, 1)``; the
    base is the main engine's idle (-1) and the correction the PD terms, shapes ``[*B, 2]``.

    Examples:
        >>> import numpy as np, gymnasium as gym
        >>> from gymnasium.envs.box2d.lunar_lander import heuristic
        >>> env = gym.make("LunarLander-v3", continuous=True)
        >>> s, _ = env.reset(seed=3)
        >>> base, corr = heuristic_command(torch.as_tensor(s))
        >>> np.allclose((base + corr).clamp(-1, 1).numpy(), heuristic(env.unwrapped, s), atol=1e-5)
        True
    """
    x, y, vx, vy, angle, vangle = obs.unbind(-1)[:6]
    contact = (obs[..., 6] > 0.5) | (obs[..., 7] > 0.5)
    angle_targ = (x * 0.5 + vx).clamp(-0.4, 0.4)
    hover_targ = 0.55 * x.abs()
    angle_todo = (angle_targ - angle) * 0.5 - vangle
    hover_todo = (hover_targ - y) * 0.5 - vy * 0.5
    angle_todo = torch.where(contact, torch.zeros_like(angle_todo), angle_todo)
    hover_todo = torch.where(contact, -vy * 0.5, hover_todo)
    correction = torch.stack([hover_todo * 20, -angle_todo * 20], -1)
    base = torch.zeros_like(correction)
    base[..., 0] = -1.0
    return base, correction


class LunarLanderPilot(TensorDictModuleBase):
    """Human-like operator for ``LunarLander-v3`` with ``continuous=True`` (see module doc).

    Args:
        config: the pilot's parameters.
        seed: seed of the pilot's own random generator (noise and over-corrections).
        observation_key: key of the 8-D observation.
        action_key: key of the 2-D action written.
    """

    def __init__(
        self,
        config: LunarLanderPilotConfig | None = None,
        *,
        seed: int = 0,
        observation_key=KEYS.observation,
        action_key=KEYS.action,
    ) -> None:
        super().__init__()
        self.config = config or LunarLanderPilotConfig()
        if not isinstance(self.config, LunarLanderPilotConfig):
            raise ValueError(
                f"config: expected a LunarLanderPilotConfig, got {type(config).__name__}"
            )
        self.observation_key = observation_key
        self.action_key = action_key
        self.generator = torch.Generator().manual_seed(seed)
        self._state_keys = (
            OPERATOR_KEYS.history,
            OPERATOR_KEYS.noise,
            OPERATOR_KEYS.overcorrection,
        )
        self.in_keys = [observation_key, OPERATOR_KEYS.is_init, *self._state_keys]
        self.out_keys = [action_key, *((KEYS.next, *k) for k in self._state_keys)]

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """The transform that adds the pilot's state to an environment's specs and resets."""
        history = self.config.reaction_delay + 1
        return TensorDictPrimer(
            {
                OPERATOR_KEYS.history: Unbounded(shape=(history, 8)),
                OPERATOR_KEYS.noise: Unbounded(shape=(2,)),
                OPERATOR_KEYS.overcorrection: Unbounded(shape=(1,)),
            },
            expand_specs=True,
        )

    def initial_state(self, batch_size: tuple[int, ...] = ()) -> PilotState:
        """An empty memory for a batch of ``batch_size`` landers."""
        history = torch.zeros(*batch_size, self.config.reaction_delay + 1, 8)
        return PilotState(history, torch.zeros(*batch_size, 2), torch.zeros(*batch_size, 1))

    @torch.no_grad()
    def step(
        self, obs: torch.Tensor, state: PilotState, is_init: torch.Tensor
    ) -> tuple[torch.Tensor, PilotState]:
        """One decision on plain tensors: ``obs [*B, 8]``, ``is_init [*B, 1]`` -> action, state.

        :meth:`forward` is this step reading and writing TensorDict entries.
        """
        cfg = self.config
        batch = obs.shape[:-1]
        history, noise, left = state
        init = is_init.reshape(*batch, 1, 1)
        # at an episode start the pilot has seen nothing else: the whole memory is that state
        history = torch.where(init, obs.unsqueeze(-2).expand_as(history), history)
        history = torch.cat([history[..., 1:, :], obs.unsqueeze(-2)], -2)
        noise = torch.where(init.squeeze(-1), torch.zeros_like(noise), noise)
        left = torch.where(is_init, torch.zeros_like(left), left)

        gen = self.generator
        rho = cfg.noise_correlation
        drift = torch.randn(*batch, 2, generator=gen) * cfg.noise_std * (1 - rho**2) ** 0.5
        noise = rho * noise + drift
        start = torch.rand(*batch, 1, generator=gen) < cfg.overcorrection_prob
        left = torch.where(
            (left <= 0) & start, torch.full_like(left, cfg.overcorrection_steps), left
        )
        gain = torch.where(left > 0, cfg.overcorrection_gain, 1.0)

        base, correction = heuristic_command(history[..., 0, :])
        command = base + gain * correction
        tremor = torch.randn(*batch, 2, generator=gen) * cfg.tremor_std
        action = (cfg.input_gain * command + noise + tremor).clamp(-1.0, 1.0).to(obs.dtype)
        return action, PilotState(history, noise, (left - 1).clamp_min(0))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the actions for the observations in ``tensordict`` (in place)."""
        obs = tensordict.get(self.observation_key)
        batch = obs.shape[:-1]
        empty = self.initial_state(batch)
        state = PilotState(*(tensordict.get(k, default=v) for k, v in zip(self._state_keys, empty)))
        is_init = tensordict.get(
            OPERATOR_KEYS.is_init, default=torch.zeros(*batch, 1, dtype=torch.bool)
        )
        action, state = self.step(obs, state, is_init)
        tensordict.set(self.action_key, action)
        for key, value in zip(self._state_keys, state):
            tensordict.set((KEYS.next, *key), value)
        return tensordict
