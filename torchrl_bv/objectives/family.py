"""One loss family: the Mean, tail, IDMO and SPMO forms of a tail statistic.

Every loss of the package scalarises two per-column statistics of the utopia-shifted
per-sample losses: ``L_mean`` and a *tail statistic* ``L_tail``, the risk measure
(:data:`~torchrl_bv.objectives.nll_losses.WORST`, the maximum, or
:data:`~torchrl_bv.objectives.cvar_losses.CVAR`, the mean of the worst ``q``-fraction).
The forms are the same for every tail:

=========================  ===================================================
form                       objective per column
=========================  ===================================================
:class:`TailLossBase`      ``L_tail``
:class:`IDMOLossBase`      ``L_mean + alpha L_tail``
:class:`SPMOLossBase`      ``max(L_mean, alpha L_tail) + beta (L_mean + alpha L_tail)``
=========================  ===================================================

so a loss is a form and a :class:`TailStatistic` (``tail = WORST``); Worst / IDMO /
SPMO and CVaR / CVaR-IDMO / CVaR-SPMO are the same classes up to their ``tail``. Its
coefficients are the form's (``alpha``, ``beta``) followed by the tail's (``q``), and
its constructor takes each of them by keyword, plus ``allow_alpha_above_one`` where the
form has an ``alpha``, ``utopia`` and ``reduction``.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping
from typing import ClassVar

import torch
from torch import nn

from torchrl_bv.objectives import functional as F
from torchrl_bv.objectives.common import OUTPUT_KEYS, Coefficient, NLLLossBase

__all__ = [
    "ALPHA",
    "BETA",
    "IDMOLossBase",
    "NLLLossFamily",
    "SPMOLossBase",
    "TailLossBase",
    "TailStatistic",
]

#: The trade-off weight between the mean and the tail statistic.
ALPHA = Coefficient(0.5, 0.0, 1.0, hint=" (pass allow_alpha_above_one=True to go above 1)")
#: SPMO's augmentation weight.
BETA = Coefficient(1e-4, 0.0, math.inf, low_open=True)
_ALPHA_UNBOUNDED = Coefficient(0.5, 0.0, math.inf)


def _alpha_bounds(allow_alpha_above_one: bool) -> dict[str, Coefficient]:
    if not isinstance(allow_alpha_above_one, bool):
        raise ValueError(f"allow_alpha_above_one must be a bool, got {allow_alpha_above_one!r}.")
    return {"alpha": _ALPHA_UNBOUNDED} if allow_alpha_above_one else {}


class TailStatistic:
    """The risk statistic of a loss family: a per-column value and its per-sample weights.

    Subclasses implement :meth:`value` and :meth:`weights` (``value = sum_i w_i l_i``
    per column, ``w`` its subgradient) and may declare coefficients, which become
    coefficients of every loss of the family (settable, meta-optimisable).

    Attributes:
        coefficients (Mapping[str, Coefficient]): the statistic's own coefficients
            (e.g. the CVaR level ``q``), passed by keyword to :meth:`value`.
        metric (str, optional): the output key under which the losses report the raw
            statistic; ``None`` where a base metric already does (``nll_worst``).

    Examples:
        >>> import torch
        >>> from torchrl_bv.objectives import functional as F
        >>> class TopTwo(TailStatistic):  # the mean of the two worst samples
        ...     def value(self, loss, mask):
        ...         return F.column_cvar(loss, mask, q=2 / F.column_count(loss, mask))
        ...     def weights(self, loss, mask):
        ...         return F.column_cvar_weights(loss, mask, q=2 / F.column_count(loss, mask))
        >>> l = torch.tensor([[0.0], [1.0], [3.0], [6.0]])
        >>> TopTwo().value(l, None), TopTwo().weights(l, None).squeeze(-1)
        (tensor([4.5000]), tensor([0.0000, 0.0000, 0.5000, 0.5000]))
    """

    coefficients: ClassVar[Mapping[str, Coefficient]] = {}
    metric: ClassVar[str | None] = None

    def value(self, loss: torch.Tensor, mask: torch.Tensor | None, **coefficients) -> torch.Tensor:
        """The statistic of every column, ``[*B, M] -> [M]`` (pure, vmappable)."""
        raise NotImplementedError

    def weights(
        self, loss: torch.Tensor, mask: torch.Tensor | None, **coefficients
    ) -> torch.Tensor:
        """Per-sample weights ``w``, shaped like ``loss``: ``value = (w * loss).sum(0)``."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class NLLLossFamily(NLLLossBase):
    """Base of the loss families: a form (the subclass) of a :class:`TailStatistic`.

    A concrete loss is ``class X(<form>, LossModule)`` with ``tail = <statistic>``;
    its ``coefficients`` are the form's ``form_coefficients`` followed by the tail's, and
    its ``__init__(world_model, *, <coefficients>, [allow_alpha_above_one], utopia,
    reduction)`` is generated (a coefficient is a float, a 0-d tensor or one value per
    model column, ``[M]``).
    """

    #: The tail statistic of the family (``None`` for the Mean loss, which has none).
    tail: ClassVar[TailStatistic | None] = None
    #: The coefficients of the form (``alpha``, ``beta``), before the tail's.
    form_coefficients: ClassVar[Mapping[str, Coefficient]] = {}

    def __init_subclass__(cls, **kwargs) -> None:
        if "coefficients" not in cls.__dict__:
            tail = {} if cls.tail is None else dict(cls.tail.coefficients)
            cls.coefficients = {**cls.form_coefficients, **tail}
        super().__init_subclass__(**kwargs)
        if "__init__" not in cls.__dict__:
            cls.__init__ = cls._make_init()

    @classmethod
    def _make_init(cls):
        def __init__(self, world_model: nn.Module, **options) -> None:  # noqa: N807
            NLLLossFamily._init(self, world_model, **options)

        keyword = inspect.Parameter.KEYWORD_ONLY
        params = [
            inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD),
            inspect.Parameter(
                "world_model", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation="nn.Module"
            ),
            *(
                inspect.Parameter(name, keyword, default=spec.default, annotation="float")
                for name, spec in cls.coefficients.items()
            ),
        ]
        if "alpha" in cls.form_coefficients:
            params.append(
                inspect.Parameter(
                    "allow_alpha_above_one", keyword, default=False, annotation="bool"
                )
            )
        params += [
            inspect.Parameter("utopia", keyword, default=None, annotation="float | None"),
            inspect.Parameter("reduction", keyword, default=None, annotation="str | None"),
        ]
        __init__.__signature__ = inspect.Signature(params, return_annotation="None")
        __init__.__qualname__ = f"{cls.__qualname__}.__init__"
        __init__.__module__ = cls.__module__
        return __init__

    def _init(
        self,
        world_model: nn.Module,
        *,
        utopia: float | None = None,
        reduction: str | None = None,
        **options,
    ) -> None:
        has_alpha = "alpha" in self.form_coefficients
        allow = options.pop("allow_alpha_above_one", False) if has_alpha else False
        for name in options:
            if name not in self.coefficients:
                raise TypeError(
                    f"{type(self).__name__}.__init__() got an unexpected keyword argument {name!r}"
                )
        bounds = _alpha_bounds(allow)
        NLLLossBase.__init__(
            self, world_model, utopia=utopia, reduction=reduction, values=options, bounds=bounds
        )
        if has_alpha:
            self.allow_alpha_above_one = allow

    # ----------------------------------------------------------------- tail
    def _tail_coefficients(self, coefficients: Mapping) -> dict:
        return {name: coefficients[name] for name in self.tail.coefficients}

    def _tail(self, loss, mask, coefficients) -> torch.Tensor:
        return self.tail.value(loss, mask, **self._tail_coefficients(coefficients))

    def _tail_weights(self, loss, mask, coefficients) -> torch.Tensor:
        return self.tail.weights(loss, mask, **self._tail_coefficients(coefficients))

    @classmethod
    def _decomposable(cls) -> bool:
        tail = cls.tail
        has_weights = tail is None or type(tail).weights is not TailStatistic.weights
        return has_weights and super()._decomposable()

    def _extra_out_keys(self) -> list[str]:
        metric = None if self.tail is None else self.tail.metric
        return [] if metric is None else [metric]

    def _extra_metrics(self, loss, mask, utopia, coefficients) -> dict[str, torch.Tensor]:
        metric = None if self.tail is None else self.tail.metric
        if metric is None:
            return {}
        # raw statistic = shifted one + utopia point
        return {metric: (self._tail(loss, mask, coefficients) + utopia).sum()}


class TailLossBase(NLLLossFamily):
    """The tail form ``sum_m L_tail``; reports ``alpha = 1, beta = 0`` (IDMO's endpoint)."""

    fixed_coefficients = {"alpha": 1.0, "beta": 0.0}

    def _scalarize(self, loss, mask, **coefficients):
        return self._tail(loss, mask, coefficients)

    def _sample_weights(self, loss, mask, **coefficients):
        return self._tail_weights(loss, mask, coefficients)


class IDMOLossBase(NLLLossFamily):
    """The IDMO form ``sum_m (L_mean + alpha L_tail)``."""

    form_coefficients = {"alpha": ALPHA}

    def _scalarize(self, loss, mask, alpha, **coefficients):
        return F.idmo(F.column_mean(loss, mask), self._tail(loss, mask, coefficients), alpha)

    def _sample_weights(self, loss, mask, alpha, **coefficients):
        tail = self._tail_weights(loss, mask, coefficients)
        return F.idmo(F.column_mean_weights(loss, mask), tail, alpha)


class SPMOLossBase(NLLLossFamily):
    """The SPMO form ``sum_m max(L_mean, a L_tail) + b (L_mean + a L_tail)``.

    The only form with a switch: it reports ``spmo_mean_branch`` (the share of columns
    with ``L_mean >= alpha L_tail``) and :meth:`mean_branch` is not ``None``. Its
    per-sample decomposition (``reduction="none"``) follows the active branch of every
    column, the mean branch on a tie.
    """

    form_coefficients = {"alpha": ALPHA, "beta": BETA}

    def _scalarize(self, loss, mask, alpha, beta, **coefficients):
        mean, tail = F.column_mean(loss, mask), self._tail(loss, mask, coefficients)
        return F.spmo(mean, tail, alpha, beta)

    def _sample_weights(self, loss, mask, alpha, beta, **coefficients):
        mean, tail = F.column_mean(loss, mask), self._tail(loss, mask, coefficients)
        mean_w = F.column_mean_weights(loss, mask)
        tail_w = alpha * self._tail_weights(loss, mask, coefficients)
        on_mean = torch.ge(mean, tail * alpha)  # as F.spmo_mean_branch counts ties
        return torch.where(on_mean, mean_w, tail_w) + beta * (mean_w + tail_w)

    def mean_branch(self, nll: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Share of columns with ``L_mean >= alpha L_tail`` (see the base class).

        Examples:
            >>> import torch
            >>> from torchrl_bv.modules import GaussianWorldModel
            >>> from torchrl_bv.objectives import SPMOLoss
            >>> loss = SPMOLoss(GaussianWorldModel(2, 1), alpha=0.5)
            >>> float(loss.mean_branch(torch.tensor([[0.0], [1.0], [2.0]])))  # 1 >= 0.5 * 2
            1.0
        """
        shifted, _ = F.utopia_shift(nll, mask, self.utopia)
        tail = self._tail(shifted, mask, self.coefficient_values())
        return F.spmo_mean_branch(F.column_mean(shifted, mask), tail, self.alpha)

    def column_mean_branch(
        self, nll: torch.Tensor, mask: torch.Tensor | None = None, **coefficients
    ) -> torch.Tensor:
        """Per column, 1.0 where ``L_mean >= alpha L_tail``, else 0.0: ``[*B, M] -> [M]``.

        :meth:`mean_branch` before its mean over the columns, with the coefficients
        overridable per column as in :meth:`objective` (e.g. one ``alpha`` per learner
        of a :class:`~torchrl_bv.trainers.PopulationTrainer`); detached.

        Examples:
            >>> import torch
            >>> from torchrl_bv.modules import GaussianWorldModel
            >>> from torchrl_bv.objectives import SPMOLoss
            >>> loss = SPMOLoss(GaussianWorldModel(2, 1))
            >>> nll = torch.tensor([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])  # mean 1, worst 2
            >>> loss.column_mean_branch(nll, alpha=torch.tensor([0.5, 0.6])).tolist()
            [1.0, 0.0]
        """
        with torch.no_grad():
            values = self.coefficient_values()
            values.update({k: v for k, v in coefficients.items() if k in values and v is not None})
            shifted, _ = F.utopia_shift(nll, mask, self.utopia)
            tail = self._tail(shifted, mask, values)
            mean = F.column_mean(shifted, mask)
            return torch.ge(mean, tail * values["alpha"]).to(mean.dtype)

    def _extra_out_keys(self) -> list[str]:
        return [OUTPUT_KEYS.spmo_mean_branch, *super()._extra_out_keys()]

    def _extra_metrics(self, loss, mask, utopia, coefficients) -> dict[str, torch.Tensor]:
        mean, tail = F.column_mean(loss, mask), self._tail(loss, mask, coefficients)
        return {
            OUTPUT_KEYS.spmo_mean_branch: F.spmo_mean_branch(mean, tail, coefficients["alpha"]),
            **super()._extra_metrics(loss, mask, utopia, coefficients),
        }
