"""t-Adam's update on explicit tensors: the form that :func:`torch.compile` traces.

:meth:`TAdam.step <torchrl_bv.optim.TAdam.step>` reads the gradients from ``p.grad`` and
keeps the moments in flat buffers; neither can sit inside one compiled graph with the
model's forward and backward. :func:`tadam_update_` is the same update on tensors handed to
it (gradients from :func:`torch.func.grad`), op for op in the order of ``TAdam``'s flat step,
so that, run eagerly, it gives the same bits as ``TAdam.step`` (``tests/test_compile.py``
checks it) and, compiled, it differs from it only by the rounding of the fused kernels.

The two scalars of a step that depend on the step count and the learning rate
(:func:`tadam_scalars`, computed in Python in float64 as ``TAdam`` does) enter as
one-element tensors, so neither the growing step nor a changing learning rate makes
:func:`torch.compile` recompile (and the compiled loops load them instead of recomputing
two ``pow`` per vector of elements).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch

__all__ = ["STATE_TENSORS", "tadam_scalars", "tadam_update_"]

#: The per-parameter state tensors of :class:`~torchrl_bv.optim.TAdam` that an update reads
#: or writes, in the order :func:`tadam_update_` takes them (``max_exp_avg_sq`` only with
#: AMSGrad; ``dof`` and ``dim_plus_dof`` only with a finite ``k_dof``).
STATE_TENSORS = ("exp_avg", "exp_avg_sq", "max_exp_avg_sq", "W_t", "dof", "dim_plus_dof")


def tadam_scalars(options: Mapping[str, Any], step: int) -> tuple[float, float]:
    """``(step_size, eps_scaled)`` of t-Adam's step number ``step`` (counted from 1).

    The parameter update is ``p += step_size * m / (sqrt(v) + eps_scaled)``, i.e. Adam's
    bias-corrected step ``-lr / bc1 * m / (sqrt(v) / bc2 + eps)`` with one pass less; the
    same float64 arithmetic as :class:`~torchrl_bv.optim.TAdam`.

    Examples:
        >>> step_size, eps_scaled = tadam_scalars({"betas": (0.9, 0.999), "eps": 1e-8,
        ...                                        "lr": 0.1}, 1)
        >>> round(step_size, 6), round(eps_scaled / 1e-8, 6)  # -lr * sqrt(0.001) / 0.1
        (-0.031623, 0.031623)
    """
    beta1, beta2 = options["betas"]
    bias_corr2_sqrt = math.sqrt(1.0 - beta2**step)
    eps_scaled = options["eps"] * bias_corr2_sqrt
    step_size = -options["lr"] * bias_corr2_sqrt / (1.0 - beta1**step)
    return step_size, eps_scaled


def tadam_update_(
    options: Mapping[str, Any],
    params: Sequence[torch.Tensor],
    grads: Sequence[torch.Tensor],
    state: Mapping[str, Sequence[torch.Tensor]],
    step_size: torch.Tensor,
    eps_scaled: torch.Tensor,
) -> None:
    """One t-Adam step of one parameter group, in place, from explicit gradients.

    Args:
        options: the group's options (``betas``, ``eps``, ``weight_decay``, ``amsgrad``,
            ``k_dof``, ``stacked_dims``), as in ``TAdam.param_groups``.
        params: the group's parameters (updated in place).
        grads: their gradients.
        state: state name (:data:`STATE_TENSORS`) -> one tensor per parameter, updated in
            place (``W_t`` included).
        step_size: :func:`tadam_scalars`'s ``step_size`` of this step, a one-element
            tensor of the parameters' dtype (every parameter of the group shares the step
            count).
        eps_scaled: its ``eps_scaled``, the same kind of tensor.

    Examples:
        >>> import torch
        >>> from torchrl_bv.optim import TAdam
        >>> w = torch.nn.Parameter(torch.zeros(2, 3))
        >>> opt = TAdam([w], lr=0.1, stacked_dims=1)
        >>> g = torch.tensor([[1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]])
        >>> state = opt._init_state(w, opt.param_groups[0])
        >>> scalars = [torch.tensor([x]) for x in tadam_scalars(opt.param_groups[0], 1)]
        >>> with torch.no_grad():
        ...     tadam_update_(opt.param_groups[0], [w], [g],
        ...                   {name: [state[name]] for name in ("exp_avg", "exp_avg_sq", "W_t",
        ...                                                     "dof", "dim_plus_dof")},
        ...                   *scalars)
        >>> state["W_t"]  # as TAdam.step gives (see its example)
        tensor([8.1000, 8.1000])
    """
    beta1, beta2 = options["betas"]
    eps, amsgrad, ndim = options["eps"], options["amsgrad"], options["stacked_dims"]
    weight_decay = options["weight_decay"]
    step_size, eps_scaled = step_size.reshape(()), eps_scaled.reshape(())
    if weight_decay != 0:
        grads = [g.add(p, alpha=weight_decay) for g, p in zip(grads, params)]
    exp_avgs, exp_avg_sqs = state["exp_avg"], state["exp_avg_sq"]

    if options["k_dof"] == math.inf:
        for m, g in zip(exp_avgs, grads):
            m.lerp_(g, 1.0 - beta1)
    else:
        for i, (m, v, g) in enumerate(zip(exp_avgs, exp_avg_sqs, grads)):
            dev = torch.sub(g, m)
            dev = dev.mul(dev)
            dev = dev.div(torch.add(v, eps))
            wt = dev.reshape(*dev.shape[:ndim], -1).sum(-1)
            # TAdam._one_minus_betaw, element for element
            big_w = state["W_t"][i]
            w_t = torch.add(wt, state["dof"][i]).reciprocal().mul(state["dim_plus_dof"][i])
            w_sum = big_w + w_t
            one_minus = big_w.div(w_sum).neg().add(1.0)
            big_w.copy_(w_sum.mul(beta1))
            m.lerp_(g, one_minus.reshape(*one_minus.shape, *((1,) * (m.dim() - ndim))))

    for i, (p, m, v, g) in enumerate(zip(params, exp_avgs, exp_avg_sqs, grads)):
        v.mul_(beta2)
        v.addcmul_(g, g, value=1.0 - beta2)
        if amsgrad:
            max_sq = state["max_exp_avg_sq"][i]
            if float(amsgrad) != 1.0:
                max_sq.mul_(float(amsgrad))
            max_sq.copy_(torch.maximum(max_sq, v))
            denom = torch.sqrt(max_sq)
        else:
            denom = torch.sqrt(v)
        denom = denom.add(eps_scaled)
        p.add_(step_size * m / denom)  # TAdam's addcdiv: p + value * m / denom
