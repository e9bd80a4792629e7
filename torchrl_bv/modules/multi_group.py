"""Several agent groups (e.g. mpe2 simple_tag's adversaries and prey) as one world model."""

from __future__ import annotations

import copy
from collections.abc import Mapping

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torch.distributions import Independent

from torchrl_bv.modules.gaussian_world_model import GaussianWorldModel
from torchrl_bv.modules.stacking import check_num_learners, check_stacked


class MultiGroupWorldModel(TensorDictModuleBase):
    """One :class:`GaussianWorldModel` per agent group, with the same interface.

    :meth:`agent_log_prob` and :meth:`agent_mask` concatenate the columns of the groups
    in insertion order (``M = sum of A_g``), so losses and meta-objectives treat this
    class and a single :class:`GaussianWorldModel` alike.

    Args:
        groups (Mapping[str, GaussianWorldModel]): group name -> that group's model.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> model = MultiGroupWorldModel({
        ...     "adversary": GaussianWorldModel(16, 5, group="adversary", n_agents=3,
        ...                                     discrete_actions=True, hidden_sizes=(8,)),
        ...     "agent": GaussianWorldModel(14, 5, group="agent", n_agents=1,
        ...                                 discrete_actions=True, hidden_sizes=(8,)),
        ... })
        >>> def group(n_agents, dim):
        ...     return TensorDict(observation=torch.randn(6, n_agents, dim),
        ...                       action=torch.randint(5, (6, n_agents)), batch_size=[6])
        >>> td = TensorDict(adversary=group(3, 16), agent=group(1, 14), batch_size=[6])
        >>> td["next"] = TensorDict(adversary=group(3, 16), agent=group(1, 14),
        ...                         batch_size=[6]).exclude(("adversary", "action"),
        ...                                                 ("agent", "action"))
        >>> model.agent_log_prob(td).shape
        torch.Size([6, 4])
        >>> [m.group for m in model.submodels()]
        ['adversary', 'agent']
    """

    def __init__(self, groups: Mapping[str, GaussianWorldModel]) -> None:
        if not isinstance(groups, Mapping) or not groups:
            raise ValueError(
                f"groups must be a non-empty mapping name -> GaussianWorldModel, got {groups!r}."
            )
        for name, model in groups.items():
            if not isinstance(model, GaussianWorldModel):
                raise ValueError(
                    f"groups[{name!r}] must be a GaussianWorldModel, got {type(model).__name__}."
                )
        super().__init__()
        self.groups = nn.ModuleDict(dict(groups))
        self.in_keys = [k for m in self.groups.values() for k in m.in_keys]
        self.out_keys = [k for m in self.groups.values() for k in m.out_keys]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes every group's ``loc``/``scale`` into ``tensordict``."""
        for model in self.groups.values():
            model(tensordict)
        return tensordict

    def get_dist(self, tensordict: TensorDictBase) -> dict[str, Independent]:
        """Group name -> that group's raw-space ``Independent(Normal, 1)``."""
        return {name: model.get_dist(tensordict) for name, model in self.groups.items()}

    def agent_log_prob(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Per-column log-likelihoods of all groups, concatenated: ``[*B, sum A_g]``."""
        return torch.cat([m.agent_log_prob(tensordict) for m in self.groups.values()], -1)

    def marginal_log_prob(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Every group's :meth:`GaussianWorldModel.marginal_log_prob`, concatenated."""
        return torch.cat([m.marginal_log_prob(tensordict) for m in self.groups.values()], -1)

    def agent_mask(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """Concatenated validity masks; groups without a mask count as all valid."""
        masks = [m.agent_mask(tensordict) for m in self.groups.values()]
        if all(mask is None for mask in masks):
            return None
        # Beside the other masks (a device-less TensorDict has device None).
        device = next(mask for mask in masks if mask is not None).device
        full = []
        for model, mask in zip(self.groups.values(), masks):
            if mask is None:
                shape = (*tensordict.batch_size, model.num_columns)
                mask = torch.ones(shape, dtype=torch.bool, device=device)
            full.append(mask)
        return torch.cat(full, -1)

    def submodels(self) -> list[GaussianWorldModel]:
        """The group models, in insertion order."""
        return list(self.groups.values())

    @property
    def num_columns(self) -> int:
        """Total number ``M`` of columns."""
        return sum(m.num_columns for m in self.groups.values())

    def stacked(self, num_learners: int) -> MultiGroupWorldModel:
        """``num_learners`` copies of this model: every group :meth:`~GaussianWorldModel.stacked`.

        Group ``g`` of ``A_g`` agents becomes ``T A_g`` agents, learner ``t`` owning agents
        ``t A_g .. t A_g + A_g - 1`` of every group; the rest is a deep copy.

        Examples:
            >>> model = MultiGroupWorldModel({
            ...     "adversary": GaussianWorldModel(4, 5, group="adversary", n_agents=2),
            ...     "agent": GaussianWorldModel(3, 5, group="agent", n_agents=1)})
            >>> [m.n_agents for m in model.stacked(3).submodels()]
            [6, 3]
        """
        num_learners = check_num_learners(num_learners)
        stacked = copy.deepcopy(self)
        stacked.groups = nn.ModuleDict(
            {name: model.stacked(num_learners) for name, model in self.groups.items()}
        )
        check_stacked(stacked, (stacked.groups,), type(self))
        return stacked

    def fit_normalizer(self, tensordict: TensorDictBase) -> MultiGroupWorldModel:
        """Fits every group's normalisers on ``tensordict``; returns ``self``."""
        for model in self.groups.values():
            model.fit_normalizer(tensordict)
        return self
