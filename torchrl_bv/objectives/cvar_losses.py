"""CVaR losses: the worst sample generalised to the mean of the worst ``q``-fraction.

The family of :data:`CVAR`: the forms of :mod:`torchrl_bv.objectives.family` with
``L_tail = L_cvar(q)`` (:func:`~torchrl_bv.objectives.functional.column_cvar`), the mean
of the ``q N`` largest utopia-shifted losses of a column: ``q <= 1 / N`` gives
``L_worst``, ``q = 1`` gives ``L_mean``, and the value is continuous in ``q``. ``q`` is a
coefficient of the tail, so every loss of the family declares it like ``alpha``, and the
twin learners can meta-optimise it (``BetaMetaPolicy({"q": (0, 1)})``), alone or with
``alpha``.
"""

from __future__ import annotations

from torchrl.objectives.common import LossModule

from torchrl_bv.objectives import functional as F
from torchrl_bv.objectives.common import Coefficient
from torchrl_bv.objectives.family import IDMOLossBase, SPMOLossBase, TailLossBase, TailStatistic

__all__ = ["CVAR", "Q", "CVaRIDMOLoss", "CVaRNLLLoss", "CVaRSPMOLoss", "CVaRTail"]

#: The CVaR level: the fraction of the worst samples averaged.
Q = Coefficient(0.1, 0.0, 1.0)
NLL_CVAR = "nll_cvar"


class CVaRTail(TailStatistic):
    """``CVaR_q``: the mean of the worst ``q``-fraction of every column, level ``q``.

    Reported (raw, summed over columns) as ``nll_cvar``.

    Examples:
        >>> import torch
        >>> l = torch.tensor([[0.0], [1.0], [3.0], [6.0]])
        >>> CVAR.value(l, None, q=0.5), CVAR.weights(l, None, q=0.5).squeeze(-1)
        (tensor([4.5000]), tensor([0.0000, 0.0000, 0.5000, 0.5000]))
    """

    coefficients = {"q": Q}
    metric = NLL_CVAR

    def value(self, loss, mask, q):
        """:func:`~torchrl_bv.objectives.functional.column_cvar` at level ``q``."""
        return F.column_cvar(loss, mask, q=q)

    def weights(self, loss, mask, q):
        """:func:`~torchrl_bv.objectives.functional.column_cvar_weights` at level ``q``."""
        return F.column_cvar_weights(loss, mask, q=q)


#: The tail statistic of the CVaR losses.
CVAR = CVaRTail()


class CVaRNLLLoss(TailLossBase, LossModule):
    """The CVaR loss ``sum_m CVaR_q(l)``: the mean of the worst ``q``-fraction per column.

    Args:
        world_model (ProbabilisticWorldModel): the model trained.

    Keyword Args:
        q (float or Tensor): level in ``[0, 1]`` (or one per model column), settable
            later and meta-optimisable. ``q <= 1/N`` is
            :class:`~torchrl_bv.objectives.WorstNLLLoss`, ``q = 1`` is
            :class:`~torchrl_bv.objectives.MeanNLLLoss`. Defaults to ``0.1``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``
            (``N w_i l_i`` with the tail weights ``w``); see :class:`NLLLossBase`.

    Examples:
        >>> import torch
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> loss = CVaRNLLLoss(GaussianWorldModel(3, 1), q=0.25)
        >>> nll = torch.tensor([[1.0], [2.0], [4.0], [7.0]])  # l = [0, 1, 3, 6]
        >>> loss.objective(nll)  # q N = 1: the worst sample
        tensor(6.)
        >>> loss.q = 1.0
        >>> loss.objective(nll)  # the mean
        tensor(2.5000)
    """

    tail = CVAR


class CVaRIDMOLoss(IDMOLossBase, LossModule):
    """IDMO with the CVaR statistic: ``sum_m (L_mean + alpha * CVaR_q)``.

    Args:
        world_model (ProbabilisticWorldModel): the model trained.

    Keyword Args:
        alpha (float or Tensor): trade-off weight in ``[0, 1]``. Defaults to ``0.5``.
        q (float or Tensor): CVaR level in ``[0, 1]``. Defaults to ``0.1``.
        allow_alpha_above_one (bool): accept ``alpha > 1``. Defaults to ``False``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``.

    Examples:
        >>> import torch
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> loss = CVaRIDMOLoss(GaussianWorldModel(3, 1), alpha=0.3, q=0.5)
        >>> nll = torch.tensor([[1.0], [2.0], [4.0], [7.0]])  # l = [0, 1, 3, 6]
        >>> loss.objective(nll)  # 2.5 + 0.3 * (6 + 3) / 2
        tensor(3.8500)
    """

    tail = CVAR


class CVaRSPMOLoss(SPMOLossBase, LossModule):
    """SPMO with the CVaR statistic: ``max(L_mean, a CVaR_q) + b (L_mean + a CVaR_q)``.

    Args:
        world_model (ProbabilisticWorldModel): the model trained.

    Keyword Args:
        alpha (float or Tensor): trade-off weight ``a`` in ``[0, 1]``. Defaults to ``0.5``.
        beta (float or Tensor): augmentation weight ``b > 0``. Defaults to ``1e-4``.
        q (float or Tensor): CVaR level in ``[0, 1]``. Defaults to ``0.1``.
        allow_alpha_above_one (bool): accept ``alpha > 1``. Defaults to ``False``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``.

    Examples:
        >>> import torch
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> loss = CVaRSPMOLoss(GaussianWorldModel(3, 1), alpha=1.0, beta=0.5, q=0.5)
        >>> nll = torch.tensor([[1.0], [2.0], [4.0], [7.0]])  # l = [0, 1, 3, 6]
        >>> loss.objective(nll)  # CVaR 4.5 >= mean 2.5: 4.5 + 0.5 * (2.5 + 4.5)
        tensor(8.)
        >>> per_sample = CVaRSPMOLoss(loss.world_model, alpha=1.0, beta=0.5, q=0.5,
        ...                           reduction="none")
        >>> per_sample.objective(nll) == loss.objective(nll)  # objective() is always "mean"
        tensor(True)
    """

    tail = CVAR
