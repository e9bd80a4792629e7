"""t-Adam: Adam with a Student-t robust first moment, for one or several stacked learners."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch.optim import Optimizer

from torchrl_bv._checks import is_int
from torchrl_bv.optim._flat import FlatState

__all__ = ["TAdam"]


class TAdam(Optimizer):
    r"""t-Adam (Ilboudo, Kobayashi & Sugimoto, IEEE TNNLS 2020).

    The first moment of Adam is replaced by a Student-t weighted mean: a gradient far from
    the running mean (measured by the squared deviation scaled by the second moment, summed
    over the parameter's ``d`` elements) receives a small weight, so outlier gradients move
    the momentum little. With ``dof = k_dof * d`` degrees of freedom::

        w_t    = (d + dof) / (dof + sum((g - m)^2 / (v + eps)))
        beta_w = W / (W + w_t);   W <- beta1 * (W + w_t),   W_0 = beta1 / (1 - beta1)
        m      <- beta_w * m + (1 - beta_w) * g

    The rest is Adam (bias-corrected steps, optional AMSGrad and L2 weight decay). Defaults,
    hyperparameters and state names follow the authors' reference implementation
    ``tmomentum.TAdam`` step for step; ``k_dof=math.inf`` gives plain Adam's first moment.

    Unlike the reference, which reduces over the whole tensor, ``stacked_dims=n`` treats the
    first ``n`` dimensions of every parameter as indexing *independent learners* (for
    example the two twin world models of :class:`~torchrl_bv.meta.TwinMetaOptimizer`,
    stored as one ``[2, ...]`` parameter): ``d``, ``dof`` and ``W`` are then per learner
    slice, so one step on a stacked parameter equals separate steps on each slice. The
    update never synchronises with the device (no ``.item()``). When a group's parameters
    share a dtype and device and a step count, the moments live in one flat buffer per
    group (the state entries are views of it, see ``torchrl_bv/optim/_flat.py``), so every
    element-wise op is one kernel over the whole group, with the same arithmetic bit for bit
    as ``torch._foreach_*`` ops over the separate tensors (the path taken otherwise).

    Per-parameter state (``torch.save``/``torch.load(weights_only=True)``-safe): ``step``
    (int), ``exp_avg``, ``exp_avg_sq`` (and ``max_exp_avg_sq`` with AMSGrad), ``W_t`` (shape
    of the stacked dims), ``dim`` (float ``d``), ``dof`` and ``dim_plus_dof`` (0-d tensors,
    the latter cached so that a step needs no host-to-device copy).

    Args:
        params: parameters or parameter-group dicts to optimise.

    Keyword Args:
        lr: learning rate (``>= 0``). Default: ``1e-3``.
        k_dof: degrees-of-freedom scale (``> 0`` or ``math.inf``). Default: ``1.0``.
        betas: coefficients of the running averages, each in ``[0, 1)``.
            Default: ``(0.9, 0.999)``.
        eps: term added to denominators (``>= 0``). Default: ``1e-8``.
        weight_decay: L2 penalty added to the gradient. Default: ``0``.
        amsgrad: ``False``, ``True`` or a decay factor in ``[0, 1]`` for the running maximum
            of the second moment, as in the reference. Default: ``False``.
        stacked_dims: number of leading dimensions indexing independent learners.
            Default: ``0`` (the whole tensor is one learner).

    Examples:
        >>> import torch
        >>> from torchrl_bv.optim import TAdam
        >>> w = torch.nn.Parameter(torch.zeros(2, 3))  # two learners with 3 weights each
        >>> opt = TAdam([w], lr=0.1, stacked_dims=1)
        >>> w.grad = torch.tensor([[1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]])
        >>> opt.step()
        >>> opt.state[w]["W_t"]  # one Student-t weight per learner
        tensor([8.1000, 8.1000])
        >>> w.abs().max().item() < 1e-6  # the first step trusts an empty momentum very little
        True
    """

    def __init__(
        self,
        params: Iterable[torch.Tensor] | Iterable[dict[str, Any]],
        lr: float = 1e-3,
        k_dof: float = 1.0,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
        amsgrad: bool | float = False,
        *,
        stacked_dims: int = 0,
    ) -> None:
        if not lr >= 0.0:
            raise ValueError(f"lr must be >= 0, got {lr!r}")
        if not eps >= 0.0:
            raise ValueError(f"eps must be >= 0, got {eps!r}")
        if len(betas) != 2:
            raise ValueError(f"betas must be a pair (beta1, beta2), got {betas!r}")
        for i, beta in enumerate(betas):
            if not 0.0 <= beta < 1.0:
                raise ValueError(f"betas[{i}] must be in [0, 1), got {beta!r}")
        if not (k_dof > 0.0 or k_dof == math.inf):
            raise ValueError(f"k_dof must be > 0 or math.inf, got {k_dof!r}")
        if not weight_decay >= 0.0:
            raise ValueError(f"weight_decay must be >= 0, got {weight_decay!r}")
        if not 0.0 <= float(amsgrad) <= 1.0:
            raise ValueError(f"amsgrad must be a bool or a float in [0, 1], got {amsgrad!r}")
        if not is_int(stacked_dims) or stacked_dims < 0:
            raise ValueError(f"stacked_dims must be an int >= 0, got {stacked_dims!r}")
        defaults = {
            "lr": lr,
            "k_dof": k_dof,
            "betas": tuple(betas),
            "eps": eps,
            "weight_decay": weight_decay,
            "amsgrad": amsgrad,
            "stacked_dims": stacked_dims,
        }
        super().__init__(params, defaults)
        self._flat: dict[int, FlatState] = {}  # id(group) -> its buffers (rebuilt on demand)
        for group in self.param_groups:
            for p in group["params"]:
                if p.dim() < group["stacked_dims"]:
                    raise ValueError(
                        f"stacked_dims={group['stacked_dims']} but a parameter has only "
                        f"{p.dim()} dimension(s) (shape {tuple(p.shape)})"
                    )

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Also the end of load_state_dict: the loaded state tensors replace the buffers' views.
        super().__setstate__(state)
        self._flat = {}

    def _init_state(self, p: torch.Tensor, group: dict[str, Any]) -> dict[str, Any]:
        state = self.state[p]
        lead = p.shape[: group["stacked_dims"]]
        beta1 = group["betas"][0]
        state["step"] = 0
        state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        if group["amsgrad"]:
            state["max_exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        state["W_t"] = torch.full(lead, beta1 / (1.0 - beta1), dtype=p.dtype, device=p.device)
        state["dim"] = float(p[(0,) * len(lead)].numel()) if p.numel() else 0.0
        if group["k_dof"] != math.inf:
            # Tensors of the parameter's dtype, as in the reference implementation; d + dof is
            # cached so that the step needs no host-to-device copy.
            state["dof"] = torch.full((), group["k_dof"] * state["dim"], dtype=p.dtype).to(p.device)
            state["dim_plus_dof"] = state["dim"] + state["dof"]
        return state

    @torch.no_grad()
    def step(self, closure: Callable[[], float] | None = None) -> float | None:
        """Performs a single optimisation step.

        Args:
            closure: optional callable that re-evaluates the model and returns the loss.

        Returns:
            The closure's loss, or ``None``.
        """
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            self._step_group(group)
        return loss

    def _step_group(self, group: dict[str, Any]) -> None:
        params, grads, states = [], [], []
        for p in group["params"]:
            if p.grad is None:
                continue
            if p.grad.is_sparse:
                raise RuntimeError("TAdam does not support sparse gradients")
            state = self.state[p]
            if len(state) == 0:
                state = self._init_state(p, group)
            params.append(p)
            grads.append(p.grad)
            states.append(state)
        if not params:
            return
        beta1, beta2 = group["betas"]
        lr, eps, amsgrad = group["lr"], group["eps"], group["amsgrad"]
        k_dof, ndim = group["k_dof"], group["stacked_dims"]

        exp_avgs = [s["exp_avg"] for s in states]
        exp_avg_sqs = [s["exp_avg_sq"] for s in states]
        for s in states:
            s["step"] += 1
        steps = {s["step"] for s in states}
        # p -= lr / bc1 * m / (sqrt(v) / bc2 + eps) is applied as
        # p -= (lr * bc2 / bc1) * m / (sqrt(v) + eps * bc2): one pass over the data less.
        if len(steps) == 1:  # the usual case: one scalar per op instead of a list
            step = steps.pop()
            bias_corr2_sqrt = math.sqrt(1.0 - beta2**step)
            eps_scaled: float | list[float] = eps * bias_corr2_sqrt
            step_size: float | list[float] = -lr * bias_corr2_sqrt / (1.0 - beta1**step)
            if FlatState.supports(params, grads):
                flat = self._flat_state(group, params, states)
                self._step_flat(group, flat, grads, states, eps_scaled, step_size)
                return
        else:
            corr2 = [math.sqrt(1.0 - beta2 ** s["step"]) for s in states]
            eps_scaled = [eps * c for c in corr2]
            step_size = [-lr * c / (1.0 - beta1 ** s["step"]) for s, c in zip(states, corr2)]

        if group["weight_decay"] != 0:
            grads = torch._foreach_add(grads, params, alpha=group["weight_decay"])

        # First moment.
        if k_dof == math.inf:
            torch._foreach_lerp_(exp_avgs, grads, 1.0 - beta1)
        else:
            dev = torch._foreach_sub(grads, exp_avgs)
            torch._foreach_mul_(dev, dev)
            torch._foreach_div_(dev, torch._foreach_add(exp_avg_sqs, eps))
            # Reduce each learner's slice: [*lead, -1].sum(-1) (the whole tensor if ndim=0).
            wt = [d.reshape(*d.shape[:ndim], -1).sum(-1) for d in dev]
            one_minus = self._one_minus_betaw(states, wt, beta1)
            # m <- betaw * m + (1 - betaw) * g, with betaw broadcast over each learner slice.
            weights = [
                w.reshape(*w.shape, *((1,) * (m.dim() - ndim))) for w, m in zip(one_minus, exp_avgs)
            ]
            torch._foreach_lerp_(exp_avgs, grads, weights)

        # Second moment.
        torch._foreach_mul_(exp_avg_sqs, beta2)
        torch._foreach_addcmul_(exp_avg_sqs, grads, grads, value=1.0 - beta2)
        if amsgrad:
            max_sqs = [s["max_exp_avg_sq"] for s in states]
            if float(amsgrad) != 1.0:
                torch._foreach_mul_(max_sqs, float(amsgrad))
            torch._foreach_maximum_(max_sqs, exp_avg_sqs)
            denom = torch._foreach_sqrt(max_sqs)
        else:
            denom = torch._foreach_sqrt(exp_avg_sqs)
        torch._foreach_add_(denom, eps_scaled)
        torch._foreach_addcdiv_(params, exp_avgs, denom, step_size)

    def _flat_state(
        self, group: dict[str, Any], params: list[torch.Tensor], states: list[dict[str, Any]]
    ) -> FlatState:
        """The group's flat buffers, (re)built if the parameters or state tensors changed."""
        flat = self._flat.get(id(group))
        if flat is None or not flat.matches(params, states):
            names = ["exp_avg", "exp_avg_sq"] + (["max_exp_avg_sq"] if group["amsgrad"] else [])
            flat = self._flat[id(group)] = FlatState(params, states, names)
        return flat

    def _step_flat(
        self,
        group: dict[str, Any],
        flat: FlatState,
        grads: list[torch.Tensor],
        states: list[dict[str, Any]],
        eps_scaled: float,
        step_size: float,
    ) -> None:
        """The step of :meth:`_step_group` on flat buffers: the same ops, fewer kernels.

        Each line does what the foreach op of the same name does there, over the whole
        group at once; shape-dependent ops run on the per-parameter views.
        """
        beta1, beta2 = group["betas"]
        eps, amsgrad, ndim = group["eps"], group["amsgrad"], group["stacked_dims"]
        buf, views = flat.flat, flat.views
        grad, exp_avg, exp_avg_sq = buf["grad"], buf["exp_avg"], buf["exp_avg_sq"]
        torch._foreach_copy_(views["grad"], grads)
        if group["weight_decay"] != 0:
            torch._foreach_add_(views["grad"], flat.params, alpha=group["weight_decay"])

        if group["k_dof"] == math.inf:
            exp_avg.lerp_(grad, 1.0 - beta1)
        else:
            dev, scratch = buf["work"], buf["denom"]
            torch.sub(grad, exp_avg, out=dev)
            dev.mul_(dev)
            dev.div_(torch.add(exp_avg_sq, eps, out=scratch))
            wt = [d.reshape(*d.shape[:ndim], -1).sum(-1) for d in views["work"]]
            one_minus = self._one_minus_betaw(states, wt, beta1)
            weights = [
                w.reshape(*w.shape, *((1,) * (m.dim() - ndim)))
                for w, m in zip(one_minus, views["exp_avg"])
            ]
            torch._foreach_lerp_(views["exp_avg"], views["grad"], weights)

        exp_avg_sq.mul_(beta2)
        exp_avg_sq.addcmul_(grad, grad, value=1.0 - beta2)
        denom = buf["denom"]
        if amsgrad:
            max_sq = buf["max_exp_avg_sq"]
            if float(amsgrad) != 1.0:
                max_sq.mul_(float(amsgrad))
            torch.maximum(max_sq, exp_avg_sq, out=max_sq)
            torch.sqrt(max_sq, out=denom)
        else:
            torch.sqrt(exp_avg_sq, out=denom)
        denom.add_(eps_scaled)
        torch._foreach_addcdiv_(flat.params, views["exp_avg"], views["denom"], step_size)

    @staticmethod
    def _one_minus_betaw(
        states: list[dict[str, Any]], wt: list[torch.Tensor], beta1: float
    ) -> list[torch.Tensor] | tuple[torch.Tensor, ...]:
        """Updates every ``W_t`` in place from the summed deviations; returns ``1 - beta_w``."""
        big_w = [s["W_t"] for s in states]
        dofs = [s["dof"] for s in states]
        if len({w.shape for w in big_w}) == 1 and len({w.dtype for w in big_w}) == 1:
            # All weights share a shape: a handful of ops on one stacked [P, *lead] tensor is
            # much cheaper than the same ops as foreach calls over P tiny tensors.
            lead = (1,) * big_w[0].dim()
            dof = torch.stack(dofs).view(-1, *lead)
            dim_plus_dof = torch.stack([s["dim_plus_dof"] for s in states]).view(-1, *lead)
            w_t = (torch.stack(wt) + dof).reciprocal_().mul_(dim_plus_dof)
            big = torch.stack(big_w)
            w_sum = big + w_t
            one_minus = big.div_(w_sum).neg_().add_(1.0).unbind(0)
            torch._foreach_copy_(big_w, w_sum.mul_(beta1).unbind(0))
            return one_minus
        torch._foreach_add_(wt, dofs)
        torch._foreach_reciprocal_(wt)
        torch._foreach_mul_(wt, [s["dim_plus_dof"] for s in states])
        w_sum = torch._foreach_add(big_w, wt)
        one_minus = torch._foreach_div(big_w, w_sum)
        torch._foreach_neg_(one_minus)
        torch._foreach_add_(one_minus, 1.0)
        torch._foreach_mul_(w_sum, beta1)
        torch._foreach_copy_(big_w, w_sum)
        return one_minus

    @torch.no_grad()
    def copy_learner_(self, src: int, dst: int) -> None:
        """Overwrites learner ``dst``'s optimiser state with learner ``src``'s, in place.

        Only for groups with ``stacked_dims >= 1``; ``src``/``dst`` index the first stacked
        dimension. The parameters themselves are not touched (copy them separately).

        Args:
            src: index of the learner whose state is kept.
            dst: index of the learner that receives it.

        Examples:
            >>> import torch
            >>> from torchrl_bv.optim import TAdam
            >>> w = torch.nn.Parameter(torch.zeros(2, 3))
            >>> opt = TAdam([w], stacked_dims=1)
            >>> w.grad = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
            >>> opt.step()
            >>> opt.copy_learner_(0, 1)
            >>> torch.equal(opt.state[w]["exp_avg"][0], opt.state[w]["exp_avg"][1])
            True
        """
        for group in self.param_groups:
            if group["stacked_dims"] < 1:
                raise ValueError("copy_learner_ needs stacked_dims >= 1 in every group")
            for p in group["params"]:
                for value in self.state.get(p, {}).values():
                    if isinstance(value, torch.Tensor) and value.dim() >= 1:
                        value[dst].copy_(value[src])
