"""Two ways of training the twins as one stacked learner: torch.vmap, or a batched model.

Both hold the twins' parameters with a leading dimension of 2 (index 0: base twin, 1:
sample twin), train them with one ``TAdam(stacked_dims=1)`` and expose the same methods,
so :class:`~torchrl_bv.meta.TwinMetaOptimizer` does not care which one runs.

* :class:`VmapTwins` works for any world model with ``agent_log_prob``/``agent_mask``
  (single agent, groups, several groups): the model is called through
  :func:`torch.func.functional_call` under :func:`torch.vmap`.
* :class:`BatchedTwins` is the fast path for a single-agent
  :class:`~torchrl_bv.modules.GaussianWorldModel`: the twins are the two "agents" of one
  agent-batched copy of the model (each agent owns its weights, evaluated by one batched
  matrix product per layer), so a twin step issues as many kernels as a single model's step
  instead of paying vmap's per-operation cost (measured in
  ``benchmarks/bench_twin_epoch.py``). Columns of the losses are reduced independently and
  summed, so one call with a per-column ``alpha`` gives the sum of the two twins' losses.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torch.func import functional_call
from torchrl.objectives import LossModule

from torchrl_bv.meta._base import column_stats
from torchrl_bv.modules import GaussianWorldModel

__all__ = ["BatchedTwins", "VmapTwins", "make_twins"]

TWINS = 2
GROUP_SEPARATOR = "_"


def coefficient_index(world_model: nn.Module, names: list[str]) -> dict[str, int | torch.Tensor]:
    """Maps the loss keywords (``alpha``, ``beta``) to positions in the hyperparameter vector.

    ``"alpha"`` and ``"beta"`` map to their index; per-group names ``"alpha_<group>"`` (one
    for every agent group of the model) build a per-*column* index tensor ``[M]``, so that
    each group's columns are trained with their own ``alpha`` (the losses reduce columns
    independently, so a ``[M]`` alpha is exactly "one alpha per group").

    Raises:
        ValueError: for an unknown name, a group the model does not have, or a per-group
            alpha that leaves a group out (or is mixed with a plain ``"alpha"``).
    """
    index: dict[str, int | torch.Tensor] = {}
    groups = [(sub.group, sub.num_columns) for sub in world_model.submodels()]
    per_group = {}
    for i, name in enumerate(names):
        if name in ("alpha", "beta"):
            index[name] = i
        elif name.startswith(f"alpha{GROUP_SEPARATOR}"):
            per_group[name.split(GROUP_SEPARATOR, 1)[1]] = i
        else:
            raise ValueError(
                f"policy name {name!r} is not a loss hyperparameter; expected 'alpha', 'beta' "
                f"or 'alpha{GROUP_SEPARATOR}<group>'"
            )
    if per_group:
        known = [g for g, _ in groups]
        if "alpha" in index or set(per_group) != set(known):
            raise ValueError(
                f"per-group alphas must name every group of the model exactly once, without a "
                f"plain 'alpha': expected {[f'alpha{GROUP_SEPARATOR}{g}' for g in known]}, got "
                f"{[f'alpha{GROUP_SEPARATOR}{g}' for g in per_group]}"
            )
        columns = [per_group[g] for g, count in groups for _ in range(count)]
        index["alpha"] = torch.tensor(columns, dtype=torch.long)
    return index


class _TwinsBase:
    """Shared bookkeeping: canonical ``[2, *shape]`` views of the twins' parameters."""

    def __init__(self, world_model: nn.Module, loss_module: LossModule, names: list[str]) -> None:
        self.world_model = world_model
        self.loss_module = loss_module
        self.names = list(names)
        self.index = coefficient_index(world_model, self.names)
        self.model_params = dict(world_model.named_parameters())

    def parameters(self) -> list[nn.Parameter]:
        """The leaf tensors the optimiser updates (leading dimension 2)."""
        raise NotImplementedError

    def refresh_normalizers(self) -> None:
        """Re-reads anything the twins copied from the model besides its parameters."""

    def canonical(self) -> dict[str, torch.Tensor]:
        """Model parameter name -> ``[2, *model_shape]`` view of the twins' values."""
        raise NotImplementedError

    def step(self, batch: TensorDictBase, hyper: torch.Tensor):
        """Both twins' losses summed (scalar), and per-twin batch statistics.

        Returns:
            ``(loss, finite [2], nll_mean [2, M], nll_worst [2, M])``.
        """
        raise NotImplementedError

    def as_tensordict(self) -> TensorDict:
        """The canonical views as one TensorDict of batch size ``[2]`` (shares storage)."""
        return TensorDict(
            {tuple(n.split(".")): v.detach() for n, v in self.canonical().items()},
            batch_size=[TWINS],
        )

    @torch.no_grad()
    def load_into_model(self, index: int) -> None:
        """Writes twin ``index``'s parameters into the world model."""
        for name, value in self.canonical().items():
            self.model_params[name].copy_(value[index])

    @torch.no_grad()
    def copy(self, src: int, dst: int) -> None:
        """Overwrites twin ``dst``'s parameters with twin ``src``'s."""
        for p in self.parameters():
            p[dst].copy_(p[src])

    @torch.no_grad()
    def load_canonical(self, values: dict[str, torch.Tensor]) -> None:
        """Sets the twins from a ``canonical()``-shaped mapping."""
        for name, view in self.canonical().items():
            view.copy_(values[name])


class VmapTwins(_TwinsBase):
    """The twins as stacked copies of the model's parameters, run under :func:`torch.vmap`."""

    def __init__(self, world_model: nn.Module, loss_module: LossModule, names: list[str]) -> None:
        super().__init__(world_model, loss_module, names)
        with torch.no_grad():
            self._stacked = {
                name: nn.Parameter(p.detach().unsqueeze(0).repeat(TWINS, *([1] * p.dim())))
                for name, p in self.model_params.items()
            }
        self._call = _Objective(world_model, loss_module, self.index)
        self._call_params = {f"model.{name}": p for name, p in self._stacked.items()}
        self._vmapped = torch.vmap(self._one, in_dims=(0, 0, None))

    def parameters(self) -> list[nn.Parameter]:
        return list(self._stacked.values())

    def canonical(self) -> dict[str, torch.Tensor]:
        return dict(self._stacked)

    def _one(self, params, hyper, batch):
        return functional_call(self._call, params, (batch, hyper), strict=False)

    def step(self, batch: TensorDictBase, hyper: torch.Tensor):
        objective, mean, worst = self._vmapped(self._call_params, hyper, batch)
        return objective.sum(), torch.isfinite(objective), mean, worst


class _Objective(nn.Module):
    """One twin's loss; its ``model`` parameters are swapped in by ``functional_call``."""

    def __init__(
        self,
        world_model: nn.Module,
        loss_module: LossModule,
        index: dict[str, int | torch.Tensor],
    ) -> None:
        super().__init__()
        self.model = world_model
        # Not submodules: only the world model's parameters are swapped.
        object.__setattr__(self, "_loss", loss_module)
        object.__setattr__(self, "_index", index)

    def forward(self, batch: TensorDictBase, hyper: torch.Tensor):
        nll = -self.model.agent_log_prob(batch)
        mask = self.model.agent_mask(batch)
        coefficients = {name: hyper[i] for name, i in self._index.items()}
        mean, worst = column_stats(nll, mask)
        return self._loss.objective(nll, mask, **coefficients), mean, worst


class BatchedTwins(_TwinsBase):
    """The twins as the two agents of one agent-batched copy of a single-agent model."""

    def __init__(
        self, world_model: GaussianWorldModel, loss_module: LossModule, names: list[str]
    ) -> None:
        super().__init__(world_model, loss_module, names)
        model = world_model
        activations = list(model.net.activations)
        self.twin = GaussianWorldModel(
            model.observation_dim,
            model.action_dim,
            n_agents=TWINS,
            discrete_actions=model.discrete_actions,
            hidden_sizes=model.net.hidden_sizes,
            activation_class=type(activations[0]) if activations else nn.ReLU,
            predict_delta=model.predict_delta,
            min_log_std=model.min_log_std,
            max_log_std=model.max_log_std,
            normalizer_eps=model.input_normalizer.eps,
        ).to(next(model.parameters()).device)
        self.refresh_normalizers()
        twin_params = dict(self.twin.named_parameters())
        if set(twin_params) != set(self.model_params):
            raise ValueError(
                "BatchedTwins: the batched copy does not mirror the model's parameters"
            )
        self._twin_params = twin_params
        with torch.no_grad():
            for name, value in self.canonical().items():
                value.copy_(self.model_params[name].detach().unsqueeze(0).expand_as(value))
        self._keys = model.tensor_keys

    @classmethod
    def supports(cls, world_model: nn.Module) -> bool:
        """Single-agent :class:`GaussianWorldModel` with its own (unstacked) network."""
        return (
            type(world_model) is GaussianWorldModel
            and world_model.n_agents is None
            and all(p.dim() >= 1 for p in world_model.parameters())
        )

    @torch.no_grad()
    def refresh_normalizers(self) -> None:
        """Copies the model's fitted normalisation statistics into the batched copy."""
        for name in ("input_normalizer", "target_normalizer"):
            src, dst = getattr(self.world_model, name), getattr(self.twin, name)
            dst.set_statistics(src.loc.expand_as(dst.loc), src.scale.expand_as(dst.scale))

    def parameters(self) -> list[nn.Parameter]:
        return list(self._twin_params.values())

    def canonical(self) -> dict[str, torch.Tensor]:
        return {
            name: self._twin_params[name].view(TWINS, *p.shape)
            for name, p in self.model_params.items()
        }

    @staticmethod
    def _expand(x: torch.Tensor, feature_dim: bool) -> torch.Tensor:
        if feature_dim:
            return x.unsqueeze(-2).expand(*x.shape[:-1], TWINS, x.shape[-1])
        return x.unsqueeze(-1).expand(*x.shape, TWINS)

    def step(self, batch: TensorDictBase, hyper: torch.Tensor):
        keys = self._keys
        observation = batch.get(keys.observation)
        action = batch.get(keys.action)
        nll = -self.twin.log_prob(
            self._expand(observation, True),
            self._expand(action, action.ndim == observation.ndim),
            self._expand(batch.get(keys.next_observation), True),
        )
        mask = self.world_model.agent_mask(batch)
        if mask is not None:
            mask = mask.expand(*mask.shape[:-1], TWINS)
        # Columns are reduced independently and summed: one call = base loss + sample loss.
        coefficients = {name: hyper[:, i] for name, i in self.index.items()}
        objective = self.loss_module.objective(nll, mask, **coefficients)
        mean, worst = column_stats(nll, mask)
        finite = torch.isfinite(mean) & torch.isfinite(worst)
        return objective, finite, mean.unsqueeze(-1), worst.unsqueeze(-1)


def make_twins(
    world_model: nn.Module, loss_module: LossModule, names: list[str], vectorize: str
) -> _TwinsBase:
    """Builds the twins: ``"batched"``, ``"vmap"`` or ``"auto"`` (batched when supported)."""
    if vectorize not in ("auto", "batched", "vmap"):
        raise ValueError(f"vectorize must be 'auto', 'batched' or 'vmap', got {vectorize!r}")
    batched_ok = BatchedTwins.supports(world_model)
    if vectorize == "batched" and not batched_ok:
        raise ValueError(
            "vectorize='batched' needs a single-agent GaussianWorldModel; use 'vmap' (or 'auto') "
            f"for a {type(world_model).__name__}"
        )
    if vectorize == "batched" or (vectorize == "auto" and batched_ok):
        return BatchedTwins(world_model, loss_module, names)
    return VmapTwins(world_model, loss_module, names)
