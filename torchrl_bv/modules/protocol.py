"""The contract between a world model and the losses, meta-objectives and twin learners.

The losses, :class:`~torchrl_bv.meta.OpenLoopNLL`, the trainers and the twins never look
inside a world model: they use the few members of :class:`ProbabilisticWorldModel` (and
of :class:`WorldModelGroup` for each of its agent groups). :class:`GaussianWorldModel`
and :class:`MultiGroupWorldModel` implement it; any TensorDict module that outputs a
distribution over the next observation gets it from :class:`DistributionWorldModel`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torch.distributions import Distribution

from torchrl_bv._checks import is_int

__all__ = [
    "DistributionWorldModel",
    "ProbabilisticWorldModel",
    "WorldModelGroup",
    "check_world_model",
]


@runtime_checkable
class WorldModelGroup(Protocol):
    """One agent group of a world model (or the whole of a single-agent model).

    Attributes:
        group: torchrl group name (``None`` for the single-agent keys).
        num_columns: number of model columns (agents) of the group.
        tensor_keys: ``observation``, ``action``, ``next_observation`` and ``mask`` keys.
    """

    group: str | None
    num_columns: int
    tensor_keys: object

    def get_dist(self, tensordict: TensorDictBase) -> Distribution:
        """Distribution over the group's next observation; its ``mean`` is rolled out."""
        ...

    def set_keys(self, **kwargs: NestedKey | None) -> object:
        """Renames the group's TensorDict keys."""
        ...


@runtime_checkable
class ProbabilisticWorldModel(Protocol):
    """What the losses, meta-objectives and twins need of a world model.

    A model has ``M`` *columns* (one per agent, 1 for a single agent). It is an
    :class:`torch.nn.Module` whose parameters the trainers optimise.

    Attributes:
        in_keys: the TensorDict entries its prediction reads.
        num_columns: ``M``.
    """

    in_keys: list
    num_columns: int

    def agent_log_prob(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Log-likelihood of the recorded next observation per column, ``[*B, M]``."""
        ...

    def agent_mask(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """Boolean validity ``[*B, M]`` of every sample and column, ``None`` if all valid."""
        ...

    def submodels(self) -> Sequence[WorldModelGroup]:
        """The groups, in column order (their ``num_columns`` sum to ``M``)."""
        ...


def check_world_model(world_model: object) -> None:
    """Raises :class:`ValueError` in one line if ``world_model`` breaks the contract.

    Examples:
        >>> check_world_model(nn.Linear(2, 2))  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: world_model must be an nn.Module implementing ... (missing: agent_log_prob, ...
    """
    missing = [
        name
        for name in ("agent_log_prob", "agent_mask", "submodels", "num_columns", "in_keys")
        if not hasattr(world_model, name)
    ]
    if not missing:
        missing = [
            f"{type(sub).__name__}.{name}"
            for sub in world_model.submodels()
            for name in ("group", "num_columns", "tensor_keys", "get_dist")
            if not hasattr(sub, name)
        ]
    if not isinstance(world_model, nn.Module) or missing:
        raise ValueError(
            "world_model must be an nn.Module implementing torchrl_bv.modules."
            f"ProbabilisticWorldModel (missing: {', '.join(missing) or 'nn.Module'}); wrap "
            "a TensorDict module with a get_dist over the next observation in "
            f"DistributionWorldModel; got {type(world_model).__name__}."
        )


class DistributionWorldModel(TensorDictModuleBase):
    """A user's TensorDict module with a distribution over the next observation, as a world model.

    ``module.get_dist(td)`` must return a distribution whose ``log_prob`` of the recorded
    next observation has shape ``[*B]`` (``[*B, A]`` for a group of ``A`` agents), e.g. a
    :class:`~tensordict.nn.ProbabilisticTensorDictSequential` ending in an
    ``IndependentNormal``. The input TensorDict is never written (``get_dist`` runs on a
    shallow copy), and with a ``mask`` entry the invalid samples are zeroed before the
    module sees them, so that padding holding NaN cannot reach the gradients.

    Args:
        module (TensorDictModuleBase): the model; it reads ``observation`` and
            ``action`` (its own ``in_keys``) and has ``get_dist``.

    Keyword Args:
        observation (NestedKey): current observation key, one of ``module.in_keys``.
            Defaults to ``"observation"``.
        action (NestedKey): action key. Defaults to ``"action"``.
        next_observation (NestedKey): recorded next observation (the target). Defaults
            to ``("next", "observation")``.
        mask (NestedKey): optional boolean validity. Defaults to ``"mask"``.
        group (str, optional): torchrl agent group name, reported to the twins.
        n_agents (int, optional): size of the agent dimension (``None``: single agent).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import (NormalParamExtractor, ProbabilisticTensorDictModule,
        ...                            ProbabilisticTensorDictSequential, TensorDictModule)
        >>> from torchrl.modules import MLP
        >>> from torchrl.modules.distributions import IndependentNormal
        >>> mlp = TensorDictModule(MLP(in_features=3, out_features=4, num_cells=[8]),
        ...                        in_keys=["observation", "action"], out_keys=["params"])
        >>> split = TensorDictModule(NormalParamExtractor(), in_keys=["params"],
        ...                          out_keys=["loc", "scale"])
        >>> head = ProbabilisticTensorDictModule(
        ...     in_keys=["loc", "scale"], out_keys=[("next", "observation")],
        ...     distribution_class=IndependentNormal)
        >>> model = DistributionWorldModel(ProbabilisticTensorDictSequential(mlp, split, head))
        >>> td = TensorDict(observation=torch.randn(5, 2), action=torch.randn(5, 1),
        ...                 next={"observation": torch.randn(5, 2)}, batch_size=[5])
        >>> model.agent_log_prob(td).shape
        torch.Size([5, 1])
        >>> "loc" in td.keys()  # the input was only read
        False
    """

    @dataclass
    class _AcceptedKeys:
        """The keys read: the module's inputs, the target and the optional mask."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        mask: NestedKey = "mask"

    def __init__(
        self,
        module: TensorDictModuleBase,
        *,
        observation: NestedKey = "observation",
        action: NestedKey = "action",
        next_observation: NestedKey = ("next", "observation"),
        mask: NestedKey = "mask",
        group: str | None = None,
        n_agents: int | None = None,
    ) -> None:
        if not isinstance(module, nn.Module) or not callable(getattr(module, "get_dist", None)):
            raise ValueError(
                "module must be an nn.Module with get_dist(tensordict) -> distribution over "
                f"the next observation (e.g. ProbabilisticTensorDictSequential), got "
                f"{type(module).__name__}."
            )
        module_in = list(getattr(module, "in_keys", [observation, action]))
        for name, key in (("observation", observation), ("action", action)):
            if key not in module_in:
                raise ValueError(f"{name} key {key!r} is not one of module.in_keys {module_in}.")
        if n_agents is not None and (not is_int(n_agents) or n_agents < 1):
            raise ValueError(f"n_agents must be None or a positive int, got {n_agents!r}.")
        super().__init__()
        self.module = module
        self.group = group
        self.n_agents = n_agents
        self._defaults = self._AcceptedKeys(observation, action, next_observation, mask)
        self.tensor_keys = self._AcceptedKeys(observation, action, next_observation, mask)
        self.in_keys = module_in
        self.out_keys = list(getattr(module, "out_keys", []))

    @property
    def num_columns(self) -> int:
        """``1`` for a single agent, ``n_agents`` for a group."""
        return 1 if self.n_agents is None else self.n_agents

    def submodels(self) -> list[DistributionWorldModel]:
        """``[self]``."""
        return [self]

    def set_keys(self, **kwargs: NestedKey | None) -> DistributionWorldModel:
        """Renames ``next_observation`` or ``mask`` (``None`` restores the default).

        The observation and action keys are those the wrapped module reads: build the
        module with other ``in_keys`` to rename them.
        """
        accepted = ("next_observation", "mask")
        unknown = set(kwargs) - set(accepted)
        if unknown:
            raise ValueError(
                f"{sorted(unknown)} cannot be set on a DistributionWorldModel; settable keys "
                f"are {list(accepted)} (observation/action are the module's in_keys)."
            )
        for name, value in kwargs.items():
            default = getattr(self._defaults, name)
            setattr(self.tensor_keys, name, default if value is None else value)
        return self

    def agent_mask(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """Boolean validity ``[*B, M]`` from the ``mask`` entry, ``None`` if absent."""
        mask = tensordict.get(self.tensor_keys.mask, None)
        if mask is None:
            return None
        return mask.to(torch.bool).reshape(*tensordict.batch_size, self.num_columns)

    def _inputs(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = tensordict.copy()
        mask = self.agent_mask(tensordict)
        if mask is not None:
            valid = mask.squeeze(-1) if self.n_agents is None else mask
            keys = (
                self.tensor_keys.observation,
                self.tensor_keys.action,
                self.tensor_keys.next_observation,
            )
            for key in keys:
                value = td.get(key)
                v = valid.reshape(*valid.shape, *(1,) * (value.ndim - valid.ndim))
                td.set(key, torch.where(v, value, value.new_zeros(())))
        return td

    def get_dist(self, tensordict: TensorDictBase) -> Distribution:
        """The module's distribution over the next observation (``tensordict`` is only read)."""
        return self.module.get_dist(self._inputs(tensordict))

    def agent_log_prob(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Log-likelihood of the recorded next observation per column, ``[*B, M]``."""
        td = self._inputs(tensordict)
        log_prob = self.module.get_dist(td).log_prob(td.get(self.tensor_keys.next_observation))
        return log_prob.unsqueeze(-1) if self.n_agents is None else log_prob

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Runs the wrapped module (it writes its own outputs)."""
        return self.module(tensordict)
