"""A training step (forward, loss, backward and the t-Adam step) as one compiled graph.

The trainers' ``compile=True`` (:class:`~torchrl_bv.trainers.FixedAlphaTrainer`,
:class:`~torchrl_bv.meta.TwinMetaOptimizer`, :class:`~torchrl_bv.trainers.PopulationTrainer`;
recipe key ``train.compile``) runs every
mini-batch through a :class:`CompiledTrainStep`: the objective, its gradient
(:func:`torch.func.grad_and_value`) and t-Adam's update
(:func:`~torchrl_bv.optim.functional.tadam_update_`) traced by :func:`torch.compile` into one
graph, compiled once per run (per trainer) at the first mini-batch. A step of the small
models of this package is bound by per-operation overhead (a 3 x 100 MLP on 64 rows is
~9 MFLOP forward and backward); the compiled step runs as a few fused kernels.

**Numbers.** Compiled steps are not bitwise those of the eager step: inductor fuses and
reorders element-wise arithmetic (and the matrix products may take other kernels), so every
value differs by float32 rounding. ``tests/test_compile.py`` states and checks the tolerance
(:data:`RTOL`, :data:`ATOL` on the parameters after a few epochs, against the eager
trainer). The eager path (``compile=False``, the default) is unchanged, bit for bit.

**Recompilation.** The graph is specialised to the shapes of the first batch
(``dynamic=False``); the two scalars of the step that depend on the step count and the
learning rate are tensors filled before each step (``tadam_scalars``), and the loss
coefficients are tensors (buffers, or the twins' per-column values), so a changing
``alpha``, ``lr`` or step never recompiles. A batch of another size (an epoch's last,
partial batch) runs the same functional step uncompiled, whose numbers are bitwise those of
the eager trainer (no second compilation). :attr:`CompiledTrainStep.graphs` counts the
compilations.

**Fallback.** If :func:`torch.compile` is unavailable or fails, one line is logged (logger
``torchrl_bv.compile``) and :meth:`CompiledTrainStep.__call__` returns ``None`` from then
on: the trainer runs its eager step.

Only :class:`~torchrl_bv.optim.TAdam` (the trainers' default) is supported; for another
optimiser :func:`compile_unsupported` says why in one line and the trainer stays eager.
Tested on CPU only; written device-agnostic (CUDA untested; the population's eager step and
stacked validation layout are checked on torch's ``meta`` device,
``tests/test_cli_train_options.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import nn

from torchrl_bv._compile import NOT_COMPILED, LazyCompiled, log
from torchrl_bv.optim import TAdam
from torchrl_bv.optim.functional import STATE_TENSORS, tadam_scalars, tadam_update_

__all__ = [
    "ATOL",
    "RTOL",
    "CompiledTrainStep",
    "call_with_parameters",
    "compile_unsupported",
    "compiled_step_or_none",
]

#: Tolerance of compiled against eager training (``torch.testing.assert_close``), on the
#: parameters after 3 epochs of 16 steps (lr 1e-3) and on the per-epoch statistics.
RTOL, ATOL = 1e-4, 1e-5

_OPTIONS = ("betas", "eps", "weight_decay", "amsgrad", "k_dof", "stacked_dims")


class _Bound(nn.Module):
    """``fn(*args)`` as the forward of a module holding ``module``, for functional_call."""

    def __init__(self, module: nn.Module, fn: Callable) -> None:
        super().__init__()
        self.module = module
        self._fn = fn

    def forward(self, *args: Any) -> Any:
        return self._fn(*args)


def call_with_parameters(
    module: nn.Module, fn: Callable
) -> Callable[[Mapping[str, torch.Tensor]], Any]:
    """``call(tensors, *args)``: ``fn(*args)`` with ``module``'s parameters swapped for ``tensors``.

    ``tensors`` maps ``module``'s parameter names to the tensors to use instead (through
    :func:`torch.func.functional_call`, so a gradient with respect to them flows and
    :func:`torch.compile` traces it); the module is unchanged afterwards.

    Examples:
        >>> import torch
        >>> lin = torch.nn.Linear(2, 1, bias=False)
        >>> call = call_with_parameters(lin, lambda x: lin(x))
        >>> call({"weight": torch.ones(1, 2)}, torch.tensor([1.0, 2.0]))
        tensor([3.])
    """
    bound = _Bound(module, fn)

    def call(tensors: Mapping[str, torch.Tensor], *args: Any) -> Any:
        named = {f"module.{name}": value for name, value in tensors.items()}
        return torch.func.functional_call(bound, named, args, strict=False)

    return call


def compiled_step_or_none(
    objective: Callable[..., tuple[torch.Tensor, Any]],
    parameters: Mapping[str, nn.Parameter],
    optimizer: torch.optim.Optimizer,
    what: str,
    *,
    batch_size: int | None = None,
) -> CompiledTrainStep | None:
    """A trainer's :class:`CompiledTrainStep`, or ``None`` if ``optimizer`` is unsupported.

    An unsupported optimiser is said in one log line (the trainer then trains eagerly).
    """
    reason = compile_unsupported(optimizer)
    if reason is not None:
        log.warning("%s; training eagerly", reason)
        return None
    return CompiledTrainStep(objective, parameters, optimizer, what, batch_size=batch_size)


def compile_unsupported(optimizer: torch.optim.Optimizer) -> str | None:
    """Why a training step with ``optimizer`` cannot be compiled, or ``None`` if it can.

    Examples:
        >>> import torch
        >>> w = torch.nn.Parameter(torch.zeros(2))
        >>> compile_unsupported(TAdam([w])) is None
        True
        >>> compile_unsupported(torch.optim.Adam([w]))
        'compile=True needs optimizer_class=TAdam, got torch.optim.adam.Adam'
    """
    if type(optimizer) is not TAdam:
        cls = type(optimizer)
        return f"compile=True needs optimizer_class=TAdam, got {cls.__module__}.{cls.__qualname__}"
    return None


class CompiledTrainStep:
    """One training step compiled into one graph: objective, gradient, t-Adam update.

    ``step(batch, *extra)`` is ``objective`` evaluated on the optimiser's parameters, its
    gradient with respect to them, and one step of the optimiser, all in one call of a
    :func:`torch.compile`'d function (compiled at the first call); it returns the
    objective's auxiliary outputs (the batch statistics the trainer keeps) and leaves
    ``p.grad`` untouched. The optimiser's state stays the one ``TAdam`` keeps (same entries,
    same integer ``step``), so checkpoints are interchangeable with eager training and an
    eager step may follow a compiled one.

    A trainer of another kind (e.g. a population of models) adopts it by writing its
    objective as a function of named parameters (:func:`call_with_parameters` swaps them
    into its modules) and calling the step instead of ``backward()`` + ``optimizer.step()``.

    Args:
        objective: ``objective(params, batch, *extra) -> (loss, aux)``: the 0-d loss to
            minimise computed with ``params`` (name -> tensor, the names of
            ``parameters``) in place of the parameters, and ``aux`` (a tensor, or a tuple
            of tensors, not ``None``: :func:`torch.func.grad_and_value` refuses it),
            returned by the step. It must be traceable by :func:`torch.compile` without
            graph breaks.
        parameters: the parameters to train, by name; exactly the optimiser's.
        optimizer: a :class:`~torchrl_bv.optim.TAdam` over ``parameters``.
        what: what is compiled, for the log lines.

    Keyword Args:
        batch_size: the size of the batch's first dimension that is compiled; a batch of
            another size runs the same step uncompiled (bitwise the eager numbers, without
            a second compilation). ``None``: the size of the first batch.

    Attributes:
        compiled: the :class:`~torchrl_bv._compile.LazyCompiled` function (its
            ``compile_seconds``, ``graphs`` and ``failed``).

    Examples:
        >>> import torch
        >>> from torchrl_bv.optim import TAdam
        >>> w = torch.nn.Parameter(torch.zeros(3))
        >>> opt = TAdam([w], lr=0.1)
        >>> def objective(params, x):
        ...     loss = ((params["w"] - x) ** 2).sum()
        ...     return loss, loss.detach()
        >>> step = CompiledTrainStep(objective, {"w": w}, opt, "a toy step")
        >>> losses = [float(step(torch.ones(3))) for _ in range(3)]  # compiled at the first
        >>> losses[0], opt.state[w]["step"]
        (3.0, 3)
        >>> bool(w.abs().sum() > 0)
        True
    """

    def __init__(
        self,
        objective: Callable[..., tuple[torch.Tensor, Any]],
        parameters: Mapping[str, nn.Parameter],
        optimizer: TAdam,
        what: str,
        *,
        batch_size: int | None = None,
    ) -> None:
        reason = compile_unsupported(optimizer)
        if reason is not None:
            raise ValueError(reason)
        by_id = {id(p): name for name, p in parameters.items()}
        self.optimizer = optimizer
        self.groups = list(optimizer.param_groups)
        self.leaves = [p for group in self.groups for p in group["params"]]
        if sorted(map(id, self.leaves)) != sorted(by_id) or len(self.leaves) != len(by_id):
            raise ValueError("CompiledTrainStep: parameters must be exactly the optimizer's")
        self.names = [by_id[id(p)] for p in self.leaves]
        self.objective = objective
        self.batch_size = batch_size
        self._options = [tuple(group[k] for k in _OPTIONS) for group in self.groups]
        self._counts = [len(group["params"]) for group in self.groups]
        # (step_size, eps_scaled) of every group, filled before each step: tensors, so that
        # neither the step count nor the learning rate is a constant of the graph. Shape
        # [1]: torch.compile reads a 0-d float64 input as a constant.
        self._scalars = [
            torch.zeros(2, 1, dtype=g["params"][0].dtype, device=g["params"][0].device)
            for g in self.groups
        ]
        self.compiled = LazyCompiled(self._make_step(), what)

    @property
    def failed(self) -> str | None:
        """Why compilation failed (the step then returns ``None``), or ``None``."""
        return self.compiled.failed

    def _make_step(self) -> Callable:
        objective, names = self.objective, list(self.names)
        options = [dict(zip(_OPTIONS, values)) for values in self._options]
        counts = list(self._counts)

        def train_step(leaves, state, scalars, batch, *extra):
            def loss(tensors):
                return objective(dict(zip(names, tensors)), batch, *extra)

            grads, (_, aux) = torch.func.grad_and_value(loss, has_aux=True)(leaves)
            start = 0
            for group, count, (step_size, eps_scaled) in zip(options, counts, scalars):
                end = start + count
                tadam_update_(
                    group,
                    leaves[start:end],
                    grads[start:end],
                    {name: values[start:end] for name, values in state.items()},
                    step_size,
                    eps_scaled,
                )
                start = end
            return aux

        return train_step

    def _prepare(self) -> tuple[list, dict[str, list[torch.Tensor]]] | None:
        """The optimiser state for the step (created, own tensors), ``None`` if unusable."""
        opt = self.optimizer
        if [tuple(g[k] for k in _OPTIONS) for g in self.groups] != self._options:
            self._options = [tuple(g[k] for k in _OPTIONS) for g in self.groups]
            self.compiled = LazyCompiled(self._make_step(), self.compiled.what)
        if opt._flat:  # an eager step laid the moments out in flat buffers: own tensors again
            for group in self.groups:
                for p in group["params"]:
                    state = opt.state.get(p, {})
                    for name in ("exp_avg", "exp_avg_sq", "max_exp_avg_sq"):
                        if name in state:
                            state[name] = state[name].clone()
            opt._flat = {}
        states = []
        for group in self.groups:
            group_states = []
            for p in group["params"]:
                state = opt.state[p]
                if len(state) == 0:
                    state = opt._init_state(p, group)
                group_states.append(state)
            if any(s["step"] != group_states[0]["step"] for s in group_states):
                return None
            states.append(group_states)
        flat = [s for group_states in states for s in group_states]
        names = [n for n in STATE_TENSORS if n in flat[0]]
        return states, {name: [s[name] for s in flat] for name in names}

    def __call__(self, batch: Any, *extra: Any) -> Any:
        """One step on ``batch``; the objective's ``aux``, or ``None`` if not compiled.

        ``None`` means that nothing was done (compilation failed, now or before, or the
        optimiser's step counts differ within a group): the caller runs its eager step.
        """
        if self.compiled.failed is not None:
            return None
        prepared = self._prepare()
        if prepared is None:
            log.warning(
                "%s: the optimizer's step counts differ within a group; training eagerly",
                self.compiled.what,
            )
            self.compiled.failed = "step counts differ within a parameter group"
            return None
        states, state = prepared
        for group, group_states, scalars in zip(self.groups, states, self._scalars):
            step = group_states[0]["step"] + 1
            step_size, eps_scaled = tadam_scalars(group, step)
            scalars[0].fill_(step_size)
            scalars[1].fill_(eps_scaled)
        size = _leading_size(batch)
        if self.batch_size is None:
            self.batch_size = size
        args = (self.leaves, state, self._scalars, batch, *extra)
        with torch.no_grad():
            if size != self.batch_size:
                out = self.compiled.fn(*args)
            else:
                out = self.compiled.compiled_call(*args)
                if out is NOT_COMPILED:
                    return None
        for group_states in states:
            for state_i in group_states:
                state_i["step"] += 1
        return out


def _leading_size(batch: Any) -> int | None:
    shape = getattr(batch, "batch_size", None)
    if shape is None:
        shape = getattr(batch, "shape", None)
    return int(shape[0]) if shape is not None and len(shape) else None
