"""Flat buffers behind t-Adam's moments: one kernel per update op instead of one per tensor.

On a CPU, ``torch._foreach_*`` ops loop over their tensors (one kernel each), so a t-Adam
step over ``P`` small parameters pays ``P`` kernel launches per op; for the world models
of this library that overhead, not the arithmetic, was most of the step. :class:`FlatState`
keeps a group's moments (``exp_avg``, ``exp_avg_sq``, ``max_exp_avg_sq``) as views of one
flat buffer each, plus flat scratch buffers, so that element-wise ops run once over the
buffer.

The arithmetic is unchanged bit for bit: element-wise ops compute every element from the
same elements with the same formula wherever it sits in memory, and the ops whose result
depends on a tensor's shape (the per-learner sums, the lerp with per-learner weights, the
parameter update) still run on views of exactly the parameter's shape. Every segment starts
at a multiple of 512 bytes, the alignment of a separate allocation, so that kernels that
look at alignment (vectorised loads) see the same layout as before.

The state dict keeps its layout: its tensors are the per-parameter views. A state tensor
replaced from outside (``load_state_dict``, a deep copy) no longer points into the buffer;
:meth:`FlatState.matches` notices and the optimiser rebuilds the buffers from the state.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

__all__ = ["ALIGN_BYTES", "FlatState"]

ALIGN_BYTES = 512  # the CUDA caching allocator's block alignment; CPU allocations use 64


class FlatState:
    """One flat buffer per moment of a parameter group, the state entries its views.

    Args:
        params: the group's parameters that have a gradient this step (dense, contiguous,
            one dtype and device).
        states: their optimiser states (same order); ``names`` entries are moved into the
            buffers and replaced by views.
        names: the state entries to flatten, e.g. ``("exp_avg", "exp_avg_sq")``.

    Attributes:
        flat: state name -> flat buffer; also ``"grad"`` (the gradients, copied in each
            step), ``"work"`` and ``"denom"`` (scratch).
        views: the same names -> per-parameter views of the parameters' shapes.

    Examples:
        >>> import torch
        >>> p, q = torch.zeros(2, 3), torch.zeros(5)
        >>> states = [{"exp_avg": torch.ones(2, 3)}, {"exp_avg": torch.full((5,), 2.0)}]
        >>> flat = FlatState([p, q], states, ("exp_avg",))
        >>> flat.flat["exp_avg"].shape  # each segment starts 128 float32 apart
        torch.Size([256])
        >>> states[1]["exp_avg"].data_ptr() == flat.views["exp_avg"][1].data_ptr()
        True
        >>> flat.matches([p, q], states)
        True
        >>> states[0]["exp_avg"] = torch.ones(2, 3)  # replaced from outside
        >>> flat.matches([p, q], states)
        False
    """

    SCRATCH = ("grad", "work", "denom")

    def __init__(
        self,
        params: Sequence[torch.Tensor],
        states: Sequence[dict[str, Any]],
        names: Sequence[str],
    ) -> None:
        reference = params[0]
        align = max(1, ALIGN_BYTES // reference.element_size())
        offsets, total = [], 0
        for p in params:
            offsets.append(total)
            total += -(-p.numel() // align) * align
        self.params = list(params)
        self.names = tuple(names)
        self.flat: dict[str, torch.Tensor] = {}
        self.views: dict[str, list[torch.Tensor]] = {}
        for name in (*self.names, *self.SCRATCH):
            # Zeros: the padding between segments then stays finite in every op.
            buffer = torch.zeros(total, dtype=reference.dtype, device=reference.device)
            self.flat[name] = buffer
            self.views[name] = [
                buffer[start : start + p.numel()].view(p.shape) for start, p in zip(offsets, params)
            ]
        for name in self.names:
            for state, view in zip(states, self.views[name]):
                view.copy_(state[name])
                state[name] = view
        self._pointers = [[view.data_ptr() for view in self.views[n]] for n in self.names]

    @staticmethod
    def supports(params: Sequence[torch.Tensor], grads: Sequence[torch.Tensor]) -> bool:
        """Dense contiguous parameters and gradients of one dtype and device."""
        first = params[0]
        return all(
            p.dtype == first.dtype
            and p.device == first.device
            and p.layout == torch.strided
            and p.is_contiguous()
            and g.is_contiguous()
            for p, g in zip(params, grads)
        )

    def matches(self, params: Sequence[torch.Tensor], states: Sequence[dict[str, Any]]) -> bool:
        """Whether these parameters and states are still the ones laid out in the buffers."""
        if len(params) != len(self.params):
            return False
        if any(p is not q for p, q in zip(params, self.params)):
            return False
        return all(
            state[name].data_ptr() == pointer
            for name, pointers in zip(self.names, self._pointers)
            for state, pointer in zip(states, pointers)
        )
