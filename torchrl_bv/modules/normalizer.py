"""Per-feature affine normalisation whose statistics are fitted once, stored as buffers."""

from __future__ import annotations

import torch
from torch import nn

from torchrl_bv.modules.stacking import check_num_learners, repeat_learners


class Normalizer(nn.Module):
    """Feature-wise ``(x - loc) / scale`` with statistics fitted from data.

    The statistics ``loc``/``scale`` are buffers (saved in the ``state_dict``, stacked by
    :meth:`tensordict.TensorDict.from_module`); ``shift``, ``inv_scale`` and
    ``log_scale_sum`` are non-persistent buffers derived from them so that the hot path
    is a single fused op. Change the statistics with :meth:`fit`, :meth:`set_statistics`
    or ``load_state_dict`` (which refresh the derived buffers), not by writing into them.
    Until then the normaliser is the identity. Constant features (standard deviation
    below ``eps``) get ``scale = 1`` so that they are centred but never divided by ~0.

    Args:
        shape (sequence of int): shape of the statistics, e.g. ``(D,)`` or ``(A, D)``
            (the trailing dims of the data).

    Keyword Args:
        eps (float): features with a standard deviation below ``eps`` are treated as
            constant. Defaults to ``1e-6``.

    Examples:
        >>> import torch
        >>> norm = Normalizer((2,))
        >>> x = torch.tensor([[0.0, 5.0], [2.0, 5.0]])
        >>> _ = norm.fit(x)
        >>> norm(x)
        tensor([[-1.,  0.],
                [ 1.,  0.]])
    """

    def __init__(self, shape: tuple[int, ...], *, eps: float = 1e-6) -> None:
        super().__init__()
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps!r}.")
        self.eps = float(eps)
        self.register_buffer("loc", torch.zeros(shape))
        self.register_buffer("scale", torch.ones(shape))
        # Derived from loc/scale, kept so that the hot path is one fused op per call.
        self.register_buffer("shift", torch.zeros(shape), persistent=False)
        self.register_buffer("inv_scale", torch.ones(shape), persistent=False)
        self.register_buffer("log_scale_sum", torch.zeros(shape[:-1]), persistent=False)
        self.register_load_state_dict_post_hook(_refresh_after_load)

    @torch.no_grad()
    def _refresh(self) -> None:
        self.inv_scale.copy_(self.scale.reciprocal())
        self.shift.copy_(-self.loc * self.inv_scale)
        self.log_scale_sum.copy_(self.scale.log().sum(-1))

    @torch.no_grad()
    def set_statistics(self, loc: torch.Tensor, scale: torch.Tensor) -> Normalizer:
        """Sets ``loc`` and ``scale`` (``scale > 0``) directly; returns ``self``.

        Use this (or :meth:`fit`, or ``load_state_dict``) rather than writing into the
        buffers, which would leave the derived buffers stale.
        """
        scale = torch.as_tensor(scale, dtype=self.scale.dtype, device=self.scale.device)
        if not bool((scale > 0).all()):
            raise ValueError("Normalizer.set_statistics: scale must be > 0 everywhere.")
        self.loc.copy_(loc)
        self.scale.copy_(scale)
        self._refresh()
        return self

    @torch.no_grad()
    def fit(self, x: torch.Tensor, weight: torch.Tensor | None = None) -> Normalizer:
        """Sets ``loc``/``scale`` to the (weighted) mean and std of ``x`` over its batch dims.

        Args:
            x (Tensor): data of shape ``[*B, *shape]``.
            weight (Tensor, optional): non-negative sample weights of shape
                ``[*B, *shape[:-1]]`` (e.g. a validity mask); ``None`` weighs all equally.

        Returns:
            ``self``.
        """
        # float64 sums: float32 squares of values beyond ~1e19 (or sums of many beyond
        # ~1e17) overflow, which gave an infinite or NaN scale.
        event = self.loc.ndim
        x = x.reshape(-1, *x.shape[x.ndim - event :]).to(torch.float64)
        if weight is None:
            weight = torch.ones(x.shape[:-1], dtype=x.dtype, device=x.device)
        else:
            weight = weight.reshape(-1, *weight.shape[weight.ndim - event + 1 :]).to(x.dtype)
        w = weight.unsqueeze(-1)
        total = w.sum(0).clamp_min(1.0)
        mean = (w * x).sum(0) / total
        var = (w * (x - mean) ** 2).sum(0) / total
        std = var.sqrt()
        scale = torch.where(std < self.eps, torch.ones_like(std), std)
        return self.set_statistics(mean.to(self.loc.dtype), scale.to(self.scale.dtype))

    @torch.no_grad()
    def stacked(self, num_learners: int, *, agents: bool) -> Normalizer:
        """The statistics for ``num_learners`` learners, learner-major (a new normaliser).

        Args:
            num_learners: learners ``T`` of the stack.

        Keyword Args:
            agents: the statistics' leading dimension is an agent dimension ``A`` (it becomes
                ``T A``); else a learner dimension ``T`` is added.

        Examples:
            >>> norm = Normalizer((2,)).set_statistics(torch.tensor([1.0, 2.0]), torch.ones(2))
            >>> norm.stacked(2, agents=False).loc
            tensor([[1., 2.],
                    [1., 2.]])
        """
        num_learners = check_num_learners(num_learners)
        loc, scale = (
            repeat_learners(t, num_learners, agents=agents) for t in (self.loc, self.scale)
        )
        stacked = Normalizer(tuple(loc.shape), eps=self.eps)
        stacked.to(device=self.loc.device, dtype=self.loc.dtype)
        return stacked.set_statistics(loc, scale)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalises ``x``."""
        return torch.addcmul(self.shift, x, self.inv_scale)

    def inverse(self, x: torch.Tensor) -> torch.Tensor:
        """Maps normalised values back to the data space."""
        return torch.addcmul(self.loc, x, self.scale)


def _refresh_after_load(module: Normalizer, incompatible_keys) -> None:
    # A module-level function (not a lambda) keeps the module picklable.
    module._refresh()
