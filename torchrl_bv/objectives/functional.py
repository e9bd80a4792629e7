"""Pure, vmappable maths of the Mean / Worst / IDMO / SPMO objectives.

Every function takes a per-sample NLL tensor ``nll`` of shape ``[*B, M]`` (``M`` model
columns, e.g. agents) and an optional boolean ``mask`` of the same shape; columns are
reduced independently over the batch dims ``*B``. ``alpha``/``beta`` may be Python
floats or (0-d) tensors, so the functions run under :func:`torch.vmap` with one
coefficient per vmapped learner. Nothing here synchronises with the device.

Examples:
    >>> import torch
    >>> nll = torch.tensor([[1.0], [2.0], [4.0]])
    >>> shifted, u = utopia_shift(nll)
    >>> shifted.squeeze(-1), u
    (tensor([0., 1., 3.]), tensor([1.]))
    >>> mean, worst = column_mean(shifted), column_worst(shifted)
    >>> idmo(mean, worst, 0.5)  # (0 + 1 + 3) / 3 + 0.5 * 3
    tensor(2.8333)
"""

from __future__ import annotations

import torch

__all__ = [
    "column_mean",
    "column_worst",
    "idmo",
    "spmo",
    "spmo_mean_branch",
    "utopia_shift",
]


def _flat(x: torch.Tensor) -> torch.Tensor:
    return x if x.ndim == 2 else x.reshape(-1, x.shape[-1])


def utopia_shift(
    nll: torch.Tensor,
    mask: torch.Tensor | None = None,
    utopia: float | torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Shifts ``nll`` by the utopia point: ``l_i = nll_i - u`` per column.

    Args:
        nll (Tensor): ``[*B, M]`` per-sample negative log-likelihoods.
        mask (Tensor, optional): ``[*B, M]`` boolean validity; invalid samples neither
            set ``u`` nor appear in the output (they are zeroed).
        utopia (float or Tensor, optional): fixed utopia point; ``None`` (default) uses
            the per-column batch minimum of ``nll`` over valid samples, detached.

    Returns:
        ``(l, u)`` with ``l`` shaped like ``nll`` and ``u`` of shape ``[M]``.
    """
    if utopia is None:
        detached = _flat(nll.detach())
        if mask is None:
            u = detached.amin(0)
        else:
            detached = torch.where(_flat(mask), detached, torch.full_like(detached, torch.inf))
            u = detached.amin(0)
            # A column without any valid sample has no minimum; any finite u works there.
            u = torch.where(torch.isfinite(u), u, torch.zeros_like(u))
    else:
        u = torch.as_tensor(utopia, dtype=nll.dtype, device=nll.device).expand(nll.shape[-1])
    shifted = nll - u
    if mask is not None:
        # Select rather than multiply: masked entries may hold non-finite values.
        shifted = torch.where(mask, shifted, torch.zeros_like(shifted))
    return shifted, u


def column_mean(loss: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Per-column mean over the batch dims of valid samples: ``[*B, M] -> [M]``."""
    flat = _flat(loss)
    if mask is None:
        return flat.mean(0)
    m = _flat(mask)
    total = torch.where(m, flat, torch.zeros_like(flat)).sum(0)
    return total / m.sum(0).clamp_min(1).to(flat.dtype)


def column_worst(loss: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Per-column maximum over valid samples (0 for a column with none): ``[M]``."""
    flat = _flat(loss)
    if mask is None:
        return flat.amax(0)
    m = _flat(mask)
    worst = torch.where(m, flat, torch.full_like(flat, -torch.inf)).amax(0)
    return torch.where(m.any(0), worst, torch.zeros_like(worst))


def idmo(mean: torch.Tensor, worst: torch.Tensor, alpha: float | torch.Tensor) -> torch.Tensor:
    """``sum_m (L_mean[m] + alpha * L_worst[m])``: the inter-data multi-objective form."""
    if isinstance(alpha, torch.Tensor):
        return torch.addcmul(mean, worst, alpha).sum(-1)
    return torch.add(mean, worst, alpha=alpha).sum(-1)


def spmo(
    mean: torch.Tensor,
    worst: torch.Tensor,
    alpha: float | torch.Tensor,
    beta: float | torch.Tensor,
) -> torch.Tensor:
    """``sum_m max(L_mean, alpha L_worst) + beta (L_mean + alpha L_worst)`` (statistics form)."""
    weighted = alpha * worst
    return (torch.maximum(mean, weighted) + beta * (mean + weighted)).sum(-1)


def spmo_mean_branch(
    mean: torch.Tensor, worst: torch.Tensor, alpha: float | torch.Tensor
) -> torch.Tensor:
    """Fraction of columns whose SPMO maximum is attained by the mean branch.

    A comparison, so the result never carries a gradient. Ties count as the mean branch
    (``L_mean >= alpha * L_worst``), e.g. every column when ``alpha = 0``.
    """
    with torch.no_grad():
        return torch.ge(mean, worst * alpha).mean(-1, dtype=mean.dtype)
