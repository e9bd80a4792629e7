"""Several learners of one architecture as one agent-batched model (``stacked`` copies).

A model of ``A`` agents (``A = 1`` for a single agent) stacked ``T`` times is one model
of ``T A`` agents, learner-major: learner ``t`` owns agents ``t A .. t A + A - 1``, each
with its own weights, so one batched matrix product per layer evaluates all ``T``
learners. The twins of :class:`~torchrl_bv.meta.TwinMetaOptimizer` are such a stack
(``T = 1 + num_samples``); a population of learners stacks the same way.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

from torchrl_bv._checks import is_int

__all__ = ["check_num_learners", "check_stacked", "repeat_learners"]


def repeat_learners(
    x: torch.Tensor, num_learners: int, *, agents: bool, dim: int = 0
) -> torch.Tensor:
    """``x`` for every learner of a stack: learner-major, at dimension ``dim``.

    Without an agent dimension (``agents=False``) a new learner dimension of size
    ``num_learners`` is inserted at ``dim`` (a view); with one (``agents=True``, the agents
    at ``dim``) the ``A`` agents are repeated ``num_learners`` times, giving ``T A`` there.

    Examples:
        >>> x = torch.tensor([[1, 2], [3, 4]])  # [A=2, D=2]
        >>> repeat_learners(x, 2, agents=True).tolist()
        [[1, 2], [3, 4], [1, 2], [3, 4]]
        >>> repeat_learners(x, 3, agents=False, dim=1).shape  # [*B=2, T=3, D=2]
        torch.Size([2, 3, 2])
    """
    x = x.unsqueeze(dim).expand(*x.shape[:dim], num_learners, *x.shape[dim:])
    if not agents:
        return x
    return x.reshape(*x.shape[:dim], num_learners * x.shape[dim + 1], *x.shape[dim + 2 :])


def check_num_learners(num_learners: int) -> int:
    """Returns ``num_learners`` if it is a positive int, else raises :class:`ValueError`."""
    if not is_int(num_learners) or num_learners < 1:
        raise ValueError(f"num_learners must be a positive int, got {num_learners!r}.")
    return num_learners


def check_stacked(stacked: nn.Module, parts: Iterable[nn.Module], owner: type) -> None:
    """Raises :class:`NotImplementedError` if ``stacked`` holds state outside ``parts``.

    ``stacked`` is a deep copy whose ``parts`` were replaced by their stacked versions;
    any other parameter or buffer (e.g. one a subclass added) was copied unstacked, so the
    subclass must override ``stacked`` to say how it stacks.
    """
    known = {id(t) for part in parts for t in (*part.parameters(), *part.buffers())}
    for name, tensor in (*stacked.named_parameters(), *stacked.named_buffers()):
        if id(tensor) not in known:
            raise NotImplementedError(
                f"{owner.__name__}.stacked does not know how to stack {name!r}; override "
                "stacked() to stack it"
            )
