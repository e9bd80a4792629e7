"""A pursuit reward for MPE predator-prey (``simple_tag``), computed from the predators' state.

mpe2's ``simple_tag`` pays every predator ``+10`` per predator-prey collision of the step
(distance below the sum of the radii, 0.075 + 0.05), and, in its *shaped* form, ``-0.1``
times each predator's distance to the prey. A predator's observation holds the prey's
position relative to its own (slots 12:14 of the full 16-D observation), so both terms are
functions of the predators' next observations: with ``distance_weight=0`` the reward below
is the recorded predator reward of every transition (``tests/test_envs_pursuit.py``), up to
float32 rounding of distances within about 1e-6 of the capture radius.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_bv._checks import is_real

__all__ = ["CAPTURE_RADIUS", "PursuitReward", "prey_distances"]

#: Predator radius + prey radius in mpe2 ``simple_tag``: closer than this is a capture.
CAPTURE_RADIUS = 0.075 + 0.05
_PREY = slice(12, 14)  # the prey's relative position in a predator's full observation


def prey_distances(observation: torch.Tensor, prey_slice: slice = _PREY) -> torch.Tensor:
    """Each predator's distance to the prey, ``[*B, A]``, from observations ``[*B, A, D]``.

    Examples:
        >>> obs = torch.zeros(1, 3, 16); obs[0, :, 12] = torch.tensor([0.3, 0.1, -0.4])
        >>> prey_distances(obs)
        tensor([[0.3000, 0.1000, 0.4000]])
    """
    return observation[..., prey_slice].norm(dim=-1)


class PursuitReward(nn.Module):
    """Team reward of the predators: captures, minus the summed distances to the prey.

    ``capture_reward * #{i: d_i < CAPTURE_RADIUS} - distance_weight * sum_i d_i`` over the
    predators ``i`` of the next observation (``d_i`` from :func:`prey_distances`), shape
    ``[*B, 1]``: a :data:`~torchrl_bv.envs.RewardFn` for a
    :class:`~torchrl_bv.envs.ModelEnv` of the predators' group. With the defaults it is
    mpe2's shaped predator reward; ``distance_weight=0`` is its unshaped (default) one.

    Keyword Args:
        observation_key (NestedKey): the predators' observation. Defaults to
            ``("adversary", "observation")``.
        capture_reward (float): reward per capture. Defaults to ``10.0`` (mpe2's).
        distance_weight (float): weight of the summed distances. Defaults to ``0.1``
            (mpe2's shaped reward).
        prey_slice (slice): the prey's relative position in an observation. Defaults to
            ``slice(12, 14)`` (full observation, 2 obstacles).

    Examples:
        >>> from tensordict import TensorDict
        >>> obs = torch.zeros(1, 3, 16); obs[0, :, 12] = torch.tensor([0.1, 1.0, 2.0])
        >>> t = TensorDict(adversary=TensorDict(observation=obs, batch_size=[1, 3]),
        ...                batch_size=[1])
        >>> t["next", "adversary", "observation"] = obs
        >>> PursuitReward()(t)  # one capture, distances 0.1 + 1 + 2
        tensor([[9.6900]])
    """

    def __init__(
        self,
        *,
        observation_key: NestedKey = ("adversary", "observation"),
        capture_reward: float = 10.0,
        distance_weight: float = 0.1,
        prey_slice: slice = _PREY,
    ) -> None:
        weights = (("capture_reward", capture_reward), ("distance_weight", distance_weight))
        for name, value in weights:
            if not is_real(value):
                raise ValueError(f"{name} must be a number, got {value!r}.")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}.")
        if not isinstance(prey_slice, slice):
            raise ValueError(f"prey_slice must be a slice, got {prey_slice!r}.")
        super().__init__()
        self.observation_key = observation_key
        self.capture_reward = float(capture_reward)
        self.distance_weight = float(distance_weight)
        self.prey_slice = prey_slice

    def captures(self, transition: TensorDictBase) -> torch.Tensor:
        """``[*B, A]`` bool: the predator touches the prey after the step."""
        obs = transition.get(("next", self.observation_key))
        return prey_distances(obs, self.prey_slice) < CAPTURE_RADIUS

    def forward(self, transition: TensorDictBase) -> torch.Tensor:
        """``[*B, 1]``: the team reward of each transition."""
        distances = prey_distances(transition.get(("next", self.observation_key)), self.prey_slice)
        captures = (distances < CAPTURE_RADIUS).to(distances.dtype).sum(-1, keepdim=True)
        return self.capture_reward * captures - self.distance_weight * distances.sum(
            -1, keepdim=True
        )
