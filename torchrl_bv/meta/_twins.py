"""Two ways of training the twins as one stacked learner: torch.vmap, or a batched model.

Both hold the twins' parameters with a leading dimension of ``T`` (index 0: the base twin,
1..T-1: the sample twins; ``T = 2`` in the reference), train them with one stacked
optimiser (t-Adam with one learner per twin *and agent*, see :meth:`_TwinsBase.param_groups`)
and expose the same methods, so :class:`~torchrl_bv.meta.TwinMetaOptimizer` does not care
which one runs. Twins can be copied whole or per model column (agent), optimiser state
included, for per-agent winner decisions.

* :class:`VmapTwins` works for any world model with ``agent_log_prob``/``agent_mask``
  (single agent, groups, several groups): the model's parameters are one TensorDict of
  batch size ``[T]`` (``TensorDict.from_module(model)`` expanded ``T`` times), swapped into
  the model with ``to_module`` under :func:`torch.vmap`.
* :class:`BatchedTwins` is the fast path for a :class:`~torchrl_bv.modules.GaussianWorldModel`
  or a :class:`~torchrl_bv.modules.MultiGroupWorldModel` of them: the twins are ``T`` times
  the agents of the model's own stacked copy (``world_model.stacked(T)``: each agent owns
  its weights, evaluated by one batched matrix product per layer), so a twin step issues
  about as many kernels as a single model's step instead of paying vmap's per-operation
  cost (measured in ``benchmarks/bench_twin_epoch.py``). Columns of the losses are reduced
  independently and summed, so one call with a per-column ``alpha`` gives the sum of the
  ``T`` twins' losses.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule

from torchrl_bv._checks import is_int
from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel
from torchrl_bv.trainers.base import column_stats, learner_groups, learner_layout
from torchrl_bv.trainers.compiled import call_with_parameters

if TYPE_CHECKING:
    from torchrl_bv.meta.policy import BetaMetaPolicy

__all__ = [
    "BatchedTwins",
    "VmapTwins",
    "learner_groups",
    "learner_layout",
    "make_twins",
    "per_agent_names",
]

TWINS = 2  # the reference: one base and one sample twin
GROUP_SEPARATOR = "_"


def per_agent_names(world_model: nn.Module, prefix: str = "alpha") -> list[str]:
    """One hyperparameter name per model column, in the model's column order.

    ``alpha`` for a single agent, else ``alpha_<group>_<i>`` for agent ``i`` of a group.

    Examples:
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> per_agent_names(GaussianWorldModel(2, 1, group="adversary", n_agents=2))
        ['alpha_adversary_0', 'alpha_adversary_1']
    """
    names = []
    for sub in world_model.submodels():
        if sub.n_agents is None:
            names.append(prefix if sub.group is None else f"{prefix}{GROUP_SEPARATOR}{sub.group}")
        else:
            names += [
                f"{prefix}{GROUP_SEPARATOR}{sub.group}{GROUP_SEPARATOR}{i}"
                for i in range(sub.n_agents)
            ]
    return names


def coefficient_index(loss_module: LossModule, names: list[str]) -> dict[str, int | torch.Tensor]:
    """Maps the meta-policy's names to positions in the hyperparameter vector.

    The names are read from the loss's declaration (``loss_module.coefficients``, e.g.
    ``alpha``, ``beta``, ``q``): a declared name maps to its index; per-group names
    ``"<name>_<group>"`` (one for every agent group of the model) or per-agent names
    (:func:`per_agent_names` with ``prefix=<name>``) build a per-*column* index tensor
    ``[M]``, so that each group's (agent's) columns are trained with their own value (the
    losses reduce columns independently, so a ``[M]`` coefficient is exactly "one value
    per group", or per agent).

    Raises:
        ValueError: for a name the loss does not declare, or per-group (per-agent) names
            that do not name every group (agent) exactly once, or are mixed with the plain
            name.
    """
    declared = list(getattr(loss_module, "coefficients", {}))
    world_model = loss_module.world_model
    groups = [(sub.group, sub.num_columns) for sub in world_model.submodels()]
    index: dict[str, int | torch.Tensor] = {}
    split: dict[str, dict[str, int]] = {}  # coefficient -> {name: position}
    for i, name in enumerate(names):
        if name in declared:
            index[name] = i
            continue
        base = next((c for c in declared if name.startswith(f"{c}{GROUP_SEPARATOR}")), None)
        if base is None:
            raise ValueError(
                f"policy name {name!r} is not a coefficient of {type(loss_module).__name__}; "
                f"expected one of {declared}, '<name>{GROUP_SEPARATOR}<group>' or one per "
                f"agent ({per_agent_names(world_model, declared[0] if declared else 'alpha')})"
            )
        split.setdefault(base, {})[name] = i
    for base, by_name in split.items():
        per_group = [f"{base}{GROUP_SEPARATOR}{g}" for g, _ in groups]
        per_agent = per_agent_names(world_model, base)
        if base not in index and sorted(by_name) == sorted(per_agent) and len(per_agent) > 1:
            columns = [by_name[n] for n in per_agent]
        elif base not in index and sorted(by_name) == sorted(per_group):
            columns = [by_name[n] for n, (_, count) in zip(per_group, groups) for _ in range(count)]
        else:
            raise ValueError(
                f"per-group {base}s must name every group of the model exactly once, without "
                f"a plain {base!r}: expected {per_group} (or one per agent, {per_agent}), got "
                f"{list(by_name)}"
            )
        index[base] = torch.tensor(columns, dtype=torch.long)
    return index


def check_policy_ranges(loss_module: LossModule, policy: BetaMetaPolicy) -> None:
    """Raises :class:`ValueError` if a policy range leaves its coefficient's bounds."""
    bounds = loss_module.coefficient_bounds()
    for name, low, high in zip(policy.names, policy.low.tolist(), policy.high.tolist()):
        base = next(c for c in bounds if name == c or name.startswith(f"{c}{GROUP_SEPARATOR}"))
        spec = bounds[base]
        if low < spec.low or high > spec.high:
            raise ValueError(
                f"policy range of {name!r} is [{low:g}, {high:g}], but "
                f"{type(loss_module).__name__}.{base} must be {spec.describe()}"
            )


class _TwinsBase(ABC):
    """Shared bookkeeping: canonical ``[T, *shape]`` views of the twins' parameters."""

    def __init__(
        self,
        world_model: nn.Module,
        loss_module: LossModule,
        names: list[str],
        num_twins: int = TWINS,
    ) -> None:
        if not is_int(num_twins) or num_twins < 1:
            raise ValueError(f"num_twins must be a positive int, got {num_twins!r}")
        self.world_model = world_model
        self.loss_module = loss_module
        self.names = list(names)
        self.num_twins = num_twins
        self.index = coefficient_index(loss_module, self.names)
        self.model_params = dict(world_model.named_parameters())
        self.layout = learner_layout(world_model)

    @abstractmethod
    def parameters(self) -> list[nn.Parameter]:
        """The leaf tensors the optimiser updates (leading dimension ``T``)."""
        raise NotImplementedError

    @abstractmethod
    def _leaf_names(self) -> list[str]:
        """Model parameter names in the order of :meth:`parameters`."""
        raise NotImplementedError

    def param_groups(self) -> list[dict]:
        """:meth:`parameters` as optimiser groups with their number of learner dimensions.

        ``learner_dims`` is 1 (the twin dimension) for single-agent parameters and 2 (twin
        and agent) for agent-batched ones, so a t-Adam step treats every agent of every twin
        as its own learner, exactly as separate per-agent models would be stepped.
        """
        groups: dict[int, list[nn.Parameter]] = {}
        for name, leaf in zip(self._leaf_names(), self.parameters()):
            dims = 1 if self.layout[name][1] is None else 2
            groups.setdefault(dims, []).append(leaf)
        return [{"params": params, "learner_dims": dims} for dims, params in groups.items()]

    def refresh_normalizers(self) -> None:  # noqa: B027 (optional hook, no-op by default)
        """Re-reads anything the twins copied from the model besides its parameters."""

    @abstractmethod
    def canonical(self) -> dict[str, torch.Tensor]:
        """Model parameter name -> ``[T, *model_shape]`` view of the twins' values."""
        raise NotImplementedError

    def prepare(self, hyper: torch.Tensor):
        """What :meth:`step` needs of the round's hyperparameters ``[T, n]`` (once per round)."""
        return hyper

    @abstractmethod
    def step(self, batch: TensorDictBase, prepared):
        """All twins' losses summed (scalar), and per-twin batch statistics (detached).

        Returns:
            ``(loss, nll_mean [T, M], nll_worst [T, M])``.
        """
        raise NotImplementedError

    def named_leaves(self) -> dict[str, nn.Parameter]:
        """:meth:`parameters` by model parameter name."""
        return dict(zip(self._leaf_names(), self.parameters()))

    @abstractmethod
    def functional_step(self) -> Callable:
        """:meth:`step` as ``f(leaves, batch, prepared) -> (loss, (nll_mean, nll_worst))``.

        ``leaves`` maps the names of :meth:`named_leaves` to the tensors to use in their
        place, for :class:`~torchrl_bv.trainers.compiled.CompiledTrainStep`.
        """
        raise NotImplementedError

    @abstractmethod
    def functional_step_nll(self) -> Callable:
        """:meth:`step_nll` as ``f(leaves, batch, prepared)``, as :meth:`functional_step`.

        For :class:`~torchrl_bv.trainers.PopulationTrainer`'s compiled step.
        """
        raise NotImplementedError

    @abstractmethod
    def step_nll(self, batch: TensorDictBase, prepared):
        """:meth:`step`, also returning the per-sample NLL of every learner and column.

        Returns:
            ``(loss, nll_mean [T, M], nll_worst [T, M], nll [*B, T M], mask)``: ``nll``
            detached, learner-major columns (learner ``t`` owns columns ``t M .. t M + M -
            1``), ``mask`` laid out like it (``None``: all valid). Used by
            :class:`~torchrl_bv.trainers.PopulationTrainer` for the per-learner metrics
            that need the samples (the SPMO branch).
        """
        raise NotImplementedError

    def as_tensordict(self) -> TensorDict:
        """The canonical views as one TensorDict of batch size ``[T]`` (shares storage)."""
        return TensorDict(
            {tuple(n.split(".")): v.detach() for n, v in self.canonical().items()},
            batch_size=[self.num_twins],
        )

    @torch.no_grad()
    def load_into_model(self, index: int) -> None:
        """Writes twin ``index``'s parameters into the world model."""
        for name, value in self.canonical().items():
            self.model_params[name].copy_(value[index])

    def _slices(self, name: str, columns: list[int] | None) -> list[tuple]:
        """Index tuples behind the twin index that hold ``columns`` of parameter ``name``."""
        first, agents = self.layout[name]
        if columns is None:
            return [()]
        if agents is None:
            return [()] if first in columns else []
        return [(c - first,) for c in columns if first <= c < first + agents]

    @torch.no_grad()
    def copy(
        self,
        src: int,
        dst: int,
        columns: list[int] | None = None,
        optimizer: torch.optim.Optimizer | None = None,
    ) -> None:
        """Overwrites twin ``dst``'s parameters (and optimiser state) with twin ``src``'s.

        Args:
            src: index of the twin that is kept.
            dst: index of the twin that receives it.
            columns: model columns (agents) to copy; ``None`` copies the whole twin.
            optimizer: also copy this optimiser's per-learner state (every state tensor of
                a leaf is laid out like the leaf: twin, then agent).
        """
        views = self.canonical()
        leaves = dict(zip(self._leaf_names(), self.parameters()))
        for name, view in views.items():
            for rest in self._slices(name, columns):
                view[(dst, *rest)].copy_(view[(src, *rest)])
                if optimizer is None:
                    continue
                state = optimizer.state.get(leaves[name], {})
                for value in state.values():
                    if isinstance(value, torch.Tensor) and value.dim() > len(rest):
                        if value.shape[0] != self.num_twins:
                            raise ValueError(
                                f"{type(optimizer).__name__} holds a state tensor of shape "
                                f"{tuple(value.shape)} for {name!r}; cannot copy one twin's state"
                            )
                        value[(dst, *rest)].copy_(value[(src, *rest)])

    @torch.no_grad()
    def load_canonical(self, values: dict[str, torch.Tensor]) -> None:
        """Sets the twins from a ``canonical()``-shaped mapping."""
        for name, view in self.canonical().items():
            view.copy_(values[name])


class VmapTwins(_TwinsBase):
    """The twins as one parameter TensorDict ``[T]``, swapped into the model under vmap.

    ``TensorDict.from_module(world_model)`` (its parameters; the buffers, e.g. the
    normalisers' statistics, stay the model's own) expanded to ``T`` copies holds the
    optimiser's leaves; each step calls the model under :func:`torch.vmap` over them,
    ``to_module`` putting one twin's parameters in place.
    """

    def __init__(
        self,
        world_model: nn.Module,
        loss_module: LossModule,
        names: list[str],
        num_twins: int = TWINS,
    ) -> None:
        super().__init__(world_model, loss_module, names, num_twins)
        self._keys = [tuple(name.split(".")) for name in self.model_params]
        with torch.no_grad():
            stacked = TensorDict.from_module(world_model).select(*self._keys).detach()
            stacked = stacked.expand(num_twins).clone()
        self._stacked = stacked.apply(nn.Parameter)  # [T]: one leaf parameter per entry
        self._vmapped = torch.vmap(self._one, in_dims=(0, 0, None))

    def parameters(self) -> list[nn.Parameter]:
        return [self._stacked.get(key) for key in self._keys]

    def _leaf_names(self) -> list[str]:
        return list(self.model_params)

    def canonical(self) -> dict[str, torch.Tensor]:
        return dict(zip(self.model_params, self.parameters()))

    def _one(self, params: TensorDictBase, hyper: torch.Tensor, batch: TensorDictBase):
        """One twin's loss and batch statistics (``params``, ``hyper``: that twin's)."""
        with params.to_module(self.world_model):
            nll = -self.world_model.agent_log_prob(batch)
            mask = self.loss_module.valid_mask(batch)
            coefficients = {name: hyper[i] for name, i in self.index.items()}
            mean, worst = column_stats(nll, mask)
            return self.loss_module.objective(nll, mask, **coefficients), mean, worst

    def step(self, batch: TensorDictBase, prepared: torch.Tensor):
        objective, mean, worst = self._vmapped(self._stacked, prepared, batch)
        return objective.sum(), mean, worst

    def _one_nll(self, params: TensorDictBase, hyper: torch.Tensor, batch: TensorDictBase):
        """:meth:`_one`, and that twin's per-sample NLL ``[*B, M]`` (detached)."""
        with params.to_module(self.world_model):
            nll = -self.world_model.agent_log_prob(batch)
            mask = self.loss_module.valid_mask(batch)
            coefficients = {name: hyper[i] for name, i in self.index.items()}
            mean, worst = column_stats(nll, mask)
            objective = self.loss_module.objective(nll, mask, **coefficients)
            return objective, mean, worst, nll.detach()

    def step_nll(self, batch: TensorDictBase, prepared: torch.Tensor):
        return self._step_nll(self._stacked, batch, prepared)

    def _step_nll(self, stacked: TensorDictBase, batch: TensorDictBase, prepared: torch.Tensor):
        if not hasattr(self, "_vmapped_nll"):
            self._vmapped_nll = torch.vmap(self._one_nll, in_dims=(0, 0, None))
        objective, mean, worst, nll = self._vmapped_nll(stacked, prepared, batch)
        batch_shape = batch.batch_size
        nll = nll.movedim(0, -2).reshape(*batch_shape, -1)  # [*B, T M], learner-major
        mask = self.loss_module.valid_mask(batch)
        if mask is not None:
            mask = mask.unsqueeze(-2).expand(*batch_shape, self.num_twins, mask.shape[-1])
            mask = mask.reshape(*batch_shape, -1)
        return objective.sum(), mean, worst, nll, mask

    def functional_step(self) -> Callable:
        names, keys, twins = list(self.model_params), self._keys, self.num_twins

        def step(leaves, batch, prepared):
            stacked = TensorDict(
                {key: leaves[name] for key, name in zip(keys, names)}, batch_size=[twins]
            )
            objective, mean, worst = self._vmapped(stacked, prepared, batch)
            return objective.sum(), (mean, worst)

        return step

    def functional_step_nll(self) -> Callable:
        names, keys, twins = list(self.model_params), self._keys, self.num_twins

        def step(leaves, batch, prepared):
            stacked = TensorDict(
                {key: leaves[name] for key, name in zip(keys, names)}, batch_size=[twins]
            )
            return self._step_nll(stacked, batch, prepared)

        return step


class BatchedTwins(_TwinsBase):
    """The twins as ``T`` times the agents of the model's stacked copy (``stacked(T)``).

    A single-agent model becomes one model with ``T`` agents; a group of ``A`` agents (also
    each group of a :class:`~torchrl_bv.modules.MultiGroupWorldModel`) becomes one group of
    ``T A`` agents, twin ``t`` owning agents ``t A .. t A + A - 1``
    (:meth:`GaussianWorldModel.stacked <torchrl_bv.modules.GaussianWorldModel.stacked>`).
    The optimiser sees ``[T, *model_shape]`` leaves (t-Adam then reduces over each twin's,
    and each agent's, own slice, as for separate models); for a group, the copy's
    ``[T A, ...]`` weights are persistent views of those leaves.
    """

    def __init__(
        self,
        world_model: nn.Module,
        loss_module: LossModule,
        names: list[str],
        num_twins: int = TWINS,
    ) -> None:
        super().__init__(world_model, loss_module, names, num_twins)
        self._subs = world_model.submodels()
        # The model's own T-learner copy: its options, keys and activations are kept by
        # construction (NotImplementedError for state it cannot stack).
        self.twin: nn.Module = world_model.stacked(num_twins)
        self._copies = self.twin.submodels()
        twin_params = dict(self.twin.named_parameters())
        if set(twin_params) != set(self.model_params):
            raise ValueError(
                "BatchedTwins: the batched copy does not mirror the model's parameters"
            )
        self._leaves: dict[str, nn.Parameter] = {}
        for name, p in self.model_params.items():
            own = twin_params[name]
            if self.layout[name][1] is None:  # single agent: the copy's own [T, ...] weights
                self._leaves[name] = own
            else:  # [T A, ...] agents: a [T, A, ...] leaf, viewed by the copy
                self._leaves[name] = nn.Parameter(own.detach().view(num_twins, *p.shape))
        with torch.enable_grad():  # the views must carry the gradient to their leaves
            for name, leaf in self._leaves.items():
                if leaf is not twin_params[name]:
                    module_name, _, attr = name.rpartition(".")
                    module = self.twin.get_submodule(module_name)
                    module._parameters[attr] = leaf.view(twin_params[name].shape)
        self._columns = [sub.num_columns for sub in self._subs]

    @classmethod
    def supports(cls, world_model: nn.Module) -> bool:
        """A :class:`GaussianWorldModel` (or a :class:`MultiGroupWorldModel` of them).

        Subclasses too, as long as their columns come from ``log_prob`` (the batched step
        calls the stacked copy's ``log_prob``): a model whose group overrides
        ``agent_log_prob`` runs through :class:`VmapTwins`.
        """
        if isinstance(world_model, MultiGroupWorldModel):
            subs = world_model.submodels()
        elif isinstance(world_model, GaussianWorldModel):
            subs = [world_model]
        else:
            return False
        return all(
            isinstance(sub, GaussianWorldModel)
            and type(sub).agent_log_prob is GaussianWorldModel.agent_log_prob
            for sub in subs
        )

    @torch.no_grad()
    def refresh_normalizers(self) -> None:
        """Copies the model's fitted normalisation statistics into the batched copies."""
        for sub, twin in zip(self._subs, self._copies):
            for name in ("input_normalizer", "target_normalizer"):
                src, dst = getattr(sub, name), getattr(twin, name)
                dst.set_statistics(
                    *(sub.repeat_for_learners(t, self.num_twins, 0) for t in (src.loc, src.scale))
                )

    def parameters(self) -> list[nn.Parameter]:
        return list(self._leaves.values())

    def _leaf_names(self) -> list[str]:
        return list(self._leaves)

    def canonical(self) -> dict[str, torch.Tensor]:
        return {
            name: leaf.view(self.num_twins, *self.model_params[name].shape)
            for name, leaf in self._leaves.items()
        }

    def prepare(self, hyper: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-column loss coefficients ``[T M]`` (twin-major) from ``hyper [T, n]``."""
        columns = sum(self._columns)
        coefficients = {}
        for name, i in self.index.items():
            value = hyper[:, i]
            if value.dim() == 1:
                value = value.unsqueeze(-1).expand(self.num_twins, columns)
            coefficients[name] = value.reshape(-1)
        return coefficients

    def step(self, batch: TensorDictBase, prepared: dict[str, torch.Tensor]):
        objective, mean, worst, _, _ = self.step_nll(batch, prepared)
        return objective, mean, worst

    def step_nll(self, batch: TensorDictBase, prepared: dict[str, torch.Tensor]):
        dim = batch.batch_dims
        nlls = []
        for sub, twin in zip(self._subs, self._copies):
            keys = sub.tensor_keys
            lp = twin.log_prob(
                *(
                    sub.repeat_for_learners(batch.get(key), self.num_twins, dim)
                    for key in (keys.observation, keys.action, keys.next_observation)
                )
            )
            nlls.append(lp)
        batch_shape = batch.batch_size
        if len(nlls) == 1:
            nll = -nlls[0]
        else:  # [*B, T, M] twin-major, every group's columns in the model's order
            pieces = [n.view(*batch_shape, self.num_twins, m) for n, m in zip(nlls, self._columns)]
            nll = -torch.cat(pieces, -1).view(*batch_shape, -1)
        mask = self.loss_module.valid_mask(batch)
        if mask is not None:
            mask = mask.unsqueeze(-2).expand(*batch_shape, self.num_twins, mask.shape[-1])
            mask = mask.reshape(*batch_shape, -1)
        # Columns are reduced independently and summed: one call = the sum of the T losses.
        objective = self.loss_module.objective(nll, mask, **prepared)
        mean, worst = column_stats(nll, mask)
        return (
            objective,
            mean.view(self.num_twins, -1),
            worst.view(self.num_twins, -1),
            nll.detach(),
            mask,
        )

    def _functional(self, fn: Callable) -> Callable:
        """``fn(batch, prepared)`` (a step of the copy) as ``f(leaves, batch, prepared)``."""
        # an agent-batched leaf [T, A, ...] is the copy's [T A, ...] weight viewed
        shapes = dict(self.twin.named_parameters())
        shapes = {name: shapes[name].shape for name in self._leaves}
        call = call_with_parameters(self.twin, fn)

        def step(leaves, batch, prepared):
            tensors = {name: value.view(shapes[name]) for name, value in leaves.items()}
            return call(tensors, batch, prepared)

        return step

    def functional_step(self) -> Callable:
        call = self._functional(self.step)

        def step(leaves, batch, prepared):
            objective, mean, worst = call(leaves, batch, prepared)
            return objective, (mean, worst)

        return step

    def functional_step_nll(self) -> Callable:
        return self._functional(self.step_nll)


def make_twins(
    world_model: nn.Module,
    loss_module: LossModule,
    names: list[str],
    vectorize: str,
    num_twins: int = TWINS,
) -> _TwinsBase:
    """Builds ``num_twins`` twins: ``"batched"``, ``"vmap"`` or ``"auto"`` (batched if it can)."""
    if vectorize not in ("auto", "batched", "vmap"):
        raise ValueError(f"vectorize must be 'auto', 'batched' or 'vmap', got {vectorize!r}")
    batched_ok = BatchedTwins.supports(world_model)
    if vectorize == "batched" and not batched_ok:
        raise ValueError(
            "vectorize='batched' needs a GaussianWorldModel or a MultiGroupWorldModel of them "
            "(without an overridden agent_log_prob); use 'vmap' (or 'auto') for a "
            f"{type(world_model).__name__}"
        )
    if vectorize == "batched" or (vectorize == "auto" and batched_ok):
        try:
            return BatchedTwins(world_model, loss_module, names, num_twins)
        except NotImplementedError as err:  # a subclass whose state stacked() cannot stack
            if vectorize == "batched":
                raise ValueError(f"vectorize='batched': {err}; use 'vmap' (or 'auto')") from None
    return VmapTwins(world_model, loss_module, names, num_twins)
