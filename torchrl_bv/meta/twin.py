"""Twin-learner meta-optimisation of the loss hyperparameters (docs/method.md, section 3)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule

from torchrl_bv.meta._base import LOG_KEYS, EpochTrainerBase, _non_negative_float
from torchrl_bv.meta._optim import check_optimizer_class, copy_learner_state_, make_optimizer
from torchrl_bv.meta._twins import check_policy_ranges, coefficient_index, make_twins
from torchrl_bv.meta.errors import MetaOptimizationError
from torchrl_bv.meta.policy import BetaMetaPolicy
from torchrl_bv.optim import TAdam

__all__ = ["TwinMetaOptimizer"]

BASE, SAMPLE = 0, 1


class TwinMetaOptimizer(EpochTrainerBase):
    r"""Meta-optimises the loss hyperparameters while training the world model (twins).

    Each call of :meth:`train_epoch` follows ``docs/method.md`` section 3 exactly:

    1. both twins start equal (parameters *and* optimiser state);
    2. the *base* twin trains one epoch with the policy mean :math:`\bar\alpha`, the
       *sample* twin with :math:`\alpha \sim \pi`, on the same mini-batches in the same
       order. The twins are one stacked parameter set (leading dimension 2) trained in one
       pass (agent-batched copies of the model, or :func:`torch.vmap`; see ``vectorize``)
       and one :class:`~torchrl_bv.optim.TAdam` with ``stacked_dims=1`` (or another
       element-wise ``optimizer_class``), so a step is two independent optimiser steps;
    3. the meta-objective scores both on the validation data:
       :math:`\Delta L = L(\theta_{sample}) - L(\theta_{base})`;
    4. the meta-policy takes one REINFORCE step on
       :math:`J = \Delta L \log \pi(\alpha) - c_H\, \mathcal{H}(\pi)` (``c_H = 0`` by default);
    5. the loser is overwritten by the winner (``ΔL <= 0``: the sample twin wins),
       optimiser state included, and the winner is written into ``world_model``.

    A twin whose training loss or meta-objective is NaN/inf loses the epoch and the policy
    step is skipped (logged as ``nonfinite_base``/``nonfinite_sample``); if both are
    non-finite a :class:`~torchrl_bv.meta.errors.MetaOptimizationError` is raised before
    anything is overwritten.

    Args:
        loss_module: a loss with meta-optimisable coefficients (e.g.
            :class:`~torchrl_bv.objectives.IDMOLoss`, :class:`~torchrl_bv.objectives.SPMOLoss`
            or a CVaR loss) around the world model (single- or multi-agent); its
            ``objective(nll, mask, **coefficients)`` is called with one value per twin
            (and column).
        meta_objective: callable ``(world_model, validation_data) -> float``, lower is
            better (e.g. :class:`~torchrl_bv.meta.WeightedMeanWorst`).

    Keyword Args:
        policy: the meta-policy; its names are coefficients the loss declares in
            ``loss_module.coefficients`` (``"alpha"``, ``"beta"`` for SPMO, ``"q"`` for
            the CVaR losses), or one ``"<name>_<group>"`` per agent group of a
            multi-group model (each group trained with its own value). Defaults to
            ``BetaMetaPolicy({"alpha": (0, 1)})`` (``{"q": (0, 1)}`` for
            :class:`~torchrl_bv.objectives.CVaRNLLLoss`).
        lr: learning rate of the world model's optimiser. Defaults to ``1e-4``.
        meta_lr: t-Adam learning rate of the meta-policy. Defaults to ``1e-4``.
        batch_size: mini-batch size. Defaults to ``64``.
        optimizer_class: the world model's optimiser, stepping both twins as one stacked
            learner, so it must be element-wise: :class:`~torchrl_bv.optim.TAdam` (default,
            with ``stacked_dims=1``) or one of ``torch.optim.Adam``, ``AdamW``, ``SGD``,
            ``RMSprop``, ``Adamax``, ``NAdam``, ``RAdam``, ``Adagrad``.
        optimizer_kwargs: extra options of ``optimizer_class`` (besides ``lr``).
        entropy_coef: weight of the policy-entropy bonus. Defaults to ``0.0``.
        warmup_epochs: epochs during which the policy does not move (the twins still
            train and the winner is still kept). Defaults to ``0``.
        seed: seed of the batch order and of the policy draws. Defaults to ``0``.
        drop_last: drop an incomplete last mini-batch. Defaults to ``False``.
        val_statistics: also log the kept model's validation NLL mean/worst.
        vectorize: how the twins are stacked: ``"vmap"`` (any world model, through
            :func:`torch.vmap`), ``"batched"`` (``GaussianWorldModel`` or
            ``MultiGroupWorldModel``: the twins are twice the agents of agent-batched
            copies of the group models) or ``"auto"`` (default: batched when possible, else
            vmap). On a CPU the batched twins are the faster form; the measured ratios are
            printed by ``benchmarks/bench_twin_epoch.py``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.meta import TwinMetaOptimizer, WeightedMeanWorst
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import IDMOLoss
        >>> _ = torch.manual_seed(0)
        >>> def transitions(n):
        ...     obs, act = torch.randn(n, 2), torch.randn(n, 1)
        ...     nxt = TensorDict(observation=obs + 0.1 * act, batch_size=[n])
        ...     return TensorDict(observation=obs, action=act, next=nxt, batch_size=[n])
        >>> train, val = transitions(256), transitions(64)
        >>> model = GaussianWorldModel(2, 1, hidden_sizes=(16,)).fit_normalizer(train)
        >>> twins = TwinMetaOptimizer(IDMOLoss(model), WeightedMeanWorst(0.5), lr=1e-3)
        >>> stats = twins.train_epoch(train, val)
        >>> sorted(k for k in stats if k.startswith("alpha"))
        ['alpha_mean', 'alpha_sample']
        >>> stats["winner_sample"] in (0.0, 1.0)
        True
    """

    def __init__(
        self,
        loss_module: LossModule,
        meta_objective: Callable[[nn.Module, TensorDictBase], float],
        *,
        policy: BetaMetaPolicy | None = None,
        lr: float = 1e-4,
        meta_lr: float = 1e-4,
        batch_size: int = 64,
        optimizer_class: type[torch.optim.Optimizer] = TAdam,
        optimizer_kwargs: dict[str, Any] | None = None,
        entropy_coef: float = 0.0,
        warmup_epochs: int = 0,
        seed: int = 0,
        drop_last: bool = False,
        val_statistics: bool = True,
        vectorize: str = "auto",
    ) -> None:
        if meta_objective is None:
            raise ValueError("meta_objective must be a callable (world_model, data) -> float")
        super().__init__(
            loss_module,
            meta_objective,
            batch_size=batch_size,
            lr=lr,
            optimizer_kwargs=optimizer_kwargs,
            seed=seed,
            drop_last=drop_last,
            val_statistics=val_statistics,
        )
        declared = list(getattr(loss_module, "coefficients", {}))
        if not declared:
            raise ValueError(
                f"loss_module must declare coefficients to meta-optimise (e.g. IDMOLoss, "
                f"SPMOLoss, CVaRNLLLoss), got {type(loss_module).__name__}; train Mean/Worst "
                "with FixedAlphaTrainer"
            )
        if policy is None:  # alpha, or else the loss's first coefficient, over [0, 1]
            policy = BetaMetaPolicy({"alpha" if "alpha" in declared else declared[0]: (0, 1)})
        if not isinstance(policy, BetaMetaPolicy):
            raise ValueError(f"policy must be a BetaMetaPolicy, got {type(policy).__name__}")
        coefficient_index(loss_module, list(policy.names))  # validates the names
        check_policy_ranges(loss_module, policy)
        if (
            isinstance(warmup_epochs, bool)
            or not isinstance(warmup_epochs, int)
            or warmup_epochs < 0
        ):
            raise ValueError(f"warmup_epochs must be an int >= 0, got {warmup_epochs!r}")
        self.optimizer_class = check_optimizer_class(optimizer_class, stacked=True)
        self.policy = policy
        self.meta_lr = _non_negative_float("meta_lr", meta_lr)
        self.entropy_coef = _non_negative_float("entropy_coef", entropy_coef)
        self.warmup_epochs = warmup_epochs
        self.meta_optimizer = policy.make_optimizer(lr=self.meta_lr)

        self.twins = make_twins(self.world_model, loss_module, list(policy.names), vectorize)
        self.vectorize = type(self.twins).__name__
        self.optimizer = make_optimizer(
            self.optimizer_class,
            self.twins.parameters(),
            lr=self.lr,
            kwargs=self.optimizer_kwargs,
            stacked=True,
        )
        # [2, n]: the values the base and the sample twin train with in the current epoch.
        self.epoch_hyperparameters = torch.stack([policy.mean().detach()] * 2)

    # ------------------------------------------------------------ parameters
    @property
    def twin_params(self) -> TensorDict:
        """The twins' parameters as one TensorDict of batch size ``[2]`` (shares storage).

        Index 0 is the base twin, 1 the sample twin; keys are the world model's nested
        parameter names, as :meth:`tensordict.TensorDict.from_module` spells them, and every
        entry has the model parameter's shape behind the twin dimension.
        """
        return self.twins.as_tensordict()

    @torch.no_grad()
    def _copy_twin(self, src: int, dst: int) -> None:
        self.twins.copy(src, dst)
        copy_learner_state_(self.optimizer, src, dst)

    # ----------------------------------------------------------------- epoch
    def _train_epoch(
        self, train_data: TensorDictBase, val_data: TensorDictBase | None
    ) -> dict[str, float]:
        if val_data is None:
            raise ValueError("val_data is required: the twins are compared on it")
        policy = self.policy
        device = self.twins.parameters()[0].device
        self.twins.refresh_normalizers()
        with torch.no_grad():
            hyper_mean = policy.mean().detach()
        hyper_sample = policy.sample(generator=self.generator)
        hyper = torch.stack([hyper_mean, hyper_sample]).to(device)
        self.epoch_hyperparameters = hyper

        prepared = self.twins.prepare(hyper)
        mean_sum = worst_sum = None
        batches = self.epoch_batches(train_data)
        for batch in batches:
            objective, mean, worst = self.twins.step(batch, prepared)
            objective.backward()
            self.optimizer.step()
            self.optimizer.zero_grad()
            mean_sum = mean if mean_sum is None else mean_sum + mean
            worst_sum = worst if worst_sum is None else worst_sum + worst
        # A NaN/inf NLL of a valid sample in any batch makes that twin's sum non-finite:
        # one check per epoch instead of one device sync (or extra ops) per step.
        finite = torch.isfinite(mean_sum).all(-1)

        meta = []
        for index in (BASE, SAMPLE):
            self.twins.load_into_model(index)
            meta.append(self._meta(val_data))
        ok = [bool(finite[i]) and math.isfinite(meta[i]) for i in (BASE, SAMPLE)]
        if not any(ok):
            raise MetaOptimizationError(
                f"epoch {self.epoch}: both twins are non-finite (training loss finite: "
                f"{finite.tolist()}, meta-objective: base={meta[BASE]!r}, "
                f"sample={meta[SAMPLE]!r}); lower lr or check the data for NaN/inf"
            )
        delta = meta[SAMPLE] - meta[BASE] if all(ok) else math.nan
        update = all(ok) and self.epoch >= self.warmup_epochs
        if update:
            log_prob = policy.log_prob(hyper_sample)
            objective = delta * log_prob
            if self.entropy_coef:
                objective = objective - self.entropy_coef * policy.entropy()
            self.meta_optimizer.zero_grad()
            objective.backward()
            self.meta_optimizer.step()
        winner = SAMPLE if (not ok[BASE] or (ok[SAMPLE] and delta <= 0)) else BASE
        self._copy_twin(winner, 1 - winner)
        self.twins.load_into_model(winner)

        stats = {}
        for i, name in enumerate(policy.names):
            stats[LOG_KEYS.mean(name)] = float(hyper_mean[i])
            stats[LOG_KEYS.sample(name)] = float(hyper_sample[i])
        stats.update(
            {
                LOG_KEYS.meta_base: meta[BASE],
                LOG_KEYS.meta_sample: meta[SAMPLE],
                LOG_KEYS.meta_delta: delta,
                LOG_KEYS.winner_sample: float(winner == SAMPLE),
                LOG_KEYS.policy_updated: float(update),
                LOG_KEYS.nonfinite_base: float(not ok[BASE]),
                LOG_KEYS.nonfinite_sample: float(not ok[SAMPLE]),
                LOG_KEYS.train_nll_mean: float(mean_sum[winner].mean() / len(batches)),
                LOG_KEYS.train_nll_worst: float(worst_sum[winner].mean() / len(batches)),
                LOG_KEYS.val_meta: meta[winner],
            }
        )
        stats.update(self._validation_statistics(val_data))
        return stats

    # ------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: twins, both optimisers, policy, RNG, epoch.

        Only tensors, numbers, strings and containers: loadable with
        ``torch.load(weights_only=True)``.
        """
        state = self._base_state()
        state.update(
            world_model=self.world_model.state_dict(),
            twin_params={name: v.detach().clone() for name, v in self.twins.canonical().items()},
            optimizer=self.optimizer.state_dict(),
            policy=self.policy.state_dict(),
            meta_optimizer=self.meta_optimizer.state_dict(),
        )
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restores a :meth:`state_dict` (in place: optimisers keep their parameters)."""
        self.world_model.load_state_dict(state_dict["world_model"])
        self.twins.load_canonical(state_dict["twin_params"])
        self.optimizer.load_state_dict(state_dict["optimizer"])
        self.policy.load_state_dict(state_dict["policy"])
        self.meta_optimizer.load_state_dict(state_dict["meta_optimizer"])
        self._load_base_state(state_dict)
