"""One learner with fixed loss hyperparameters: the Mean/Worst/IDMO/SPMO baselines."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import LossModule

from torchrl_bv._compile import check_compile_flag
from torchrl_bv.names import LOG_KEYS
from torchrl_bv.optim import TAdam
from torchrl_bv.optim.stacked import check_optimizer_class, make_optimizer
from torchrl_bv.trainers.base import EpochTrainerBase, column_stats, learner_groups
from torchrl_bv.trainers.compiled import call_with_parameters, compiled_step_or_none
from torchrl_bv.trainers.errors import TrainingError
from torchrl_bv.trainers.protocol import announce_round, objective_stats

__all__ = ["FixedAlphaTrainer"]


def _coefficient(loss_module: LossModule, name: str) -> float:
    # Mean / Worst report their implied (alpha, beta) as class constants.
    values = {**loss_module.fixed_coefficients, **loss_module.coefficient_values()}
    return float(values.get(name, math.nan))


class FixedAlphaTrainer(EpochTrainerBase):
    """Trains one world model with the loss's own, fixed ``alpha``/``beta``.

    The baselines of the reference experiments (Mean, Worst, fixed IDMO/SPMO) run through
    the same epoch loop, batch order, optimiser (t-Adam by default), statistics and
    checkpoints as :class:`~torchrl_bv.meta.TwinMetaOptimizer`, so comparisons are like for
    like; only the twin and policy machinery is absent. The model is trained directly (no vmap).
    An :class:`~torchrl_bv.trainers.EpochTrainer` (also importable as
    ``torchrl_bv.meta.FixedAlphaTrainer``). A NaN/inf training loss raises
    :class:`~torchrl_bv.trainers.TrainingError`.

    Args:
        loss_module: any :mod:`torchrl_bv.objectives` loss.
        meta_objective: optional callable ``(world_model, data) -> float`` reported as
            ``val_meta`` each epoch (it does not influence training).

    Keyword Args:
        lr: learning rate of the optimiser. Defaults to ``1e-4``.
        batch_size: mini-batch size. Defaults to ``64``.
        optimizer_class: any :class:`torch.optim.Optimizer` subclass that takes ``lr`` and
            steps without a closure (not LBFGS). Defaults to :class:`~torchrl_bv.optim.TAdam`.
        optimizer_kwargs: extra options of ``optimizer_class`` (besides ``lr``).
        seed: seed of the batch order. Defaults to ``0``.
        drop_last: drop an incomplete last mini-batch. Defaults to ``False``.
        val_statistics: also log the validation NLL mean/worst.
        val_objectives: more objectives ``(world_model, data) -> float`` of the model on the
            validation data, logged each epoch as ``val_<name>`` (e.g. the meta-objective
            at other ``w`` or ``H``, to compare runs under several objectives); they do not
            influence training.
        compile: run every mini-batch's step (forward, loss, backward, t-Adam) as one
            :func:`torch.compile`'d graph
            (:class:`~torchrl_bv.trainers.compiled.CompiledTrainStep`), compiled at the
            first mini-batch; equal to eager training within
            :data:`~torchrl_bv.trainers.compiled.RTOL`/``ATOL``, not bitwise. Needs t-Adam;
            falls back to eager (one log line) where compilation fails. Defaults to
            ``False`` (eager, bitwise the reference numbers).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.trainers import FixedAlphaTrainer
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import MeanNLLLoss
        >>> def transitions(n):
        ...     obs = torch.randn(n, 2)
        ...     return TensorDict(observation=obs, action=torch.zeros(n, 1),
        ...                       next=TensorDict(observation=obs, batch_size=[n]),
        ...                       batch_size=[n])
        >>> train = transitions(128)
        >>> model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(train)
        >>> trainer = FixedAlphaTrainer(MeanNLLLoss(model), lr=1e-3)
        >>> stats = trainer.train_epoch(train, transitions(32))
        >>> stats["alpha_mean"], stats["epoch"]
        (0.0, 0.0)
    """

    def __init__(
        self,
        loss_module: LossModule,
        meta_objective: Callable[[nn.Module, TensorDictBase], float] | None = None,
        *,
        lr: float = 1e-4,
        batch_size: int = 64,
        optimizer_class: type[torch.optim.Optimizer] = TAdam,
        optimizer_kwargs: dict[str, Any] | None = None,
        seed: int = 0,
        drop_last: bool = False,
        val_statistics: bool = True,
        val_objectives: Mapping[str, Callable[[nn.Module, TensorDictBase], float]] | None = None,
        compile: bool = False,  # noqa: A002 (the option's name everywhere)
    ) -> None:
        self.compiled = check_compile_flag(compile)
        super().__init__(
            loss_module,
            meta_objective,
            batch_size=batch_size,
            lr=lr,
            optimizer_kwargs=optimizer_kwargs,
            seed=seed,
            drop_last=drop_last,
            val_statistics=val_statistics,
            val_objectives=val_objectives,
        )
        self.optimizer_class = check_optimizer_class(optimizer_class, stacked=False)
        self.optimizer = make_optimizer(
            self.optimizer_class,
            learner_groups(self.world_model),
            lr=self.lr,
            kwargs=self.optimizer_kwargs,
            stacked=False,
        )
        self._compiled_step = None
        if self.compiled:
            model = self.world_model
            self._log_prob = call_with_parameters(model, model.agent_log_prob)
            self._compiled_step = compiled_step_or_none(
                self._objective,
                dict(model.named_parameters()),
                self.optimizer,
                "the training step",
                batch_size=self.batch_size,
            )

    def _objective(self, params, batch):
        """The step of :meth:`_step` as a function of the parameters (for the compiled step)."""
        loss = self.loss_module
        nll = -self._log_prob(params, batch)
        mask = loss.valid_mask(batch)
        mean, worst = column_stats(nll, mask)
        on_mean = loss.mean_branch(nll.detach(), mask)  # aux holds tensors only, no None
        return loss.objective(nll, mask), (mean, worst) + (() if on_mean is None else (on_mean,))

    def _step(self, batch: TensorDictBase):
        """One mini-batch: ``(nll mean [M], nll worst [M], mean-branch share or None)``."""
        if self._compiled_step is not None:
            out = self._compiled_step(batch)
            if out is not None:
                return out if len(out) == 3 else (*out, None)
        model, loss = self.world_model, self.loss_module
        nll = -model.agent_log_prob(batch)
        mask = loss.valid_mask(batch)
        objective = loss.objective(nll, mask)
        objective.backward()
        self.optimizer.step()
        self.optimizer.zero_grad()
        mean, worst = column_stats(nll, mask)
        return mean, worst, loss.mean_branch(nll.detach(), mask)

    def _train_epoch(
        self, train_data: TensorDictBase, val_data: TensorDictBase | None
    ) -> dict[str, float]:
        loss = self.loss_module
        mean_sum = worst_sum = None
        branch = []
        batches = self.epoch_batches(train_data)
        for batch in batches:
            mean, worst, on_mean = self._step(batch)
            if on_mean is not None:
                branch.append(on_mean)
            mean_sum = mean if mean_sum is None else mean_sum + mean
            worst_sum = worst if worst_sum is None else worst_sum + worst
        # A NaN/inf NLL of a valid sample in any batch makes the sum non-finite (checked
        # once per epoch, as for the twins).
        if not bool(torch.isfinite(mean_sum).all()):
            raise TrainingError(
                f"epoch {self.epoch}: the training loss became NaN/inf; lower lr or check the "
                "data for NaN/inf"
            )
        announce_round(self.meta_objective, self.epoch)  # one round per epoch (closed loop)
        stats = {
            LOG_KEYS.mean("alpha"): _coefficient(loss, "alpha"),
            LOG_KEYS.train_nll_mean: float(mean_sum.mean() / len(batches)),
            LOG_KEYS.train_nll_worst: float(worst_sum.mean() / len(batches)),
            LOG_KEYS.val_meta: self._meta(val_data),
        }
        for name in loss.coefficients:  # the loss's own coefficients (beta, q, ...)
            if name != "alpha":
                stats[LOG_KEYS.mean(name)] = _coefficient(loss, name)
        if branch:
            stats[LOG_KEYS.train_mean_branch] = float(torch.stack(branch).mean())
        stats.update(self._validation_statistics(val_data))
        stats.update(objective_stats(self.meta_objective))  # e.g. a closed-loop objective's cost
        return stats

    def state_dict(self) -> dict[str, Any]:
        """Model, optimiser, RNG and epoch (``torch.load(weights_only=True)``-safe)."""
        state = self._base_state()
        state.update(optimizer=self.optimizer.state_dict())
        return state

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """Restores a :meth:`state_dict` in place."""
        self.optimizer.load_state_dict(state_dict["optimizer"])
        self._load_base_state(state_dict)
