"""Scripted predator and prey controllers for MPE ``simple_tag`` (docs/method.md, section 4).

Observation layout relied on (mpe2 ``simple_tag``, full observability, world units; the
arena is [-1, 1]^2, where the prey starts to be penalised beyond 0.9)::

    predator (16):  [0:2] own velocity  [2:4] own position  [4:8] 2 obstacles (relative)
                    [8:12] the 2 other predators (relative)  [12:14] prey (relative)
                    [14:16] prey velocity
    prey (14):      [0:2] own velocity  [2:4] own position  [4:8] 2 obstacles (relative)
                    [8:14] the 3 predators (relative)

"Relative" is ``other - self``. Discrete actions (mpe2): 0 no-op, 1 left (-x), 2 right (+x),
3 down (-y), 4 up (+y).

Rules, vectorised over batch and agents (ties go to the x axis and to +x / +y):

* **predator**: move towards the prey along the axis on which it is farther away
  (``|dx| >= |dy|``: along x, else along y);
* **prey**: for each axis take the nearest predator *on that axis* (smallest ``|d|``); flee
  along the axis where that distance is smallest, away from that predator;
* **edge rule** (both): an agent whose ``|x|`` or ``|y|`` exceeds
  ``edge_fraction * half_extent`` moves back towards the centre along the axis that exceeds
  it the most, overriding the rule above.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> ctrl = PredatorPreyController()
    >>> adv = torch.zeros(1, 3, 16); prey = torch.zeros(1, 1, 14)
    >>> adv[0, 0, 12:14] = torch.tensor([0.5, 0.1])   # prey to the right: move right
    >>> adv[0, 1, 12:14] = torch.tensor([0.1, -0.5])  # prey below: move down
    >>> adv[0, 2, 2:4] = torch.tensor([0.95, 0.0])    # beyond the edge: back left
    >>> prey[0, 0, 8:14] = torch.tensor([0.3, 0.8, -0.6, 0.05, 0.5, 0.5])
    >>> obs = {("adversary", "observation"): adv, ("agent", "observation"): prey}
    >>> td = ctrl(TensorDict(obs, batch_size=[1]))
    >>> td["adversary", "action"].tolist(), td["agent", "action"].tolist()
    ([[2, 3, 1]], [[3]])
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_bv.data.keys import KEYS, PREDATOR_PREY

__all__ = [
    "ACTION_DOWN",
    "ACTION_LEFT",
    "ACTION_NOOP",
    "ACTION_RIGHT",
    "ACTION_UP",
    "PredatorPreyConfig",
    "PredatorPreyController",
    "axis_move",
]

ACTION_NOOP, ACTION_LEFT, ACTION_RIGHT, ACTION_DOWN, ACTION_UP = range(5)
_POS = slice(2, 4)


@dataclass
class PredatorPreyConfig:
    """Parameters of :class:`PredatorPreyController` (mirrored in the predator-prey recipe).

    Attributes:
        edge_fraction: fraction of the half-width/height beyond which the edge rule acts.
        half_extent: half-width (= half-height) of the arena in world units.
        num_obstacles: obstacles in the observation (to locate the other agents).
    """

    edge_fraction: float = 0.9
    half_extent: float = 1.0
    num_obstacles: int = 2

    def __post_init__(self) -> None:
        if not 0 < self.edge_fraction <= 1:
            raise ValueError(
                f"PredatorPreyConfig.edge_fraction: expected in (0, 1], got {self.edge_fraction!r}"
            )
        if not self.half_extent > 0:
            raise ValueError(
                f"PredatorPreyConfig.half_extent: expected > 0, got {self.half_extent!r}"
            )
        if not (isinstance(self.num_obstacles, int) and self.num_obstacles >= 0):
            raise ValueError(
                "PredatorPreyConfig.num_obstacles: expected an integer >= 0, "
                f"got {self.num_obstacles!r}"
            )

    def to_dict(self) -> dict:
        """Plain dict of the parameters (for metadata and recipes)."""
        return dataclasses.asdict(self)


def axis_move(along_x: torch.Tensor, positive: torch.Tensor) -> torch.Tensor:
    """Discrete mpe2 action moving along x (else y) in the positive (else negative) sense.

    Examples:
        >>> axis_move(torch.tensor([True, True, False, False]),
        ...           torch.tensor([True, False, True, False])).tolist()
        [2, 1, 4, 3]
    """
    x_action = torch.where(positive, ACTION_RIGHT, ACTION_LEFT)
    y_action = torch.where(positive, ACTION_UP, ACTION_DOWN)
    return torch.where(along_x, x_action, y_action).long()


class PredatorPreyController(TensorDictModuleBase):
    """The scripted controllers of all predators and the prey (rules in the module doc).

    Args:
        config: edge rule and observation layout.
        adversary_group: group name of the predators.
        prey_group: group name of the prey.
    """

    def __init__(
        self,
        config: PredatorPreyConfig | None = None,
        *,
        adversary_group: str = PREDATOR_PREY.adversary,
        prey_group: str = PREDATOR_PREY.agent,
    ) -> None:
        super().__init__()
        self.config = config or PredatorPreyConfig()
        if not isinstance(self.config, PredatorPreyConfig):
            raise ValueError(f"config: expected a PredatorPreyConfig, got {type(config).__name__}")
        self.adversary_group, self.prey_group = adversary_group, prey_group
        groups = (adversary_group, prey_group)
        self.in_keys = [KEYS.group(g, KEYS.observation) for g in groups]
        self.out_keys = [KEYS.group(g, KEYS.action) for g in groups]

    def _edge(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        pos = obs[..., _POS]
        excess = pos.abs() - self.config.edge_fraction * self.config.half_extent
        outside = (excess > 0).any(-1)
        along_x = excess[..., 0] >= excess[..., 1]
        coord = torch.where(along_x, pos[..., 0], pos[..., 1])
        return torch.where(outside, axis_move(along_x, coord < 0), action)

    def predator_actions(self, obs: torch.Tensor, num_prey: int = 1) -> torch.Tensor:
        """Actions ``[*B, A]`` of predators with observations ``[*B, A, D]``.

        With several prey, each predator chases the nearest one.
        """
        # mpe2 lists predators first, so the prey are the last relative positions, followed
        # by the prey velocities
        start = obs.shape[-1] - 4 * num_prey
        rel = obs[..., start : start + 2 * num_prey].unflatten(-1, (num_prey, 2))
        nearest = rel.square().sum(-1).argmin(-1, keepdim=True)  # [*B, A, 1]
        rel = torch.gather(rel, -2, nearest.unsqueeze(-1).expand(*nearest.shape, 2)).squeeze(-2)
        along_x = rel[..., 0].abs() >= rel[..., 1].abs()
        toward = torch.where(along_x, rel[..., 0], rel[..., 1]) >= 0
        return self._edge(obs, axis_move(along_x, toward))

    def prey_actions(self, obs: torch.Tensor, num_predators: int) -> torch.Tensor:
        """Actions ``[*B, A]`` of the prey with observations ``[*B, A, D]``."""
        start = 4 + 2 * self.config.num_obstacles
        rel = obs[..., start : start + 2 * num_predators].unflatten(-1, (num_predators, 2))
        # per axis, the relative position of the nearest predator on that axis: [*B, A, 2]
        nearest = rel.abs().argmin(-2, keepdim=True)
        d = torch.gather(rel, -2, nearest).squeeze(-2)
        along_x = d[..., 0].abs() <= d[..., 1].abs()
        away = torch.where(along_x, d[..., 0], d[..., 1]) < 0
        return self._edge(obs, axis_move(along_x, away))

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the actions for the observations in ``tensordict`` (in place)."""
        adv_obs = tensordict.get(self.in_keys[0])
        prey_obs = tensordict.get(self.in_keys[1])
        tensordict.set(self.out_keys[0], self.predator_actions(adv_obs, prey_obs.shape[-2]))
        tensordict.set(self.out_keys[1], self.prey_actions(prey_obs, adv_obs.shape[-2]))
        return tensordict
