"""Optimisers over stacked learners: which classes can step them, and how.

The trainers of :mod:`torchrl_bv.meta` step stacked learners (twins, agents) with one
optimiser; this module holds the rules.

The twins are one parameter set with a leading twin dimension (and an agent dimension for
agent-batched models) stepped by one optimiser, so that optimiser must be *element-wise*:
its update of a stacked ``[T, ...]`` parameter must equal ``T`` independent updates of the
slices. t-Adam reduces over a whole tensor and is told how many leading dimensions index
learners (``stacked_dims``); the torch optimisers of :data:`ELEMENTWISE` update every
element from its own gradient and state, with a scalar ``step`` count that all twins share
(they always step together). Copying one twin's state into another is the twins' own
``copy(..., optimizer=...)`` (``torchrl_bv/meta/_twins.py``).

Examples:
    >>> import torch
    >>> w = torch.nn.Parameter(torch.zeros(2, 3))
    >>> opt = make_optimizer(torch.optim.Adam, [w], lr=0.1, kwargs={}, stacked=True)
    >>> w.grad = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    >>> opt.step()
    >>> opt.state[w]["exp_avg"][1].abs().sum().item()  # twin 1 had no gradient
    0.0
"""

from __future__ import annotations

import inspect
from collections.abc import Iterable, Mapping
from typing import Any

import torch
from torch.optim import Optimizer

import torchrl_bv.optim
from torchrl_bv.optim.tadam import TAdam

__all__ = [
    "ELEMENTWISE",
    "check_optimizer_class",
    "make_optimizer",
    "public_name",
]

# Optimisers whose step of a stacked parameter is independent per element (exact classes:
# a subclass may override step).
ELEMENTWISE: tuple[type[Optimizer], ...] = (
    TAdam,
    torch.optim.Adam,
    torch.optim.AdamW,
    torch.optim.SGD,
    torch.optim.RMSprop,
    torch.optim.Adamax,
    torch.optim.NAdam,
    torch.optim.RAdam,
    torch.optim.Adagrad,
)


def public_name(cls: type) -> str:
    """``torch.optim.Adam`` rather than ``torch.optim.adam.Adam`` where the package exports it."""
    for package in (torch.optim, torchrl_bv.optim):
        if getattr(package, cls.__name__, None) is cls:
            return f"{package.__name__}.{cls.__name__}"
    return f"{cls.__module__}.{cls.__qualname__}"


def check_optimizer_class(optimizer_class: Any, *, stacked: bool) -> type[Optimizer]:
    """Returns ``optimizer_class`` if it can train the model (``stacked``: the twins).

    Raises:
        ValueError: not a :class:`torch.optim.Optimizer` subclass, one whose ``step`` needs
            a closure (LBFGS), or (``stacked``) not one of the element-wise optimisers of
            :data:`ELEMENTWISE`.
    """
    if not (isinstance(optimizer_class, type) and issubclass(optimizer_class, Optimizer)):
        raise ValueError(
            f"optimizer_class must be a torch.optim.Optimizer subclass, got {optimizer_class!r}"
        )
    if stacked and optimizer_class not in ELEMENTWISE:
        accepted = ", ".join(public_name(c) for c in ELEMENTWISE)
        raise ValueError(
            f"optimizer_class must be element-wise to step both twins as one stacked learner "
            f"(one of {accepted}), got {public_name(optimizer_class)}"
        )
    closure = inspect.signature(optimizer_class.step).parameters.get("closure")
    if closure is not None and closure.default is inspect.Parameter.empty:
        raise ValueError(
            f"optimizer_class must step without a closure (the trainers call step() after "
            f"backward()), got {public_name(optimizer_class)}, whose step needs one"
        )
    return optimizer_class


def make_optimizer(
    optimizer_class: type[Optimizer],
    params: Iterable[torch.Tensor] | Iterable[dict[str, Any]],
    *,
    lr: float,
    kwargs: Mapping[str, Any],
    stacked: bool,
) -> Optimizer:
    """``optimizer_class(params, lr=lr, **kwargs)`` with the learners t-Adam must keep apart.

    ``params`` are tensors or groups with a ``learner_dims`` entry (leading dimensions that
    index independent learners: twins, agents); t-Adam gets it as ``stacked_dims``, the
    element-wise torch optimisers need nothing. Plain tensors count as 1 learner dimension
    if ``stacked`` (the twins), else 0.

    Raises:
        ValueError: ``optimizer_class`` refuses ``kwargs`` (the message names it).
    """
    options = dict(kwargs)
    items = list(params)
    tensors = [p for p in items if not isinstance(p, Mapping)]
    groups = [dict(g) for g in items if isinstance(g, Mapping)]
    if tensors:
        groups.append({"params": tensors, "learner_dims": 1 if stacked else 0})
    for group in groups:
        dims = group.pop("learner_dims", 1 if stacked else 0)
        if optimizer_class is TAdam:
            group["stacked_dims"] = dims
    try:
        return optimizer_class(groups, lr=lr, **options)
    except TypeError as err:
        raise ValueError(
            f"optimizer_kwargs: {public_name(optimizer_class)} refused {sorted(kwargs)} ({err})"
        ) from None
