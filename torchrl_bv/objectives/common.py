"""What every torchrl_bv world-model loss shares: keys, masks, reductions, coefficients.

A loss is a statistic of the utopia-shifted per-sample NLLs ``l_i = NLL_i - u`` of a
:class:`~torchrl_bv.modules.ProbabilisticWorldModel`. A concrete loss subclasses
:class:`NLLLossBase` and :class:`~torchrl.objectives.LossModule` (in that order), declares
its settable coefficients in :attr:`NLLLossBase.coefficients` and implements
:meth:`NLLLossBase._scalarize`, which receives the per-sample losses, their mask and the
coefficients and returns one objective per model column (and, for
``reduction="none"``/``"sum"``, :meth:`NLLLossBase._sample_weights`). Everything else --
keys, the collector mask, ``reduction``, metrics, coefficient validation -- is done here,
on top of the :class:`~torchrl.objectives.LossModule` machinery.

:meth:`NLLLossBase.objective` (which calls ``_scalarize``) is the extension point: the
trainers (:class:`~torchrl_bv.meta.FixedAlphaTrainer`, the twins) call it directly and
never call ``forward``, so a loss changes what is trained by its ``_scalarize``, not by
overriding ``forward``; :func:`check_trainable` is what they check.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives.common import AUTO_LOSS_MASK_KEYS, LossModule

from torchrl_bv.modules.protocol import ProbabilisticWorldModel, check_world_model
from torchrl_bv.objectives import functional as F

__all__ = [
    "OUTPUT_KEYS",
    "REDUCTIONS",
    "Coefficient",
    "NLLLossBase",
    "check_trainable",
    "valid_mask",
]

#: Accepted values of ``reduction`` (``None`` means ``"mean"``), as in TorchRL.
REDUCTIONS = ("mean", "sum", "none")


@dataclass(frozen=True)
class _OutputKeys:
    """Names of the entries of the TensorDict returned by the losses' ``forward``.

    ``spmo_mean_branch`` is only reported by the losses with a switch (the SPMO forms).
    """

    loss: str = "loss_nll"
    nll_mean: str = "nll_mean"
    nll_worst: str = "nll_worst"
    utopia: str = "utopia"
    alpha: str = "alpha"
    beta: str = "beta"
    spmo_mean_branch: str = "spmo_mean_branch"


OUTPUT_KEYS = _OutputKeys()


@dataclass(frozen=True)
class Coefficient:
    """A loss coefficient: its default, its bounds, and how to explain a bad value.

    Every coefficient a loss declares is a settable buffer (``loss.alpha = 0.3``, checked
    against these bounds) and a hyperparameter the twin learners may meta-optimise
    (a :class:`~torchrl_bv.meta.BetaMetaPolicy` name).

    Attributes:
        default (float): value used when the constructor is not given one.
        low (float): smallest accepted value.
        high (float): largest accepted value (``math.inf`` for none).
        low_open (bool): ``low`` itself is excluded. Defaults to ``False``.
        hint (str): appended to the error message of an out-of-range value.

    Examples:
        >>> Coefficient(0.5, 0.0, 1.0).check("alpha", 0.25)
        0.25
        >>> Coefficient(0.5, 0.0, 1.0).check("alpha", 2)
        Traceback (most recent call last):
        ...
        ValueError: alpha must be in [0, 1], got 2.0.
    """

    default: float
    low: float
    high: float
    low_open: bool = False
    hint: str = ""

    def check(self, name: str, value: float | torch.Tensor) -> float | torch.Tensor:
        """Returns ``value`` as a float, or raises :class:`ValueError` naming ``name``.

        A 1-d tensor (one value per model column, e.g. per-agent alphas) is checked
        element-wise and returned as it is.
        """
        if isinstance(value, torch.Tensor):
            if value.dim() > 1 or value.numel() == 0:
                raise ValueError(
                    f"{name} must be a scalar or one value per model column, got a tensor of "
                    f"shape {tuple(value.shape)}."
                )
            if value.numel() > 1:
                for number in value.detach().reshape(-1).tolist():
                    self.check(name, number)
                return value
            number = float(value.detach())
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            number = float(value)
        else:
            raise ValueError(f"{name} must be a float or a scalar tensor, got {value!r}.")
        above_low = number > self.low if self.low_open else number >= self.low
        if not (math.isfinite(number) and above_low and number <= self.high):
            raise ValueError(f"{name} must be {self.describe()}{self.hint}, got {number!r}.")
        return number

    def describe(self) -> str:
        """The accepted values in words, e.g. ``"in [0, 1]"``."""
        low = f"{self.low:g}"
        if math.isinf(self.high):
            return f"finite and {'>' if self.low_open else '>='} {low}"
        return f"in {'(' if self.low_open else '['}{low}, {self.high:g}]"


def valid_mask(
    world_model: ProbabilisticWorldModel,
    tensordict: TensorDictBase,
    sample_mask_keys: Sequence[NestedKey] = AUTO_LOSS_MASK_KEYS,
) -> torch.Tensor | None:
    """Validity of every sample and model column, ``[*B, M]`` (``None``: all valid).

    The world model's own (per-agent) mask, combined with the per-sample masks
    (``[*B]`` or ``[*B, 1]``) found at ``sample_mask_keys``, by default those TorchRL
    writes: ``("collector", "mask")`` (padded trajectories) and ``"shifted_valid"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(2, 1, hidden_sizes=(4,))
        >>> td = TensorDict({"observation": torch.zeros(3, 2),
        ...                  ("collector", "mask"): torch.tensor([True, True, False])}, [3])
        >>> valid_mask(model, td).squeeze(-1)
        tensor([ True,  True, False])
    """
    mask = world_model.agent_mask(tensordict)
    for key in sample_mask_keys:
        sample = tensordict.get(key, None)
        if sample is None:
            continue
        sample = sample.to(torch.bool).reshape(*tensordict.batch_size, 1)
        if mask is None:
            mask = sample.expand(*tensordict.batch_size, world_model.num_columns)
        else:
            mask = mask & sample
    return mask


def _column_values(name: str, value, world_model: ProbabilisticWorldModel):
    """``value`` if it is a scalar or one value per column of ``world_model``, else raises."""
    columns = world_model.num_columns
    if isinstance(value, torch.Tensor) and value.numel() not in (1, columns):
        raise ValueError(
            f"{name} must be a scalar or one value per model column ({columns}), got a "
            f"tensor of shape {tuple(value.shape)}."
        )
    return value


def check_trainable(loss: nn.Module) -> None:
    """Refuses a loss that the trainers would not train as its ``forward`` computes it.

    The trainers (:class:`~torchrl_bv.meta.FixedAlphaTrainer`,
    :class:`~torchrl_bv.meta.TwinMetaOptimizer`) minimise ``loss.objective()``, the
    ``reduction="mean"`` loss, and never call ``forward``: a loss built with another
    ``reduction`` would silently train as ``"mean"``, so it is refused. (A subclass
    changes what is trained through ``_scalarize``, which ``objective`` calls.)

    Raises:
        ValueError: one line naming ``reduction``, for a reduction other than
            ``None``/``"mean"``.

    Examples:
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import MeanNLLLoss
        >>> check_trainable(MeanNLLLoss(GaussianWorldModel(2, 1)))
        >>> check_trainable(MeanNLLLoss(GaussianWorldModel(2, 1), reduction="sum"))
        Traceback (most recent call last):
        ...
        ValueError: reduction: the trainers minimise MeanNLLLoss.objective(), ...
    """
    reduction = getattr(loss, "reduction", None)
    if reduction not in (None, "mean"):
        raise ValueError(
            f"reduction: the trainers minimise {type(loss).__name__}.objective(), the "
            f"reduction='mean' loss; got reduction={reduction!r} (build the loss with "
            "reduction='mean', the default)."
        )


class NLLLossBase:
    """Base of the world-model losses; place it before ``LossModule`` in the bases.

    (TorchRL's loss metaclass wraps ``forward`` once per class of the hierarchy; keeping
    the shared code in a plain base wraps the hot path once per concrete loss.)

    Subclasses set :attr:`coefficients` and implement :meth:`_scalarize` (what the
    trainers minimise, through :meth:`objective`; they never call ``forward``, so do not
    override it to change the objective) and, for ``reduction="none"``/``"sum"``,
    :meth:`_sample_weights`. The losses follow TorchRL's conventions: keys are set with
    :meth:`set_keys`; the validity masks TorchRL writes (``("collector", "mask")``, see
    ``loss_mask_key``) and the world model's own per-agent masks exclude samples from
    every statistic; the coefficients are TorchRL schedulable buffers
    (``_schedulable_buffers``, assigned in place); the loss can be called with keyword
    tensors (``loss(observation=..., action=..., next_observation=...)``, which returns
    the values of ``out_keys``).

    ``reduction`` means what it means in TorchRL (``_reduce_loss`` with the masks read
    from the input): ``"none"`` gives one loss per position of the batch, shaped like
    it and 0 where masked, whose mean over the ``n`` valid positions (valid in at least
    one column) is the ``"mean"`` loss, and ``"sum"`` is their sum (``n`` times the
    ``"mean"`` loss). The per-sample loss is ``n * sum_m w_im l_im`` with ``w_im`` the
    (sub)gradient weights of column ``m``'s objective (:meth:`_sample_weights`,
    detached): ``l_i`` itself for the Mean loss, ``n`` times ``l_i`` on the arg-max
    sample for the maximum (ties share it), the CVaR tail weights, the active branch
    of SPMO. Their gradient is the ``"mean"`` loss's.

    A subclass must list ``NLLLossBase`` before ``LossModule`` in its bases (checked
    when the class is defined).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import MeanNLLLoss
        >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
        >>> td = TensorDict(observation=torch.randn(2, 5, 3), action=torch.randn(2, 5, 1),
        ...                 next={"observation": torch.randn(2, 5, 3)}, batch_size=[2, 5])
        >>> td["collector", "mask"] = torch.tensor([[True] * 5, [True] * 3 + [False] * 2])
        >>> MeanNLLLoss(model, reduction="none")(td)["loss_nll"].shape  # like the batch
        torch.Size([2, 5])
        >>> loss = MeanNLLLoss(model)
        >>> torch.allclose(loss(td)["loss_nll"], loss(td[td["collector", "mask"]])["loss_nll"])
        True
        >>> value, *metrics = loss(observation=td["observation"][0], action=td["action"][0],
        ...                        next_observation=td["next", "observation"][0])
        >>> value.shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable TensorDict keys; they are the world model's keys.

        :meth:`set_keys` forwards to the world model's ``set_keys``, so the defaults
        follow the model's ``group`` (e.g. ``("adversary", "observation")``).

        Attributes:
            observation (NestedKey): current observation. Defaults to ``"observation"``.
            action (NestedKey): action. Defaults to ``"action"``.
            next_observation (NestedKey): recorded next observation. Defaults to
                ``("next", "observation")``.
            mask (NestedKey): optional per-sample (per-agent) validity read by the world
                model. Defaults to ``"mask"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        mask: NestedKey = "mask"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    world_model: ProbabilisticWorldModel

    #: Settable, meta-optimisable coefficients of this loss: name -> bounds.
    coefficients: ClassVar[Mapping[str, Coefficient]] = {}
    #: Constant coefficients reported as metrics (e.g. Worst is alpha = 1 of IDMO).
    fixed_coefficients: ClassVar[Mapping[str, float]] = {"alpha": 0.0, "beta": 0.0}
    #: TorchRL's declaration of the buffers a scheduler may assign (``loss.alpha = x``,
    #: in place); set from :attr:`coefficients` for every subclass that does not set it.
    _schedulable_buffers: ClassVar[frozenset] = frozenset()

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        mro = cls.__mro__
        if LossModule in mro and mro.index(LossModule) < mro.index(NLLLossBase):
            raise TypeError(
                f"{cls.__name__}: list NLLLossBase before LossModule in the bases, e.g. "
                f"class {cls.__name__}(NLLLossBase, LossModule)."
            )
        if "_schedulable_buffers" not in cls.__dict__:
            # Read (merged over the bases) by LossModule's metaclass, which runs after this.
            cls._schedulable_buffers = frozenset(cls.coefficients)

    def __init__(
        self,
        world_model: nn.Module,
        *,
        utopia: float | None = None,
        reduction: str | None = None,
        values: Mapping[str, float | torch.Tensor] | None = None,
        bounds: Mapping[str, Coefficient] | None = None,
    ) -> None:
        check_world_model(world_model)
        if utopia is not None and (
            isinstance(utopia, bool)
            or not isinstance(utopia, (int, float))
            or not math.isfinite(utopia)
        ):
            raise ValueError(f"utopia must be None or a finite float, got {utopia!r}.")
        reduction = "mean" if reduction is None else reduction
        if reduction not in REDUCTIONS:
            raise ValueError(f"reduction must be None or one of {REDUCTIONS}, got {reduction!r}.")
        if reduction != "mean" and not self._decomposable():
            raise ValueError(
                f"reduction={reduction!r} needs per-sample losses, which "
                f"{type(self).__name__} does not define (no _sample_weights); use "
                "reduction='mean'."
            )
        self._bounds = {**self.coefficients, **(bounds or {})}
        values = {**{name: spec.default for name, spec in self._bounds.items()}, **(values or {})}
        values = {name: self._bounds[name].check(name, v) for name, v in values.items()}
        values = {name: _column_values(name, v, world_model) for name, v in values.items()}
        super().__init__()
        self.world_model = world_model
        self.utopia = None if utopia is None else float(utopia)
        self.reduction = reduction
        for name, value in values.items():
            if isinstance(value, torch.Tensor) and value.numel() > 1:  # one per column
                self.register_buffer(name, value.detach().to(torch.get_default_dtype()).clone())
            else:
                self.register_coeff_buffer(name, value, dtype=torch.get_default_dtype())
        switch = OUTPUT_KEYS.spmo_mean_branch  # reported by the losses with one only
        metrics = [k for k in OUTPUT_KEYS.__dict__.values() if k != switch]
        metrics += [*self.coefficients, *self._extra_out_keys()]
        self.out_keys = list(dict.fromkeys(metrics))
        self._sync_keys()

    # ------------------------------------------------------------------ keys
    def _sync_keys(self) -> None:
        model = self.world_model
        subs = model.submodels()
        if len(subs) == 1:
            for f in fields(self._AcceptedKeys):
                setattr(self._tensor_keys, f.name, getattr(subs[0].tensor_keys, f.name))
        keys = list(getattr(model, "in_keys", []))
        for sub in subs:
            keys += [sub.tensor_keys.next_observation, sub.tensor_keys.mask]
        keys += list(self._loss_mask_keys())
        self.in_keys = list(dict.fromkeys(keys))

    def set_keys(self, **kwargs: NestedKey | None) -> None:
        """Renames TensorDict keys on the wrapped world model (``None`` restores a default).

        Raises:
            ValueError: for an unknown key name, or when the world model has several
                groups (set the keys on each group's model).
        """
        accepted = {f.name for f in fields(self._AcceptedKeys)}
        unknown = set(kwargs) - accepted
        if unknown:
            raise ValueError(
                f"{sorted(unknown)} are not accepted tensordict keys; accepted keys are "
                f"{sorted(accepted)}."
            )
        subs = self.world_model.submodels()
        if len(subs) != 1:
            raise ValueError(
                f"set_keys needs a world model with one group; for a "
                f"{type(self.world_model).__name__} set the keys on each group's model."
            )
        subs[0].set_keys(**kwargs)
        self._sync_keys()

    @property
    def loss_mask_key(self):  # noqa: D102 (documented by LossModule)
        return self._loss_mask_key

    @loss_mask_key.setter
    def loss_mask_key(self, value) -> None:
        super(NLLLossBase, type(self)).loss_mask_key.fset(self, value)
        if "_tensor_keys" in self.__dict__:
            self._sync_keys()

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    # -------------------------------------------------------- LossModule API
    @property
    def functional(self) -> bool:
        """``False``: the world model keeps its own parameters (TorchRL's stateful mode).

        So :meth:`get_stateful_net` returns the model itself (``copy=True`` is refused,
        as for every non-functional TorchRL loss) and :meth:`from_stateful_net` loads a
        state dict into it.
        """
        return False

    def reset_parameters_recursive(self) -> None:
        """Re-initialises the parameters of every network of the loss (the world model)."""
        for name, module in self.named_children():
            self._reset_module_parameters(name, module)

    # ------------------------------------------------------------------ masks
    def valid_mask(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """Validity of every sample and model column, ``[*B, M]`` (``None``: all valid).

        :func:`valid_mask` with this loss's ``loss_mask_key`` (by default TorchRL's
        ``("collector", "mask")`` and ``"shifted_valid"``).
        """
        return valid_mask(self.world_model, tensordict, self._loss_mask_keys())

    # ------------------------------------------------------------------ maths
    def _scalarize(
        self, loss: torch.Tensor, mask: torch.Tensor | None, **coefficients
    ) -> torch.Tensor:
        """The objective of every column, ``[M]``, from shifted per-sample losses.

        The extension point of a loss: :meth:`objective`, which the trainers and the
        twins minimise, and ``forward`` both call it.

        Args:
            loss (Tensor): ``[*B, M]`` utopia-shifted losses ``l_i`` (0 where masked).
            mask (Tensor, optional): ``[*B, M]`` boolean validity.
            **coefficients: one value per name of :attr:`coefficients` (floats, 0-d
                tensors, or ``[M]`` tensors: one value per column).
        """
        raise NotImplementedError

    def _sample_weights(
        self, loss: torch.Tensor, mask: torch.Tensor | None, **coefficients
    ) -> torch.Tensor:
        """Per-sample weights of :meth:`_scalarize`, ``[*B, M]`` (0 where masked).

        ``w_im`` such that column ``m``'s objective is ``sum_i w_im l_im``: its
        (sub)gradient with respect to ``l_im`` (the objectives of the package are
        positively homogeneous in ``l``). ``reduction="none"`` and ``"sum"`` need them;
        a loss without them accepts only ``reduction="mean"``. Same arguments as
        :meth:`_scalarize`; called without gradient.
        """
        raise NotImplementedError(
            f"reduction={self.reduction!r} needs {type(self).__name__}._sample_weights."
        )

    @classmethod
    def _decomposable(cls) -> bool:
        """Whether the loss defines per-sample losses (``reduction="none"``/``"sum"``)."""
        return cls._sample_weights is not NLLLossBase._sample_weights

    def _per_sample(
        self, shifted: torch.Tensor, mask: torch.Tensor | None, coefficients: Mapping
    ) -> torch.Tensor:
        """``reduction="none"``: ``n * sum_m w_im l_im``, shaped like the batch."""
        with torch.no_grad():
            weights = self._sample_weights(shifted.detach(), mask, **coefficients)
            count = F.sample_count(shifted, mask)
        return (weights * shifted).sum(-1) * count

    def _extra_out_keys(self) -> list[str]:
        """Names of the metrics :meth:`_extra_metrics` adds (part of ``out_keys``)."""
        return []

    def _extra_metrics(self, loss, mask, utopia, coefficients) -> dict[str, torch.Tensor]:
        """Detached metrics besides the NLL statistics and the coefficients.

        Args:
            loss (Tensor): ``[*B, M]`` shifted losses, as for :meth:`_scalarize`.
            mask (Tensor, optional): ``[*B, M]`` validity, as for :meth:`_scalarize`.
            utopia (Tensor): ``[M]`` utopia point of every column.
            coefficients (dict): the coefficients the loss was computed with.
        """
        return {}

    def coefficient_bounds(self) -> dict[str, Coefficient]:
        """The bounds of every declared coefficient, as this instance checks them."""
        return dict(self._bounds)

    def coefficient_values(self) -> dict[str, torch.Tensor]:
        """The current value of every declared coefficient (the buffers)."""
        return {name: getattr(self, name) for name in self.coefficients}

    def objective(
        self,
        nll: torch.Tensor,
        mask: torch.Tensor | None = None,
        alpha: torch.Tensor | float | None = None,
        beta: torch.Tensor | float | None = None,
        **coefficients: torch.Tensor | float,
    ) -> torch.Tensor:
        """The scalar objective from per-sample NLLs; pure and vmappable.

        Args:
            nll (Tensor): ``[*B, M]`` negative log-likelihoods (``-agent_log_prob``).
            mask (Tensor, optional): ``[*B, M]`` boolean validity.
            alpha (Tensor or float, optional): overrides this loss's ``alpha``, e.g. one
                value per vmapped twin or an ``[M]`` tensor (one per column); ``None``
                keeps the loss's value. Ignored by a loss without an ``alpha``.
            beta (Tensor or float, optional): the same for ``beta``.
            **coefficients: the same for the loss's other coefficients (e.g. ``q``).

        Returns:
            0-d tensor: the columns' objectives, summed.
        """
        coefficients.update(alpha=alpha, beta=beta)
        values = self.coefficient_values()
        values.update({k: v for k, v in coefficients.items() if k in values and v is not None})
        shifted, _ = F.utopia_shift(nll, mask, self.utopia)
        return self._scalarize(shifted, mask, **values).sum(-1)

    def mean_branch(
        self, nll: torch.Tensor, mask: torch.Tensor | None = None
    ) -> torch.Tensor | None:
        """Share of the columns on the mean branch of the loss's switch, or None without one.

        SPMO-type losses are a maximum of two terms; this is the fraction of columns where
        the mean term wins (``L_mean >= alpha L_worst`` on the utopia-shifted losses, with
        the loss's own coefficients), detached. Losses without a switch return ``None``.

        Args:
            nll (Tensor): ``[*B, M]`` raw per-sample NLL, as for :meth:`objective`.
            mask (Tensor, optional): ``[*B, M]`` validity.
        """
        return None

    def column_mean_branch(
        self, nll: torch.Tensor, mask: torch.Tensor | None = None, **coefficients
    ) -> torch.Tensor | None:
        """:meth:`mean_branch` per column (``[M]``, coefficients overridable), or None.

        ``None`` for the losses without a switch (every loss but the SPMO forms).
        """
        return None

    # An older alias of :meth:`objective` (the name the docs use), kept for its callers.
    def loss_from_nll(
        self, nll: torch.Tensor, mask: torch.Tensor | None = None, **coefficients
    ) -> torch.Tensor:
        """Alias of :meth:`objective` (keyword coefficients only)."""
        return self.objective(nll, mask, **coefficients)

    @staticmethod
    def _metric(value: torch.Tensor | float, like: torch.Tensor) -> torch.Tensor:
        if isinstance(value, torch.Tensor):
            return value.detach().clone().to(like.dtype)
        return torch.tensor(value, dtype=like.dtype, device=like.device)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes the loss on a batch; ``tensordict`` is only read.

        The trainers do not call it (they minimise :meth:`objective`); with the
        default ``reduction="mean"`` its ``loss_nll`` is the same value and gradient.

        Returns:
            A TensorDict with ``loss_nll`` (see ``reduction`` in the class docstring)
            and detached metrics: ``nll_mean`` and ``nll_worst`` (raw NLL statistics of
            the valid samples, per-column values summed over columns), ``utopia``
            (summed over columns), the coefficients (``alpha``, ``beta``, ...) and the
            loss's own metrics (``spmo_mean_branch``, the fraction of columns where
            ``L_mean >= alpha L_tail``, for the SPMO losses; ``nll_cvar`` for the CVaR
            ones).
        """
        nll = -self.world_model.agent_log_prob(tensordict)
        mask = self.valid_mask(tensordict)
        shifted, u = F.utopia_shift(nll, mask, self.utopia)
        coefficients = self.coefficient_values()
        if self.reduction == "mean":
            loss = self._scalarize(shifted, mask, **coefficients).sum(-1)
        else:
            loss = self._per_sample(shifted, mask, coefficients)
            if self.reduction == "sum":
                loss = loss.sum()
        with torch.no_grad():  # metrics: few ops, they are on the training hot path
            mean = F.column_mean(shifted, mask)
            worst = F.column_worst(shifted, mask)
            utopia = u.sum()
            reported = {**self.fixed_coefficients, **coefficients}
            out = {
                OUTPUT_KEYS.loss: loss,
                # raw statistics = shifted ones + utopia point
                OUTPUT_KEYS.nll_mean: mean.sum() + utopia,
                OUTPUT_KEYS.nll_worst: worst.sum() + utopia,
                OUTPUT_KEYS.utopia: utopia,
                **{name: self._metric(v, nll) for name, v in reported.items()},
                **self._extra_metrics(shifted, mask, u, coefficients),
            }
        return TensorDict._new_unsafe(out, batch_size=torch.Size([]))

    def __setattr__(self, name: str, value) -> None:
        bounds = self.__dict__.get("_bounds")
        buffers = self.__dict__.get("_buffers")
        if bounds is not None and name in bounds and buffers is not None and name in buffers:
            bounds[name].check(name, value)
            current = buffers[name]
            value = _column_values(name, torch.as_tensor(value), self.world_model)
            value = value.detach().to(device=current.device, dtype=current.dtype)
            if value.numel() == current.numel():
                # In place, like torchrl does for floats: device/dtype and aliases stay valid.
                with torch.no_grad():
                    current.copy_(value.reshape(current.shape))
            else:  # one value per column (per-group or per-agent coefficients), or back
                buffers[name] = value.clone().reshape(value.shape if value.numel() > 1 else ())
            return
        super().__setattr__(name, value)
