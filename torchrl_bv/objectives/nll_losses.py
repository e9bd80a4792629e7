"""The Mean, Worst, IDMO and SPMO negative-log-likelihood losses.

The family of the maximum (:data:`WORST`): the forms of
:mod:`torchrl_bv.objectives.family` with ``L_tail = L_worst``. All four are points of
the SPMO scalarisation of the per-column statistics ``(L_mean, L_worst)`` of the
utopia-shifted NLLs: Mean is ``alpha = beta = 0``, Worst is ``alpha = 1, beta = 0``, IDMO
is the augmentation term alone. The shared machinery (keys, masks, reductions,
coefficients, metrics) is :class:`~torchrl_bv.objectives.common.NLLLossBase`.
"""

from __future__ import annotations

from torchrl.objectives.common import LossModule

from torchrl_bv.objectives import functional as F
from torchrl_bv.objectives.family import (
    ALPHA,
    BETA,
    IDMOLossBase,
    NLLLossFamily,
    SPMOLossBase,
    TailLossBase,
    TailStatistic,
)

__all__ = [
    "ALPHA",
    "BETA",
    "WORST",
    "IDMOLoss",
    "MeanNLLLoss",
    "SPMOLoss",
    "WorstNLLLoss",
    "WorstTail",
]


class WorstTail(TailStatistic):
    """The maximum of every column, ``L_worst = max_i l_i``; only the arg-max has weight.

    Tied maxima share the weight equally (the gradient of ``amax``).

    Examples:
        >>> import torch
        >>> l = torch.tensor([[0.0], [1.0], [3.0]])
        >>> WORST.value(l, None), WORST.weights(l, None).squeeze(-1)
        (tensor([3.]), tensor([0., 0., 1.]))
    """

    def value(self, loss, mask):
        """:func:`~torchrl_bv.objectives.functional.column_worst`."""
        return F.column_worst(loss, mask)

    def weights(self, loss, mask):
        """:func:`~torchrl_bv.objectives.functional.column_worst_weights`."""
        return F.column_worst_weights(loss, mask)


#: The tail statistic of Worst, IDMO and SPMO.
WORST = WorstTail()


class MeanNLLLoss(NLLLossFamily, LossModule):
    """The conventional loss: ``sum_m mean_i l_i`` (utopia-shifted mean NLL per column).

    Args:
        world_model (ProbabilisticWorldModel): the model trained, e.g. a
            :class:`~torchrl_bv.modules.GaussianWorldModel`.

    Keyword Args:
        utopia (float, optional): fixed utopia point; ``None`` (default) uses the batch
            minimum NLL per column, detached. The shift changes the value, not the
            gradient, of the mean.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``
            (per-sample ``l_i`` summed over columns, shaped like the batch; columns with
            fewer valid samples than others count ``n / n_m`` times); see
            :class:`NLLLossBase`.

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

    def _scalarize(self, loss, mask):
        return F.column_mean(loss, mask)

    def _sample_weights(self, loss, mask):
        return F.column_mean_weights(loss, mask)


class WorstNLLLoss(TailLossBase, LossModule):
    """The worst-case loss: ``sum_m max_i l_i``; only the arg-max sample gets a gradient.

    Args:
        world_model (ProbabilisticWorldModel): the model trained.

    Keyword Args:
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``
            (``N l_i`` on the arg-max sample, 0 elsewhere, so the mean is the maximum;
            tied maxima share it); see :class:`NLLLossBase`.

    Examples:
        >>> import torch
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> loss = WorstNLLLoss(GaussianWorldModel(3, 1))
        >>> loss.objective(torch.tensor([[1.0], [2.0], [4.0]]))  # l = [0, 1, 3]
        tensor(3.)
    """

    tail = WORST


class IDMOLoss(IDMOLossBase, LossModule):
    """Inter-data multi-objective loss ``sum_m (L_mean + alpha * L_worst)``.

    Args:
        world_model (ProbabilisticWorldModel): the model trained.

    Keyword Args:
        alpha (float or Tensor): trade-off weight in ``[0, 1]``, or one per model column
            (``[M]``, e.g. per agent); settable later (``loss.alpha = 0.3``, validated).
            Defaults to ``0.5``.
        allow_alpha_above_one (bool): accept ``alpha > 1``. Defaults to ``False``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``;
            see :class:`NLLLossBase`.

    Examples:
        >>> import torch
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> loss = IDMOLoss(GaussianWorldModel(3, 1), alpha=0.2)
        >>> loss.alpha = 0.3
        >>> float(loss.alpha)
        0.30000001192092896
        >>> loss.objective(torch.tensor([[1.0], [2.0], [4.0]]))  # (0 + 1 + 3) / 3 + 0.3 * 3
        tensor(2.2333)
        >>> loss.alpha = 1.5
        Traceback (most recent call last):
        ...
        ValueError: alpha must be in [0, 1] (pass allow_alpha_above_one=True ...), got 1.5.
        >>> group = GaussianWorldModel(3, 2, group="agents", n_agents=3)
        >>> IDMOLoss(group, alpha=torch.tensor([0.2, 0.5, 0.7])).alpha  # one per agent
        tensor([0.2000, 0.5000, 0.7000])
    """

    tail = WORST


class SPMOLoss(SPMOLossBase, LossModule):
    """Statistics-perspective loss ``sum_m max(L_mean, a L_worst) + b (L_mean + a L_worst)``.

    Args:
        world_model (ProbabilisticWorldModel): the model trained.

    Keyword Args:
        alpha (float or Tensor): trade-off weight ``a`` in ``[0, 1]`` (or one per model
            column), settable later. Defaults to ``0.5``.
        beta (float or Tensor): augmentation weight ``b > 0``, settable later. Defaults
            to ``1e-4`` (the reference setup).
        allow_alpha_above_one (bool): accept ``alpha > 1`` (SPMO then reduces to
            ``a (1 + b) L_worst + b L_mean``). Defaults to ``False``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``
            (the active branch's per-sample losses); see :class:`NLLLossBase`.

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

    tail = WORST
