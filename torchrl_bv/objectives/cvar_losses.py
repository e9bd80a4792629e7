"""CVaR losses: the worst sample generalised to the mean of the worst ``q``-fraction.

``L_cvar(q)`` (:func:`~torchrl_bv.objectives.functional.column_cvar`) is the mean of the
``q N`` largest utopia-shifted losses of a column: ``q <= 1 / N`` gives ``L_worst``,
``q = 1`` gives ``L_mean``, and the value is continuous in ``q``. Its IDMO and SPMO forms
replace ``L_worst`` by ``L_cvar(q)``. ``q`` is a declared coefficient like ``alpha``, so
the twin learners can meta-optimise it (``BetaMetaPolicy({"q": (0, 1)})``), alone or with
``alpha``.
"""

from __future__ import annotations

import torch
from torch import nn
from torchrl.objectives.common import LossModule

from torchrl_bv.objectives import functional as F
from torchrl_bv.objectives.common import OUTPUT_KEYS, Coefficient, NLLLossBase
from torchrl_bv.objectives.nll_losses import ALPHA, BETA, _alpha_bounds

__all__ = ["Q", "CVaRIDMOLoss", "CVaRNLLLoss", "CVaRSPMOLoss"]

#: The CVaR level: the fraction of the worst samples averaged.
Q = Coefficient(0.1, 0.0, 1.0)
NLL_CVAR = "nll_cvar"


class _CVaRMetrics:
    """Reports the raw CVaR statistic, and the SPMO branch measured against it."""

    def _extra_out_keys(self) -> list[str]:
        return [NLL_CVAR]

    def _extra_metrics(self, loss, mask, utopia, coefficients) -> dict[str, torch.Tensor]:
        mean = F.column_mean(loss, mask)
        cvar = F.column_cvar(loss, mask, q=coefficients["q"])
        alpha = coefficients.get("alpha", self.fixed_coefficients["alpha"])
        return {
            NLL_CVAR: (cvar + utopia).sum(),  # raw statistic = shifted one + utopia point
            OUTPUT_KEYS.spmo_mean_branch: F.spmo_mean_branch(mean, cvar, alpha),
        }


class CVaRNLLLoss(_CVaRMetrics, NLLLossBase, LossModule):
    """The CVaR loss ``sum_m CVaR_q(l)``: the mean of the worst ``q``-fraction per column.

    Args:
        world_model (ProbabilisticWorldModel): the model trained.

    Keyword Args:
        q (float): level in ``[0, 1]``, settable later and meta-optimisable. ``q <= 1/N``
            is :class:`~torchrl_bv.objectives.WorstNLLLoss`, ``q = 1`` is
            :class:`~torchrl_bv.objectives.MeanNLLLoss`. Defaults to ``0.1``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
        >>> td = TensorDict(observation=torch.randn(10, 3), action=torch.randn(10, 1),
        ...                 next=TensorDict(observation=torch.randn(10, 3), batch_size=[10]),
        ...                 batch_size=[10])
        >>> out = CVaRNLLLoss(model, q=0.1)(td)  # q N = 1: the worst sample
        >>> bool(torch.isclose(out["loss_nll"], out["nll_worst"] - out["utopia"]))
        True
        >>> loss = CVaRNLLLoss(model, q=1.0)
        >>> bool(torch.isclose(loss(td)["loss_nll"], out["nll_mean"] - out["utopia"]))
        True
    """

    coefficients = {"q": Q}
    fixed_coefficients = {"alpha": 1.0, "beta": 0.0}

    def __init__(
        self,
        world_model: nn.Module,
        *,
        q: float = Q.default,
        utopia: float | None = None,
        reduction: str | None = None,
    ) -> None:
        super().__init__(world_model, utopia=utopia, reduction=reduction, values={"q": q})

    def _scalarize(self, loss, mask, q):
        return F.column_cvar(loss, mask, q=q)


class CVaRIDMOLoss(_CVaRMetrics, NLLLossBase, LossModule):
    """IDMO with the CVaR statistic: ``sum_m (L_mean + alpha * CVaR_q)``.

    Args:
        world_model (ProbabilisticWorldModel): the model trained.

    Keyword Args:
        alpha (float): trade-off weight in ``[0, 1]``. Defaults to ``0.5``.
        q (float): CVaR level in ``[0, 1]``. Defaults to ``0.1``.
        allow_alpha_above_one (bool): accept ``alpha > 1``. Defaults to ``False``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
        >>> td = TensorDict(observation=torch.randn(10, 3), action=torch.randn(10, 1),
        ...                 next=TensorDict(observation=torch.randn(10, 3), batch_size=[10]),
        ...                 batch_size=[10])
        >>> out = CVaRIDMOLoss(model, alpha=0.3, q=0.5)(td)
        >>> mean, cvar = out["nll_mean"] - out["utopia"], out["nll_cvar"] - out["utopia"]
        >>> bool(torch.isclose(out["loss_nll"], mean + 0.3 * cvar))
        True
    """

    coefficients = {"alpha": ALPHA, "q": Q}

    def __init__(
        self,
        world_model: nn.Module,
        *,
        alpha: float = ALPHA.default,
        q: float = Q.default,
        allow_alpha_above_one: bool = False,
        utopia: float | None = None,
        reduction: str | None = None,
    ) -> None:
        super().__init__(
            world_model,
            utopia=utopia,
            reduction=reduction,
            values={"alpha": alpha, "q": q},
            bounds=_alpha_bounds(allow_alpha_above_one),
        )
        self.allow_alpha_above_one = allow_alpha_above_one

    def _scalarize(self, loss, mask, alpha, q):
        return F.idmo(F.column_mean(loss, mask), F.column_cvar(loss, mask, q=q), alpha)


class CVaRSPMOLoss(_CVaRMetrics, NLLLossBase, LossModule):
    """SPMO with the CVaR statistic: ``max(L_mean, a CVaR_q) + b (L_mean + a CVaR_q)``.

    Args:
        world_model (ProbabilisticWorldModel): the model trained.

    Keyword Args:
        alpha (float): trade-off weight ``a`` in ``[0, 1]``. Defaults to ``0.5``.
        beta (float): augmentation weight ``b > 0``. Defaults to ``1e-4``.
        q (float): CVaR level in ``[0, 1]``. Defaults to ``0.1``.
        allow_alpha_above_one (bool): accept ``alpha > 1``. Defaults to ``False``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str, optional): ``None``/``"mean"`` (default), ``"sum"`` or ``"none"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
        >>> td = TensorDict(observation=torch.randn(10, 3), action=torch.randn(10, 1),
        ...                 next=TensorDict(observation=torch.randn(10, 3), batch_size=[10]),
        ...                 batch_size=[10])
        >>> out = CVaRSPMOLoss(model, alpha=1.0, beta=0.5, q=0.3)(td)
        >>> mean, cvar = out["nll_mean"] - out["utopia"], out["nll_cvar"] - out["utopia"]
        >>> bool(torch.isclose(out["loss_nll"], 1.5 * cvar + 0.5 * mean))  # cvar >= mean
        True
    """

    coefficients = {"alpha": ALPHA, "beta": BETA, "q": Q}

    def __init__(
        self,
        world_model: nn.Module,
        *,
        alpha: float = ALPHA.default,
        beta: float = BETA.default,
        q: float = Q.default,
        allow_alpha_above_one: bool = False,
        utopia: float | None = None,
        reduction: str | None = None,
    ) -> None:
        super().__init__(
            world_model,
            utopia=utopia,
            reduction=reduction,
            values={"alpha": alpha, "beta": beta, "q": q},
            bounds=_alpha_bounds(allow_alpha_above_one),
        )
        self.allow_alpha_above_one = allow_alpha_above_one

    def _scalarize(self, loss, mask, alpha, beta, q):
        mean, cvar = F.column_mean(loss, mask), F.column_cvar(loss, mask, q=q)
        return F.spmo(mean, cvar, alpha, beta)

    def mean_branch(self, nll: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Share of columns with ``L_mean >= alpha CVaR_q`` (see the base class)."""
        shifted, _ = F.utopia_shift(nll, mask, self.utopia)
        mean, cvar = F.column_mean(shifted, mask), F.column_cvar(shifted, mask, q=self.q)
        return F.spmo_mean_branch(mean, cvar, self.alpha)
