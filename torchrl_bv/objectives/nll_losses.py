"""Mean, Worst, IDMO and SPMO negative-log-likelihood losses for world models."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives.common import LossModule

from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import functional as F

__all__ = ["IDMOLoss", "MeanNLLLoss", "SPMOLoss", "WorstNLLLoss"]

_REDUCTIONS = ("mean", "none")


@dataclass(frozen=True)
class _OutputKeys:
    """Names of the entries of the TensorDict returned by the losses' ``forward``."""

    loss: str = "loss_nll"
    nll_mean: str = "nll_mean"
    nll_worst: str = "nll_worst"
    utopia: str = "utopia"
    alpha: str = "alpha"
    beta: str = "beta"
    spmo_mean_branch: str = "spmo_mean_branch"


OUTPUT_KEYS = _OutputKeys()


class _NLLLossMixin:
    """Common machinery: keys, utopia shift, metrics. Subclasses define ``_scalarize``.

    All four losses are special cases of SPMO in the (alpha, beta) plane -- Mean is
    (0, 0), Worst is (1, 0) -- which is what their ``alpha``/``beta`` metrics report.

    This is a mixin placed before :class:`~torchrl.objectives.LossModule` in each public
    class: torchrl's loss metaclass wraps ``forward`` once per class of the hierarchy, and
    keeping the shared code outside it wraps the hot path once instead of three times.
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable TensorDict keys; they are the world model's keys.

        :meth:`set_keys` forwards to :meth:`GaussianWorldModel.set_keys`, so the
        defaults follow the model's ``group`` (e.g. ``("adversary", "observation")``).

        Attributes:
            observation (NestedKey): current observation. Defaults to ``"observation"``.
            action (NestedKey): action. Defaults to ``"action"``.
            next_observation (NestedKey): recorded next observation. Defaults to
                ``("next", "observation")``.
            mask (NestedKey): optional sample validity. Defaults to ``"mask"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        mask: NestedKey = "mask"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    # Coefficients reported as metrics by the losses that have no alpha/beta buffers.
    _fixed_alpha: float = 0.0
    _fixed_beta: float = 0.0

    def __init__(
        self,
        world_model: nn.Module,
        *,
        utopia: float | None = None,
        reduction: str = "mean",
    ) -> None:
        missing = [
            m
            for m in ("agent_log_prob", "agent_mask")
            if not callable(getattr(world_model, m, None))
        ]
        if not isinstance(world_model, nn.Module) or missing:
            raise ValueError(
                "world_model must be a GaussianWorldModel-like nn.Module with agent_log_prob "
                f"and agent_mask methods, got {type(world_model).__name__}."
            )
        if utopia is not None and (
            isinstance(utopia, bool)
            or not isinstance(utopia, (int, float))
            or not math.isfinite(utopia)
        ):
            raise ValueError(f"utopia must be None or a finite float, got {utopia!r}.")
        if reduction not in _REDUCTIONS:
            raise ValueError(f"reduction must be one of {_REDUCTIONS}, got {reduction!r}.")
        super().__init__()
        self.world_model = world_model
        self.utopia = None if utopia is None else float(utopia)
        self.reduction = reduction
        self.out_keys = list(OUTPUT_KEYS.__dict__.values())
        self._sync_keys()

    # ------------------------------------------------------------------ keys
    def _sync_keys(self) -> None:
        model = self.world_model
        if isinstance(model, GaussianWorldModel):
            for f in fields(self._AcceptedKeys):
                setattr(self._tensor_keys, f.name, getattr(model.tensor_keys, f.name))
        in_keys = list(getattr(model, "in_keys", []))
        for sub in getattr(model, "submodels", list)():
            if isinstance(sub, GaussianWorldModel):
                in_keys.append(sub.tensor_keys.next_observation)
        self.in_keys = in_keys

    def set_keys(self, **kwargs: NestedKey | None) -> None:
        """Renames TensorDict keys on the wrapped world model (``None`` restores a default).

        Raises:
            ValueError: for an unknown key name, or when the world model has several
                groups (set the keys on each group's :class:`GaussianWorldModel`).
        """
        accepted = {f.name for f in fields(self._AcceptedKeys)}
        unknown = set(kwargs) - accepted
        if unknown:
            raise ValueError(
                f"{sorted(unknown)} are not accepted tensordict keys; accepted keys are "
                f"{sorted(accepted)}."
            )
        if not isinstance(self.world_model, GaussianWorldModel):
            raise ValueError(
                f"set_keys needs a single GaussianWorldModel; for a "
                f"{type(self.world_model).__name__} set the keys on each group's model."
            )
        self.world_model.set_keys(**kwargs)
        self._sync_keys()

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    # ------------------------------------------------------------------ maths
    def _scalarize(
        self,
        mean: torch.Tensor,
        worst: torch.Tensor,
        alpha: torch.Tensor | float,
        beta: torch.Tensor | float,
    ) -> torch.Tensor:
        raise NotImplementedError

    def _coefficients(self) -> tuple[torch.Tensor | float, torch.Tensor | float]:
        return self._fixed_alpha, self._fixed_beta

    def objective(
        self,
        nll: torch.Tensor,
        mask: torch.Tensor | None = None,
        alpha: torch.Tensor | float | None = None,
        beta: torch.Tensor | float | None = None,
    ) -> torch.Tensor:
        """The scalar objective from per-sample NLLs; pure and vmappable.

        Args:
            nll (Tensor): ``[*B, M]`` negative log-likelihoods (``-agent_log_prob``).
            mask (Tensor, optional): ``[*B, M]`` boolean validity.
            alpha (Tensor or float, optional): trade-off weight (e.g. one per vmapped
                twin); defaults to this loss's ``alpha``. Ignored by Mean/Worst.
            beta (Tensor or float, optional): SPMO's augmentation weight; defaults to
                this loss's ``beta``. Ignored by all but SPMO.

        Returns:
            0-d tensor: columns reduced by their own mean/worst, objectives summed.
        """
        default_alpha, default_beta = self._coefficients()
        alpha = default_alpha if alpha is None else alpha
        beta = default_beta if beta is None else beta
        shifted, _ = F.utopia_shift(nll, mask, self.utopia)
        mean = F.column_mean(shifted, mask)
        worst = F.column_worst(shifted, mask)
        return self._scalarize(mean, worst, alpha, beta)

    @staticmethod
    def _metric(value: torch.Tensor | float, like: torch.Tensor) -> torch.Tensor:
        if isinstance(value, torch.Tensor):
            return value.clone()  # called under no_grad
        return torch.tensor(value, dtype=like.dtype, device=like.device)

    # Name used by docs/architecture.md; identical to :meth:`objective`.
    def loss_from_nll(
        self,
        nll: torch.Tensor,
        mask: torch.Tensor | None = None,
        *,
        alpha: torch.Tensor | float | None = None,
        beta: torch.Tensor | float | None = None,
    ) -> torch.Tensor:
        """Alias of :meth:`objective` (keyword coefficients)."""
        return self.objective(nll, mask, alpha, beta)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes the loss on a batch; ``tensordict`` is only read.

        Returns:
            A TensorDict with ``loss_nll`` (the scalar objective, or with
            ``reduction="none"`` the per-sample shifted losses ``l_i`` of shape
            ``[*B, M]``, zero where masked) and detached metrics: ``nll_mean`` and
            ``nll_worst`` (raw NLL statistics, per-column values summed over columns),
            ``utopia`` (summed over columns), ``alpha``, ``beta`` and
            ``spmo_mean_branch`` (fraction of columns where ``L_mean >= alpha L_worst``).
        """
        nll = -self.world_model.agent_log_prob(tensordict)
        mask = self.world_model.agent_mask(tensordict)
        shifted, u = F.utopia_shift(nll, mask, self.utopia)
        mean = F.column_mean(shifted, mask)
        worst = F.column_worst(shifted, mask)
        alpha, beta = self._coefficients()
        loss = shifted if self.reduction == "none" else self._scalarize(mean, worst, alpha, beta)
        with torch.no_grad():  # metrics: few ops, they are on the training hot path
            utopia = u.sum()
            out = {
                OUTPUT_KEYS.loss: loss,
                # raw statistics = shifted ones + utopia point
                OUTPUT_KEYS.nll_mean: mean.sum() + utopia,
                OUTPUT_KEYS.nll_worst: worst.sum() + utopia,
                OUTPUT_KEYS.utopia: utopia,
                OUTPUT_KEYS.alpha: self._metric(alpha, nll),
                OUTPUT_KEYS.beta: self._metric(beta, nll),
                OUTPUT_KEYS.spmo_mean_branch: F.spmo_mean_branch(mean, worst, alpha),
            }
        return TensorDict._new_unsafe(out, batch_size=torch.Size([]))


class MeanNLLLoss(_NLLLossMixin, LossModule):
    """The conventional loss: ``sum_m mean_i l_i`` (utopia-shifted mean NLL per column).

    Args:
        world_model (GaussianWorldModel or MultiGroupWorldModel): the model trained.

    Keyword Args:
        utopia (float, optional): fixed utopia point; ``None`` (default) uses the batch
            minimum NLL per column, detached. The shift changes the value, not the
            gradient, of the mean.
        reduction (str): ``"mean"`` (default) or ``"none"`` (per-sample ``l_i``).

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

    def _scalarize(self, mean, worst, alpha, beta):
        return mean.sum(-1)


class WorstNLLLoss(_NLLLossMixin, LossModule):
    """The worst-case loss: ``sum_m max_i l_i``; only the arg-max sample gets a gradient.

    Args:
        world_model (GaussianWorldModel or MultiGroupWorldModel): the model trained.

    Keyword Args:
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str): ``"mean"`` (default) or ``"none"`` (per-sample ``l_i``).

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

    _fixed_alpha = 1.0

    def _scalarize(self, mean, worst, alpha, beta):
        return worst.sum(-1)


def _check_coefficient(name: str, value: float | torch.Tensor, *, allow_above_one: bool) -> float:
    """Checks a coefficient: a number, or a tensor of one value per model column."""
    if isinstance(value, torch.Tensor):
        if value.dim() > 1 or value.numel() == 0:
            raise ValueError(
                f"{name} must be a scalar or one value per model column, got a tensor of "
                f"shape {tuple(value.shape)}."
            )
        if value.numel() > 1:
            for number in value.detach().reshape(-1).tolist():
                _check_coefficient(name, number, allow_above_one=allow_above_one)
            return value
        number = float(value.detach())
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        number = float(value)
    else:
        raise ValueError(f"{name} must be a float or a scalar tensor, got {value!r}.")
    if name == "alpha":
        upper_ok = allow_above_one or number <= 1.0
        if not (math.isfinite(number) and number >= 0.0 and upper_ok):
            expected = "finite and >= 0" if allow_above_one else "in [0, 1]"
            hint = "" if allow_above_one else " (pass allow_alpha_above_one=True to go above 1)"
            raise ValueError(f"alpha must be {expected}{hint}, got {number!r}.")
    elif not (math.isfinite(number) and number > 0.0):
        raise ValueError(f"beta must be finite and > 0, got {number!r}.")
    return number


class _CoefficientMixin(_NLLLossMixin):
    """Adds validated, settable ``alpha`` (and optionally ``beta``) coefficient buffers."""

    _schedulable_buffers = frozenset({"alpha", "beta"})
    _has_beta: bool = False

    def __init__(
        self,
        world_model: nn.Module,
        *,
        alpha: float = 0.5,
        beta: float = 1e-4,
        allow_alpha_above_one: bool = False,
        utopia: float | None = None,
        reduction: str = "mean",
    ) -> None:
        if not isinstance(allow_alpha_above_one, bool):
            raise ValueError(
                f"allow_alpha_above_one must be a bool, got {allow_alpha_above_one!r}."
            )
        alpha = _check_coefficient("alpha", alpha, allow_above_one=allow_alpha_above_one)
        if self._has_beta:
            beta = _check_coefficient("beta", beta, allow_above_one=False)
        super().__init__(world_model, utopia=utopia, reduction=reduction)
        self.allow_alpha_above_one = allow_alpha_above_one
        self.register_coeff_buffer("alpha", alpha, dtype=torch.get_default_dtype())
        if self._has_beta:
            self.register_coeff_buffer("beta", beta, dtype=torch.get_default_dtype())

    def __setattr__(self, name: str, value) -> None:
        buffers = self.__dict__.get("_buffers")
        if buffers is not None and name in buffers and name in self._schedulable_buffers:
            _check_coefficient(
                name, value, allow_above_one=self.__dict__.get("allow_alpha_above_one", False)
            )
            if isinstance(value, torch.Tensor):
                subs = getattr(self.world_model, "submodels", lambda: [self.world_model])()
                columns = sum(getattr(sub, "num_columns", 1) for sub in subs)
                if value.numel() not in (1, columns):
                    raise ValueError(
                        f"{name} must be a scalar or one value per model column ({columns}), "
                        f"got a tensor of shape {tuple(value.shape)}."
                    )
                current = buffers[name]
                value = value.detach().to(device=current.device, dtype=current.dtype)
                if value.numel() == current.numel():
                    # In place, like torchrl does for floats: device/dtype and aliases stay valid.
                    with torch.no_grad():
                        current.copy_(value.reshape(current.shape))
                else:  # one value per column (per-group or per-agent alphas)
                    buffers[name] = value.clone().reshape(value.shape if value.dim() else ())
                return
        super().__setattr__(name, value)

    def _coefficients(self):
        return self.alpha, (self.beta if self._has_beta else self._fixed_beta)


class IDMOLoss(_CoefficientMixin, LossModule):
    """Inter-data multi-objective loss ``sum_m (L_mean + alpha * L_worst)``.

    Args:
        world_model (GaussianWorldModel or MultiGroupWorldModel): the model trained.

    Keyword Args:
        alpha (float): trade-off weight in ``[0, 1]``, settable later
            (``loss.alpha = 0.3``, validated). Defaults to ``0.5``.
        allow_alpha_above_one (bool): accept ``alpha > 1``. Defaults to ``False``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str): ``"mean"`` (default) or ``"none"`` (per-sample ``l_i``).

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

    def __init__(
        self,
        world_model: nn.Module,
        *,
        alpha: float = 0.5,
        allow_alpha_above_one: bool = False,
        utopia: float | None = None,
        reduction: str = "mean",
    ) -> None:
        super().__init__(
            world_model,
            alpha=alpha,
            allow_alpha_above_one=allow_alpha_above_one,
            utopia=utopia,
            reduction=reduction,
        )

    def _scalarize(self, mean, worst, alpha, beta):
        return F.idmo(mean, worst, alpha)


class SPMOLoss(_CoefficientMixin, LossModule):
    """Statistics-perspective loss ``sum_m max(L_mean, a L_worst) + b (L_mean + a L_worst)``.

    Args:
        world_model (GaussianWorldModel or MultiGroupWorldModel): the model trained.

    Keyword Args:
        alpha (float): trade-off weight ``a`` in ``[0, 1]``, settable later. Defaults
            to ``0.5``.
        beta (float): augmentation weight ``b > 0``, settable later. Defaults to
            ``1e-4`` (the reference setup).
        allow_alpha_above_one (bool): accept ``alpha > 1`` (SPMO then reduces to
            ``a (1 + b) L_worst + b L_mean``). Defaults to ``False``.
        utopia (float, optional): fixed utopia point; ``None`` = batch minimum, detached.
        reduction (str): ``"mean"`` (default) or ``"none"`` (per-sample ``l_i``).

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

    _has_beta = True

    def _scalarize(self, mean, worst, alpha, beta):
        return F.spmo(mean, worst, alpha, beta)
