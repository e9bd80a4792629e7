"""Pure, vmappable maths of the Mean / Worst / IDMO / SPMO objectives.

The statistics take per-sample losses of shape ``[*B, M]`` (``M`` model columns, e.g.
agents) and an optional boolean ``mask`` of the same shape, and reduce every column
independently over the batch dims ``*B`` to ``[M]``; the scalarisations (:func:`idmo`,
:func:`spmo`) combine those per column (a loss sums its columns). ``alpha``/``beta`` may be Python
floats or (0-d) tensors, so the functions run under :func:`torch.vmap` with one
coefficient per vmapped learner. Nothing here synchronises with the device.

Examples:
    >>> import torch
    >>> nll = torch.tensor([[1.0], [2.0], [4.0]])
    >>> shifted, u = utopia_shift(nll)
    >>> shifted.squeeze(-1), u
    (tensor([0., 1., 3.]), tensor([1.]))
    >>> mean, worst = column_mean(shifted), column_worst(shifted)
    >>> idmo(mean, worst, 0.5)  # (0 + 1 + 3) / 3 + 0.5 * 3, one value per column
    tensor([2.8333])
    >>> column_cvar(shifted, q=2 / 3)  # mean of the worst two thirds: (3 + 1) / 2
    tensor([2.])
"""

from __future__ import annotations

import torch

__all__ = [
    "column_best",
    "column_count",
    "column_cvar",
    "column_cvar_weights",
    "column_mean",
    "column_mean_weights",
    "column_sum",
    "column_worst",
    "column_worst_weights",
    "sample_count",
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
        # A column without any valid sample has no minimum; any finite u works there.
        u = column_best(nll.detach(), mask)
    else:
        u = torch.as_tensor(utopia, dtype=nll.dtype, device=nll.device).expand(nll.shape[-1])
    shifted = nll - u
    if mask is not None:
        # Select rather than multiply: masked entries may hold non-finite values.
        shifted = torch.where(mask, shifted, torch.zeros_like(shifted))
    return shifted, u


def column_count(loss: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Number of valid samples per column, ``[M]``, in ``loss``'s dtype."""
    flat = _flat(loss)
    if mask is None:
        return torch.full_like(flat[0], flat.shape[0])
    return _flat(mask).sum(0).to(flat.dtype)


def column_sum(loss: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Per-column sum over valid samples: ``[*B, M] -> [M]`` (masked entries may be NaN)."""
    flat = _flat(loss)
    if mask is None:
        return flat.sum(0)
    # Select rather than multiply: masked entries may hold non-finite values.
    return torch.where(_flat(mask), flat, torch.zeros_like(flat)).sum(0)


def column_mean(loss: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Per-column mean over the batch dims of valid samples: ``[*B, M] -> [M]``."""
    if mask is None:
        return _flat(loss).mean(0)
    return column_sum(loss, mask) / column_count(loss, mask).clamp_min(1)


def column_worst(
    loss: torch.Tensor, mask: torch.Tensor | None = None, *, empty: float = 0.0
) -> torch.Tensor:
    """Per-column maximum over valid samples (``empty`` for a column with none): ``[M]``.

    NaN in a valid sample propagates. ``empty=-math.inf`` gives the identity of a running
    maximum (e.g. over chunks of a data set).
    """
    flat = _flat(loss)
    if mask is None:
        return flat.amax(0)
    m = _flat(mask)
    worst = torch.where(m, flat, torch.full_like(flat, -torch.inf)).amax(0)
    return torch.where(m.any(0), worst, torch.full_like(worst, empty))


def column_best(
    loss: torch.Tensor, mask: torch.Tensor | None = None, *, empty: float = 0.0
) -> torch.Tensor:
    """Per-column minimum over valid samples (``empty`` for a column with none): ``[M]``.

    NaN in a valid sample propagates. ``empty=math.inf`` gives the identity of a running
    minimum.
    """
    flat = _flat(loss)
    if mask is None:
        return flat.amin(0)
    m = _flat(mask)
    best = torch.where(m, flat, torch.full_like(flat, torch.inf)).amin(0)
    return torch.where(m.any(0), best, torch.full_like(best, empty))


def column_cvar(
    loss: torch.Tensor, mask: torch.Tensor | None = None, *, q: float | torch.Tensor
) -> torch.Tensor:
    """Per-column conditional value at risk: the mean of the worst ``q``-fraction, ``[M]``.

    With ``n`` valid samples sorted from the worst, ``l_(1) >= l_(2) >= ...``, the value
    is ``sum_j w_j l_(j)`` with ``w_j = clip(t - j + 1, 0, 1) / t`` and
    ``t = max(q n, 1)``: the ``floor(q n)`` worst samples in full and a fraction of the
    next, so the value is continuous in ``q``. ``q <= 1 / n`` gives the worst sample,
    ``q = 1`` the mean. A column without valid samples is 0.

    Args:
        loss (Tensor): ``[*B, M]`` per-sample losses.
        mask (Tensor, optional): ``[*B, M]`` boolean validity.
        q (float or Tensor): level in ``[0, 1]``; a tensor broadcasts against ``[M]``
            (e.g. one level per column, or a 0-d tensor under :func:`torch.vmap`).
    """
    flat = _flat(loss)
    ordered = _worst_first(flat, mask).values
    if mask is not None:
        # Invalid samples sort last and get a zero weight; select them out (0 * -inf).
        ordered = torch.where(torch.isneginf(ordered), torch.zeros_like(ordered), ordered)
    return (_tail_weights(flat, mask, q) * ordered).sum(0)


def _worst_first(flat: torch.Tensor, mask: torch.Tensor | None):
    """``flat`` sorted from the worst per column, invalid samples last (as ``-inf``)."""
    if mask is not None:
        flat = torch.where(_flat(mask), flat, torch.full_like(flat, -torch.inf))
    return flat.sort(0, descending=True)


def _tail_weights(flat: torch.Tensor, mask: torch.Tensor | None, q) -> torch.Tensor:
    """The CVaR weight ``w_j`` of the ``j``-th worst sample of every column, ``[N, M]``."""
    t = torch.as_tensor(q, dtype=flat.dtype, device=flat.device) * column_count(flat, mask)
    t = t.clamp_min(1.0)
    rank = torch.arange(flat.shape[0], dtype=flat.dtype, device=flat.device).unsqueeze(-1)
    return (t - rank).clamp(0.0, 1.0) / t


def sample_count(loss: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Number of positions of the batch valid in at least one column, a 0-d tensor.

    The count by which ``reduction="none"`` scales the per-sample terms (see
    :meth:`~torchrl_bv.objectives.NLLLossBase.forward`).

    Examples:
        >>> import torch
        >>> sample_count(torch.zeros(3, 2), torch.tensor([[True, False], [False, False],
        ...                                                [True, True]]))
        tensor(2.)
    """
    if mask is None:
        return torch.tensor(_flat(loss).shape[0], dtype=loss.dtype, device=loss.device)
    return _flat(mask).any(-1).sum().to(loss.dtype)


def column_mean_weights(loss: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Per-sample weights of :func:`column_mean`: ``1 / n`` on the ``n`` valid samples.

    The weights ``w`` of a statistic ``S`` are its (sub)gradient with respect to the
    per-sample losses, so ``S = sum_i w_i l_i`` per column (every statistic here is
    positively homogeneous); they are shaped like ``loss``, 0 where masked.

    Examples:
        >>> import torch
        >>> column_mean_weights(torch.zeros(4, 1), torch.tensor([[True], [True], [False],
        ...                                                      [True]])).squeeze(-1)
        tensor([0.3333, 0.3333, 0.0000, 0.3333])
    """
    flat = _flat(loss)
    weights = torch.ones_like(flat) / column_count(flat, mask).clamp_min(1)
    if mask is not None:
        weights = torch.where(_flat(mask), weights, torch.zeros_like(weights))
    return weights.reshape(loss.shape)


def column_worst_weights(loss: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Per-sample weights of :func:`column_worst`: 1 on the arg-max of every column.

    Tied maxima share the weight equally, as the gradient of :func:`column_worst`
    (``amax``) does; a column without valid samples has no weight.

    Examples:
        >>> import torch
        >>> column_worst_weights(torch.tensor([[1.0], [3.0], [3.0], [2.0]])).squeeze(-1)
        tensor([0.0000, 0.5000, 0.5000, 0.0000])
    """
    flat = _flat(loss)
    hits = flat == column_worst(flat, mask)
    if mask is not None:
        hits = hits & _flat(mask)
    weights = hits.to(flat.dtype)
    return (weights / weights.sum(0).clamp_min(1)).reshape(loss.shape)


def column_cvar_weights(
    loss: torch.Tensor, mask: torch.Tensor | None = None, *, q: float | torch.Tensor
) -> torch.Tensor:
    """Per-sample weights of :func:`column_cvar`: the tail weights ``w_j`` in place.

    The ``j``-th worst valid sample of a column gets ``w_j`` (so the weights are the
    gradient of :func:`column_cvar`, ties ordered as its sort orders them).

    Examples:
        >>> import torch
        >>> column_cvar_weights(torch.tensor([[0.0], [1.0], [3.0], [6.0]]), q=0.375).squeeze(-1)
        tensor([0.0000, 0.0000, 0.3333, 0.6667])
    """
    flat = _flat(loss)
    order = _worst_first(flat, mask).indices
    ranked = _tail_weights(flat, mask, q).expand_as(flat)
    weights = torch.zeros_like(flat).scatter(0, order, ranked)
    if mask is not None:  # a column without valid samples: t = 1 would weigh a masked one
        weights = torch.where(_flat(mask), weights, torch.zeros_like(weights))
    return weights.reshape(loss.shape)


def idmo(mean: torch.Tensor, worst: torch.Tensor, alpha: float | torch.Tensor) -> torch.Tensor:
    """``L_mean + alpha * L_worst`` per column: the inter-data multi-objective form."""
    if isinstance(alpha, torch.Tensor):
        return torch.addcmul(mean, worst, alpha)
    return torch.add(mean, worst, alpha=alpha)


def spmo(
    mean: torch.Tensor,
    worst: torch.Tensor,
    alpha: float | torch.Tensor,
    beta: float | torch.Tensor,
) -> torch.Tensor:
    """``max(L_mean, alpha L_worst) + beta (L_mean + alpha L_worst)`` per column."""
    weighted = alpha * worst
    return torch.maximum(mean, weighted) + beta * (mean + weighted)


def spmo_mean_branch(
    mean: torch.Tensor, worst: torch.Tensor, alpha: float | torch.Tensor
) -> torch.Tensor:
    """Fraction of columns whose SPMO maximum is attained by the mean branch.

    A comparison, so the result never carries a gradient. Ties count as the mean branch
    (``L_mean >= alpha * L_worst``), e.g. every column when ``alpha = 0``.
    """
    with torch.no_grad():
        return torch.ge(mean, worst * alpha).mean(-1, dtype=mean.dtype)
