"""The Mean, Worst, IDMO and SPMO negative-log-likelihood losses (one loss family).

All four are points of the SPMO scalarisation of the per-column statistics
``(L_mean, L_worst)`` of the utopia-shifted NLLs: Mean is ``alpha = beta = 0``, Worst is
``alpha = 1, beta = 0``, IDMO is the augmentation term alone. The shared machinery (keys,
masks, reductions, coefficients, metrics) is :class:`~torchrl_bv.objectives.common.NLLLossBase`.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torchrl.objectives.common import LossModule

from torchrl_bv.objectives import functional as F
from torchrl_bv.objectives.common import Coefficient, NLLLossBase

__all__ = ["ALPHA", "BETA", "IDMOLoss", "MeanNLLLoss", "SPMOLoss", "WorstNLLLoss"]

#: The trade-off weight between the mean and the worst statistic.
ALPHA = Coefficient(0.5, 0.0, 1.0, hint=" (pass allow_alpha_above_one=True to go above 1)")
#: SPMO's augmentation weight.
BETA = Coefficient(1e-4, 0.0, math.inf, low_open=True)
_ALPHA_UNBOUNDED = Coefficient(0.5, 0.0, math.inf)


def _alpha_bounds(allow_alpha_above_one: bool) -> dict[str, Coefficient]:
    if not isinstance(allow_alpha_above_one, bool):
        raise ValueError(f"allow_alpha_above_one must be a bool, got {allow_alpha_above_one!r}.")
    return {"alpha": _ALPHA_UNBOUNDED} if allow_alpha_above_one else {}


class MeanNLLLoss(NLLLossBase, LossModule):
    """The conventional loss: ``sum_m mean_i l_i`` (utopia-shifted mean NLL per column).

    Args:
        world_model (ProbabilisticWorldModel): the model trained, e.g. a
            :class:`~torchrl_bv.modules.GaussianWorldModel`.

    Keyword Args:
        utopia (float, optional): fixed utopia point; ``None`` (default) uses the batch
            minimum NLL per column, detached. The shift changes the value, not the
            gradient, of the mean.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``
            (per-sample ``l_i``, shaped like the batch); see :class:`NLLLossBase`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> _ = torch.manual_seed(0)
        >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
        >>> td = TensorDict(observation=torch.randn(10, 3), action=torch.randn(10, 1),
        ...                 next=TensorDict(observation=torch.randn(10, 3), batch_size=[10]),
        ...                 batch_size=[10])
        >>> out = MeanNLLLoss(model)(td)
        >>> bool(torch.isclose(out["loss_nll"], out["nll_mean"] - out["utopia"]))
        True
        >>> out["loss_nll"].backward()
    """

    def __init__(
        self, world_model: nn.Module, *, utopia: float | None = None, reduction: str | None = None
    ) -> None:
        super().__init__(world_model, utopia=utopia, reduction=reduction)

    def _scalarize(self, loss, mask):
        return F.column_mean(loss, mask)


class WorstNLLLoss(NLLLossBase, LossModule):
    """The worst-case loss: ``sum_m max_i l_i``; only the arg-max sample gets a gradient.

    Args:
        world_model (ProbabilisticWorldModel): the model trained, e.g. a
            :class:`~torchrl_bv.modules.GaussianWorldModel`.

    Keyword Args:
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``
            (per-sample ``l_i``, shaped like the batch); see :class:`NLLLossBase`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
        >>> td = TensorDict(observation=torch.randn(10, 3), action=torch.randn(10, 1),
        ...                 next=TensorDict(observation=torch.randn(10, 3), batch_size=[10]),
        ...                 batch_size=[10])
        >>> out = WorstNLLLoss(model)(td)
        >>> bool(torch.isclose(out["loss_nll"], out["nll_worst"] - out["utopia"]))
        True
    """

    fixed_coefficients = {"alpha": 1.0, "beta": 0.0}

    def __init__(
        self, world_model: nn.Module, *, utopia: float | None = None, reduction: str | None = None
    ) -> None:
        super().__init__(world_model, utopia=utopia, reduction=reduction)

    def _scalarize(self, loss, mask):
        return F.column_worst(loss, mask)


class IDMOLoss(NLLLossBase, LossModule):
    """Inter-data multi-objective loss ``sum_m (L_mean + alpha * L_worst)``.

    Args:
        world_model (ProbabilisticWorldModel): the model trained, e.g. a
            :class:`~torchrl_bv.modules.GaussianWorldModel`.

    Keyword Args:
        alpha (float): trade-off weight in ``[0, 1]``, settable later
            (``loss.alpha = 0.3``, validated). Defaults to ``0.5``.
        allow_alpha_above_one (bool): accept ``alpha > 1``. Defaults to ``False``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``
            (per-sample ``l_i``, shaped like the batch); see :class:`NLLLossBase`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
        >>> td = TensorDict(observation=torch.randn(10, 3), action=torch.randn(10, 1),
        ...                 next=TensorDict(observation=torch.randn(10, 3), batch_size=[10]),
        ...                 batch_size=[10])
        >>> loss = IDMOLoss(model, alpha=0.2)
        >>> loss.alpha = 0.3
        >>> out = loss(td)
        >>> float(out["alpha"])
        0.30000001192092896
        >>> mean = out["nll_mean"] - out["utopia"]
        >>> worst = out["nll_worst"] - out["utopia"]
        >>> bool(torch.isclose(out["loss_nll"], mean + 0.3 * worst))
        True
        >>> loss.alpha = 1.5
        Traceback (most recent call last):
        ...
        ValueError: alpha must be in [0, 1] (pass allow_alpha_above_one=True ...), got 1.5.
    """

    coefficients = {"alpha": ALPHA}

    def __init__(
        self,
        world_model: nn.Module,
        *,
        alpha: float = ALPHA.default,
        allow_alpha_above_one: bool = False,
        utopia: float | None = None,
        reduction: str | None = None,
    ) -> None:
        super().__init__(
            world_model,
            utopia=utopia,
            reduction=reduction,
            values={"alpha": alpha},
            bounds=_alpha_bounds(allow_alpha_above_one),
        )
        self.allow_alpha_above_one = allow_alpha_above_one

    def _scalarize(self, loss, mask, alpha):
        return F.idmo(F.column_mean(loss, mask), F.column_worst(loss, mask), alpha)


class SPMOLoss(NLLLossBase, LossModule):
    """Statistics-perspective loss ``sum_m max(L_mean, a L_worst) + b (L_mean + a L_worst)``.

    Args:
        world_model (ProbabilisticWorldModel): the model trained, e.g. a
            :class:`~torchrl_bv.modules.GaussianWorldModel`.

    Keyword Args:
        alpha (float): trade-off weight ``a`` in ``[0, 1]``, settable later. Defaults
            to ``0.5``.
        beta (float): augmentation weight ``b > 0``, settable later. Defaults to
            ``1e-4`` (the reference setup).
        allow_alpha_above_one (bool): accept ``alpha > 1`` (SPMO then reduces to
            ``a (1 + b) L_worst + b L_mean``). Defaults to ``False``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``
            (per-sample ``l_i``, shaped like the batch); see :class:`NLLLossBase`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
        >>> td = TensorDict(observation=torch.randn(10, 3), action=torch.randn(10, 1),
        ...                 next=TensorDict(observation=torch.randn(10, 3), batch_size=[10]),
        ...                 batch_size=[10])
        >>> loss = SPMOLoss(model, alpha=0.0, beta=0.5)
        >>> out = loss(td)  # alpha = 0: the mean branch, (1 + beta) * L_mean
        >>> bool(torch.isclose(out["loss_nll"], 1.5 * (out["nll_mean"] - out["utopia"])))
        True
        >>> float(out["spmo_mean_branch"])
        1.0
        >>> loss.beta = 0.0
        Traceback (most recent call last):
        ...
        ValueError: beta must be finite and > 0, got 0.0.
    """

    coefficients = {"alpha": ALPHA, "beta": BETA}

    def __init__(
        self,
        world_model: nn.Module,
        *,
        alpha: float = ALPHA.default,
        beta: float = BETA.default,
        allow_alpha_above_one: bool = False,
        utopia: float | None = None,
        reduction: str | None = None,
    ) -> None:
        super().__init__(
            world_model,
            utopia=utopia,
            reduction=reduction,
            values={"alpha": alpha, "beta": beta},
            bounds=_alpha_bounds(allow_alpha_above_one),
        )
        self.allow_alpha_above_one = allow_alpha_above_one

    def _scalarize(self, loss, mask, alpha, beta):
        return F.spmo(F.column_mean(loss, mask), F.column_worst(loss, mask), alpha, beta)

    def mean_branch(self, nll: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Share of columns with ``L_mean >= alpha L_worst`` (see the base class).

        Examples:
            >>> import torch
            >>> from torchrl_bv.modules import GaussianWorldModel
            >>> loss = SPMOLoss(GaussianWorldModel(2, 1), alpha=0.5)
            >>> float(loss.mean_branch(torch.tensor([[0.0], [1.0], [2.0]])))  # 1 >= 0.5 * 2
            1.0
        """
        shifted, _ = F.utopia_shift(nll, mask, self.utopia)
        return F.spmo_mean_branch(
            F.column_mean(shifted, mask), F.column_worst(shifted, mask), self.alpha
        )
