"""A world model's next-observation prediction as a torchrl transition module."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_bv.modules.gaussian_world_model import GaussianWorldModel


class GaussianTransition(nn.Module):
    """Maps ``(observation, action)`` to the predicted next observation (mean or a sample).

    Wrapped by :meth:`transition_module` into a :class:`~tensordict.nn.TensorDictModule`
    that writes the prediction under the *observation* key, which is what
    :class:`torchrl.envs.model_based.ModelBasedEnvBase` expects from the transition part
    of its world model (``env.step`` then moves it under ``"next"``).

    Args:
        world_model (GaussianWorldModel): the trained model.

    Keyword Args:
        sample (bool): draw ``loc + scale * eps`` instead of returning ``loc``.
            Defaults to ``False``.

    Examples:
        >>> import torch
        >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
        >>> step = GaussianTransition(model)
        >>> obs, action = torch.randn(4, 3), torch.randn(4, 1)
        >>> torch.equal(step(obs, action), model.predict(obs, action)[0])
        True
    """

    def __init__(self, world_model: GaussianWorldModel, *, sample: bool = False) -> None:
        if not isinstance(world_model, GaussianWorldModel):
            raise ValueError(
                f"world_model must be a GaussianWorldModel, got {type(world_model).__name__}."
            )
        if not isinstance(sample, bool):
            raise ValueError(f"sample must be a bool, got {sample!r}.")
        super().__init__()
        self.world_model = world_model
        self.sample = sample

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The next observation predicted from ``observation`` and ``action``."""
        loc, scale = self.world_model.predict(observation, action)
        if self.sample:
            return loc + scale * torch.randn_like(loc)
        return loc


def transition_module(world_model: GaussianWorldModel, *, sample: bool = False) -> TensorDictModule:
    """``TensorDictModule`` ``[observation, action] -> [observation]`` for model-based envs.

    Args:
        world_model (GaussianWorldModel): the trained model; its ``tensor_keys`` give the
            keys read and written.

    Keyword Args:
        sample (bool): sample the next observation instead of using its mean.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.model_based import ModelBasedEnvBase
        >>> from torchrl.data import Composite, Unbounded
        >>> from torchrl.modules import WorldModelWrapper
        >>> from tensordict.nn import TensorDictModule
        >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
        >>> class DreamEnv(ModelBasedEnvBase):
        ...     def __init__(self, world_model):
        ...         super().__init__(world_model)
        ...         self.observation_spec = Composite(observation=Unbounded((3,)))
        ...         self.action_spec = Unbounded((1,))
        ...         self.reward_spec = Unbounded((1,))
        ...     def _reset(self, tensordict=None, **kwargs):
        ...         return TensorDict(observation=torch.zeros(3))
        >>> reward = TensorDictModule(lambda o: -o.square().sum(-1, keepdim=True),
        ...                           in_keys=["observation"], out_keys=["reward"])
        >>> env = DreamEnv(WorldModelWrapper(transition_module(model), reward))
        >>> env.rollout(4)["next", "observation"].shape
        torch.Size([4, 3])
    """
    keys = world_model.tensor_keys
    return TensorDictModule(
        GaussianTransition(world_model, sample=sample),
        in_keys=[keys.observation, keys.action],
        out_keys=[keys.observation],
    )
