"""Twin-learner meta-optimisation of the loss hyperparameters (``docs/method.md``)."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule

from torchrl_bv._compile import check_compile_flag
from torchrl_bv.meta._twins import check_policy_ranges, coefficient_index, make_twins
from torchrl_bv.meta.errors import MetaOptimizationError
from torchrl_bv.meta.objectives import (
    NLL_BATCH_SIZE,
    WeightedMeanWorst,
    _column_statistics,
    _mean_over_valid,
)
from torchrl_bv.meta.policy import BetaMetaPolicy
from torchrl_bv.names import LOG_KEYS
from torchrl_bv.optim import TAdam
from torchrl_bv.optim.stacked import check_optimizer_class, make_optimizer
from torchrl_bv.trainers.base import EpochTrainerBase, _non_negative_float, _positive_int
from torchrl_bv.trainers.compiled import compiled_step_or_none
from torchrl_bv.trainers.protocol import announce_round, objective_stats

__all__ = ["TwinMetaOptimizer"]


class TwinMetaOptimizer(EpochTrainerBase):
    r"""Meta-optimises the loss hyperparameters while training the world model (twins).

    The whole method, one meta round at a time (by default one round per epoch, as in the
    reference; see :meth:`_round`):

    1. all twins start equal (parameters *and* optimiser state);
    2. the *base* twin trains with the policy mean :math:`\bar\alpha`, each of the
       ``num_samples`` *sample* twins with its own :math:`\alpha_k \sim \pi`, on the same
       mini-batches in the same order. The twins are one stacked parameter set (leading
       dimension ``1 + num_samples``) trained in one pass (agent-batched copies of the
       model, or :func:`torch.vmap`; see ``vectorize``) by one stacked optimiser in which
       every twin (and every agent) is its own learner;
    3. the meta-objective scores every twin on the validation data:
       :math:`\Delta L_k = L(\theta_k) - L(\theta_{base})`;
    4. the meta-policy takes one REINFORCE step on
       :math:`J = \frac1K \sum_k (\Delta L_k / \sigma) \log \pi(\alpha_k) - c_H\, \mathcal{H}(\pi)`
       (the base twin is the baseline of every sample; ``c_H = 0`` by default; ``sigma``
       the running ΔL scale of :meth:`BetaMetaPolicy.reinforce_objective`);
    5. the best twin (a sample wins ties with the base) overwrites the others, optimiser
       state included, and is written into ``world_model``; the loss module's ``alpha``
       (and ``beta``) are set to :math:`\bar\alpha`, the value logged as ``alpha_mean``.

    With ``per_agent=True`` (the paper's reading for several agents) every agent has its
    own alpha, its own meta-objective value (``meta_objective.column_values``) and its own
    winner decision; its REINFORCE term uses its own :math:`\Delta L`. Agents are
    independent models, so this equals separate twin runs per agent.

    A twin whose training loss or meta-objective is NaN/inf loses the round and the
    policy terms that involve it are skipped (logged as ``nonfinite_base`` /
    ``nonfinite_sample``); if every twin is non-finite a
    :class:`~torchrl_bv.meta.errors.MetaOptimizationError` is raised before anything is
    overwritten.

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
            the CVaR losses), one ``"<name>_<group>"`` per agent group of a multi-group
            model, or one per agent (:func:`~torchrl_bv.meta.per_agent_names`). Defaults to
            ``BetaMetaPolicy({"alpha": (0, 1)})`` (``{"q": (0, 1)}`` for
            :class:`~torchrl_bv.objectives.CVaRNLLLoss`), or one per agent with
            ``per_agent``.
        lr: learning rate of the world model's optimiser. Defaults to ``1e-4``.
        meta_lr: t-Adam learning rate of the meta-policy. Defaults to ``1e-4``.
        batch_size: mini-batch size. Defaults to ``64``.
        optimizer_class: the world model's optimiser, stepping the twins as one stacked
            learner, so it must be element-wise: :class:`~torchrl_bv.optim.TAdam` (default)
            or one of ``torch.optim.Adam``, ``AdamW``, ``SGD``, ``RMSprop``, ``Adamax``,
            ``NAdam``, ``RAdam``, ``Adagrad``.
        optimizer_kwargs: extra options of ``optimizer_class`` (besides ``lr``).
        entropy_coef: weight of the policy-entropy bonus. Defaults to ``0.0``.
        warmup_epochs: epochs during which the policy does not move (the twins still
            train and the winner is still kept). Defaults to ``0``.
        num_samples: sample twins per round, each with its own draw of alpha (``K``). More
            draws average the policy gradient over ``K`` comparisons for the price of
            ``K - 1`` more stacked twins. Defaults to ``1`` (the reference).
        meta_every: mini-batches per meta round; ``None`` (default, the reference) is one
            round per epoch. Smaller rounds give more policy steps per epoch; each round
            scores every twin on the validation data.
        per_agent: one alpha, meta-objective value and winner decision per agent.
        seed: seed of the batch order and of the policy draws. Defaults to ``0``.
        drop_last: drop an incomplete last mini-batch. Defaults to ``False``.
        val_statistics: also log the kept model's validation NLL mean/worst.
        val_objectives: more objectives ``(world_model, data) -> float`` of the kept model on the
            validation data, logged each epoch as ``val_<name>`` (e.g. the meta-objective
            at other ``w`` or ``H``, to compare runs under several objectives); they do not
            influence training.
        vectorize: how the twins are stacked: ``"vmap"`` (any world model, through
            :func:`torch.vmap`), ``"batched"`` (``GaussianWorldModel`` or
            ``MultiGroupWorldModel``: the twins are extra agents of agent-batched copies of
            the group models) or ``"auto"`` (default: batched when possible, else vmap). On
            a CPU the batched twins are the faster form; the measured ratios are printed by
            ``benchmarks/bench_twin_epoch.py``.
        compile: run every mini-batch's step of the twins (forward, loss, backward,
            t-Adam) as one :func:`torch.compile`'d graph
            (:class:`~torchrl_bv.trainers.compiled.CompiledTrainStep`), compiled at the first
            mini-batch; equal to eager training within
            :data:`~torchrl_bv.trainers.compiled.RTOL`/``ATOL``, not bitwise. Needs t-Adam;
            falls back to eager (one log line) where compilation fails. The scoring on the
            validation data stays eager. Defaults to ``False``.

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
        >>> loss = IDMOLoss(model)
        >>> twins = TwinMetaOptimizer(loss, WeightedMeanWorst(0.5), lr=1e-3, num_samples=2)
        >>> stats = twins.train_epoch(train, val)
        >>> sorted(k for k in stats if k.startswith("alpha"))
        ['alpha_concentration', 'alpha_mean', 'alpha_sample']
        >>> stats["winner_sample"] in (0.0, 1.0)
        True
        >>> float(loss.alpha) == stats["alpha_mean"]  # the loss holds the alpha in use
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
        num_samples: int = 1,
        meta_every: int | None = None,
        per_agent: bool = False,
        seed: int = 0,
        drop_last: bool = False,
        val_statistics: bool = True,
        val_objectives: Mapping[str, Callable[[nn.Module, TensorDictBase], float]] | None = None,
        vectorize: str = "auto",
        compile: bool = False,  # noqa: A002 (the option's name everywhere)
    ) -> None:
        self.compiled = check_compile_flag(compile)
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
            val_objectives=val_objectives,
        )
        declared = list(getattr(loss_module, "coefficients", {}))
        if not declared:
            raise ValueError(
                f"loss_module must declare coefficients to meta-optimise (e.g. IDMOLoss, "
                f"SPMOLoss, CVaRNLLLoss), got {type(loss_module).__name__}; train Mean/Worst "
                "with FixedAlphaTrainer"
            )
        if not isinstance(per_agent, bool):
            raise ValueError(f"per_agent must be a bool, got {per_agent!r}")
        if policy is None:  # alpha, or else the loss's first coefficient, over [0, 1]
            policy = BetaMetaPolicy.for_loss(loss_module, per_agent=per_agent)
        if not isinstance(policy, BetaMetaPolicy):
            raise ValueError(f"policy must be a BetaMetaPolicy, got {type(policy).__name__}")
        if per_agent:
            agent_names = list(BetaMetaPolicy.default_ranges(loss_module, per_agent=True))
            if list(policy.names) != agent_names:
                raise ValueError(
                    f"per_agent=True needs one policy name per agent, {agent_names}, got "
                    f"{list(policy.names)}"
                )
            if not callable(getattr(meta_objective, "column_values", None)):
                raise ValueError(
                    "per_agent=True needs a meta-objective with per-agent values "
                    f"(a column_values(world_model, data) method), got {meta_objective!r}"
                )
        self.index = coefficient_index(loss_module, list(policy.names))  # validates names
        check_policy_ranges(loss_module, policy)
        if (
            isinstance(warmup_epochs, bool)
            or not isinstance(warmup_epochs, int)
            or warmup_epochs < 0
        ):
            raise ValueError(f"warmup_epochs must be an int >= 0, got {warmup_epochs!r}")
        self.num_samples = _positive_int("num_samples", num_samples)
        self.meta_every = None if meta_every is None else _positive_int("meta_every", meta_every)
        self.per_agent = per_agent
        self.optimizer_class = check_optimizer_class(optimizer_class, stacked=True)
        self.policy = policy
        self.meta_lr = _non_negative_float("meta_lr", meta_lr)
        self.entropy_coef = _non_negative_float("entropy_coef", entropy_coef)
        self.warmup_epochs = warmup_epochs
        self.meta_optimizer = policy.make_optimizer(lr=self.meta_lr)

        num_twins = 1 + self.num_samples
        self.twins = make_twins(
            self.world_model, loss_module, list(policy.names), vectorize, num_twins
        )
        self.vectorize = type(self.twins).__name__
        self.optimizer = make_optimizer(
            self.optimizer_class,
            self.twins.param_groups(),
            lr=self.lr,
            kwargs=self.optimizer_kwargs,
            stacked=True,
        )
        self._compiled_step = None
        if self.compiled:
            self._compiled_step = compiled_step_or_none(
                self.twins.functional_step(),
                self.twins.named_leaves(),
                self.optimizer,
                "the twins' training step",
                batch_size=self.batch_size,
            )
        # One decision per agent column, or one for the whole model (columns=None).
        columns = sum(sub.num_columns for sub in self.world_model.submodels())
        self._decisions: list[list[int] | None] = (
            [[c] for c in range(columns)] if per_agent else [None]
        )
        # Per twin, the last round's statistics of eq. 17 (_score_twins), if shared.
        self._twin_statistics: list[tuple[torch.Tensor, ...]] = []
        # [T, n]: the values the twins train with in the current round.
        self.epoch_hyperparameters = torch.stack([policy.mean().detach()] * num_twins)
        self._set_loss_coefficients(policy.mean().detach())

    # ------------------------------------------------------------ contract
    @property
    def hyperparameter_names(self) -> list[str]:
        """The meta-policy's names (``alpha``, or one per group or agent, ``q``, ...)."""
        return list(self.policy.names)

    def _fingerprint_variant(self) -> str:
        return self.vectorize

    def _fingerprint_policy(self) -> str:
        policy = self.policy
        return json.dumps(
            {
                "names": list(policy.names),
                "low": policy.low.tolist(),
                "high": policy.high.tolist(),
                # the network's layout; the ΔL scale (delta_scale, added later) is the step's
                # bookkeeping, set again by the next round when an older checkpoint resumes
                "shapes": [
                    (n, tuple(t.shape))
                    for n, t in policy.state_dict().items()
                    if n != "delta_scale"
                ],
            }
        )

    # ------------------------------------------------------------ parameters
    @property
    def twin_params(self) -> TensorDict:
        """The twins' parameters as one TensorDict of batch size ``[T]`` (shares storage).

        Index 0 is the base twin, 1.. the sample twins; keys are the world model's nested
        parameter names, as :meth:`tensordict.TensorDict.from_module` spells them, and every
        entry has the model parameter's shape behind the twin dimension.
        """
        return self.twins.as_tensordict()

    @torch.no_grad()
    def _copy_twin(self, src: int, dst: int, columns: list[int] | None = None) -> None:
        self.twins.copy(src, dst, columns, optimizer=self.optimizer)

    @torch.no_grad()
    def _set_loss_coefficients(self, hyper: torch.Tensor) -> None:
        """Writes ``hyper [n]`` into the loss's coefficient buffers (per column if needed)."""
        for name, i in self.index.items():
            setattr(self.loss_module, name, hyper[i].to(getattr(self.loss_module, name).dtype))

    # ----------------------------------------------------------------- epoch
    def _scores(self, val_data: TensorDictBase) -> list[float] | torch.Tensor:
        """The meta-objective of the model: a float, or ``[M]`` per agent (``per_agent``)."""
        if not self.per_agent:
            return self._meta(val_data)
        with torch.no_grad():
            values = self.meta_objective.column_values(self.world_model, val_data)
        return torch.as_tensor(values, dtype=torch.float64).reshape(-1).tolist()

    def _draw(self) -> torch.Tensor:
        """``num_samples`` draws of the policy, ``[K, n]``."""
        return torch.stack(
            [self.policy.sample(generator=self.generator) for _ in range(self.num_samples)]
        )

    def _round(
        self,
        batches: list[TensorDictBase],
        val_data: TensorDictBase,
        samples: torch.Tensor,
        *,
        update_policy: bool,
    ) -> dict[str, Any]:
        """One meta round (steps 1-5 above): train, score, REINFORCE step, keep the best.

        Returns the round's values for the epoch statistics.
        """
        device = self.twins.parameters()[0].device
        with torch.no_grad():
            hyper_mean = self.policy.mean().detach()
        hyper = torch.cat([hyper_mean[None], samples]).to(device)  # [T, n]
        self.epoch_hyperparameters = hyper
        mean_sum, worst_sum = self._train_twins(batches, hyper)
        meta = self._score_twins(val_data)
        ok, scored = self._usable(mean_sum, meta)
        delta = torch.where(ok[1:] & ok[:1], meta[1:] - meta[:1], torch.nan)  # [K, D]
        updated = update_policy and self._policy_step(samples, delta)
        winners = self._winners(meta, ok, scored)
        self._keep(winners)
        self._set_loss_coefficients(hyper_mean)
        return {
            "hyper_mean": hyper_mean,
            "hyper_sample": samples[0],
            "meta": meta,
            "delta": delta,
            "winners": winners,
            "ok": ok,
            "updated": updated,
            "train_mean": self._kept(mean_sum, winners) / len(batches),
            "train_worst": self._kept(worst_sum, winners) / len(batches),
        }

    def _train_twins(
        self, batches: list[TensorDictBase], hyper: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Trains twin ``t`` with ``hyper[t]`` on ``batches``; the summed batch NLL ``[T, M]``.

        Returns the sums over the batches of every twin's batch-mean and batch-worst NLL.
        """
        prepared = self.twins.prepare(hyper)
        mean_sum = worst_sum = None
        for batch in batches:
            mean, worst = self._twin_step(batch, prepared)
            mean_sum = mean if mean_sum is None else mean_sum + mean
            worst_sum = worst if worst_sum is None else worst_sum + worst
        return mean_sum, worst_sum

    def _twin_step(self, batch: TensorDictBase, prepared) -> tuple[torch.Tensor, torch.Tensor]:
        """One mini-batch of every twin; their batch NLL mean and worst ``[T, M]``."""
        if self._compiled_step is not None:
            out = self._compiled_step(batch, prepared)
            if out is not None:
                return out
        objective, mean, worst = self.twins.step(batch, prepared)
        objective.backward()
        self.optimizer.step()
        self.optimizer.zero_grad()
        return mean, worst

    def _score_twins(self, val_data: TensorDictBase) -> torch.Tensor:
        """The meta-objective of every twin, ``[T, D]``: one column per decision.

        ``D = 1`` (the whole model), or one per agent with ``per_agent``. Each twin is
        written into ``world_model`` in turn to be scored.
        """
        scores = []
        shared = self._shares_statistics()
        self._twin_statistics = []
        for index in range(self.num_samples + 1):
            self.twins.load_into_model(index)
            if shared:  # eq. 17 from the statistics, which the kept twin's logs reuse
                statistics = _column_statistics(self.world_model, val_data, NLL_BATCH_SIZE)
                self._twin_statistics.append(statistics)
                scores.append(_mean_over_valid(*self.meta_objective._from_statistics(*statistics)))
            else:
                scores.append(self._scores(val_data))
        return torch.tensor(scores, dtype=torch.float64).reshape(self.num_samples + 1, -1)

    def _shares_statistics(self) -> bool:
        """Whether eq. 17 and the validation statistics come from one pass over the data.

        For a :class:`~torchrl_bv.meta.WeightedMeanWorst` meta-objective (not per agent)
        evaluated in chunks of the statistics' size, its per-column statistics of a twin are
        exactly :func:`~torchrl_bv.meta.objectives.nll_statistics` of that twin's weights:
        the kept twin's ``val_nll_mean``/``val_nll_worst`` are read from them instead of a
        third pass over the validation data (bit for bit the same numbers).
        """
        meta = self.meta_objective
        return (
            self.val_statistics
            and not self.per_agent
            and type(meta) is WeightedMeanWorst
            and meta.batch_size == NLL_BATCH_SIZE
        )

    def _usable(
        self, mean_sum: torch.Tensor, meta: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Which twins count in each decision: ``ok [T, D]``, and ``scored [D]`` (any ok).

        A twin counts when its training NLL (every batch, every column of the decision)
        and its meta-objective are finite.

        Raises:
            MetaOptimizationError: nothing can be scored.
        """
        # A NaN/inf NLL of a valid sample in any batch makes that twin's sum non-finite:
        # one check per round instead of one device sync (or extra ops) per step.
        finite_columns = torch.isfinite(mean_sum).cpu()  # [T, M]
        ok = torch.stack(
            [
                finite_columns.all(-1) if cols is None else finite_columns[:, cols].all(-1)
                for cols in self._decisions
            ],
            -1,
        ) & torch.isfinite(meta)
        # Per agent, an agent that no twin can be scored for (e.g. no valid validation
        # sample: NaN column value) keeps its base twin and gives no policy term; only when
        # nothing at all can be scored does training stop.
        scored = ok.any(0)
        if not bool(scored.all() if not self.per_agent else scored.any()):
            raise MetaOptimizationError(
                f"epoch {self.epoch}: every twin is non-finite (training loss finite: "
                f"{finite_columns.all(-1).tolist()}, meta-objective: {meta.tolist()}); "
                "lower lr or check the data for NaN/inf"
            )
        return ok, scored

    def _policy_step(self, samples: torch.Tensor, delta: torch.Tensor) -> bool:
        """One REINFORCE step on the advantages ``delta [K, D]``; whether it was taken.

        No step when no advantage is finite.
        """
        policy = self.policy
        usable = torch.isfinite(delta)
        if not bool(usable.any()):
            return False
        # delta: [K, n] per agent (hyperparameter i is agent column i), else [K, 1]
        objective = policy.reinforce_objective(samples, delta)
        if self.entropy_coef:
            objective = objective - self.entropy_coef * policy.entropy()
        self.meta_optimizer.zero_grad()
        objective.backward()
        self.meta_optimizer.step()
        return True

    def _winners(self, meta: torch.Tensor, ok: torch.Tensor, scored: torch.Tensor) -> torch.Tensor:
        """The kept twin of every decision, ``[D]``: the best one, 0 where none is scored.

        On a tie a sample beats the base (the reference rule).
        """
        ranked = torch.where(ok, meta, torch.inf)
        best_sample = ranked[1:].argmin(0) + 1
        sample_wins = (ranked[1:].min(0).values <= ranked[0]) & scored
        return torch.where(sample_wins, best_sample, torch.zeros_like(best_sample))

    def _keep(self, winners: torch.Tensor) -> None:
        """Copies every decision's winner over the other twins, and into ``world_model``."""
        for cols, winner in zip(self._decisions, winners.tolist()):
            for other in range(self.num_samples + 1):
                if other != winner:
                    self._copy_twin(winner, other, cols)
        self.twins.load_into_model(0)  # every twin now holds the kept model

    def _kept(self, per_twin: torch.Tensor, winners: torch.Tensor) -> torch.Tensor:
        """Columns ``[M]`` of the kept twin(s) of a ``[T, M]`` statistic."""
        per_twin = per_twin.detach().cpu()
        if not self.per_agent:
            return per_twin[int(winners[0])]
        return per_twin[winners, torch.arange(per_twin.shape[1])]

    def _train_epoch(
        self, train_data: TensorDictBase, val_data: TensorDictBase | None
    ) -> dict[str, float]:
        if val_data is None:
            raise ValueError("val_data is required: the twins are compared on it")
        self.twins.refresh_normalizers()
        samples = self._draw()  # before the shuffle: the reference's order of draws
        batches = self.epoch_batches(train_data)
        size = len(batches) if self.meta_every is None else self.meta_every
        update = self.epoch >= self.warmup_epochs
        rounds = []
        per_epoch = -(-len(batches) // size)  # meta rounds per epoch, the same every epoch
        for start in range(0, len(batches), size):
            if start:
                samples = self._draw()
            chunk = batches[start : start + size]
            announce_round(self.meta_objective, self.epoch * per_epoch + start // size)
            rounds.append(self._round(chunk, val_data, samples, update_policy=update))
        last = rounds[-1]
        winners = torch.stack([r["winners"] for r in rounds])
        weights = torch.tensor([len(batches[i : i + size]) for i in range(0, len(batches), size)])
        train_mean = sum(w * r["train_mean"] for w, r in zip(weights, rounds)) / weights.sum()
        train_worst = sum(w * r["train_worst"] for w, r in zip(weights, rounds)) / weights.sum()
        meta, winner = last["meta"], last["winners"]
        kept_meta = meta.gather(0, winner[None]).squeeze(0)

        stats = {}
        with torch.no_grad():
            concentration = torch.stack(self.policy.concentrations()).sum(0)
        for i, name in enumerate(self.policy.names):
            stats[LOG_KEYS.mean(name)] = float(last["hyper_mean"][i])
            stats[LOG_KEYS.sample(name)] = float(last["hyper_sample"][i])
            stats[LOG_KEYS.concentration(name)] = float(concentration[i])
        alphas = [i for i, n in enumerate(self.policy.names) if n.startswith("alpha")]
        if "alpha" not in self.policy.names and alphas:  # per group / agent: their mean too
            stats[LOG_KEYS.mean("alpha")] = float(last["hyper_mean"][alphas].mean())
            stats[LOG_KEYS.sample("alpha")] = float(last["hyper_sample"][alphas].mean())
        stats.update(
            {
                LOG_KEYS.meta_base: float(meta[0].mean()),
                LOG_KEYS.meta_sample: float(meta[1].mean()),
                LOG_KEYS.meta_delta: float(last["delta"][0].mean()),
                LOG_KEYS.winner_sample: float((winners > 0).double().mean()),
                LOG_KEYS.policy_updated: float(sum(r["updated"] for r in rounds) / len(rounds)),
                LOG_KEYS.nonfinite_base: float(any(not r["ok"][0].all() for r in rounds)),
                LOG_KEYS.nonfinite_sample: float(any(not r["ok"][1:].all() for r in rounds)),
                LOG_KEYS.meta_rounds: float(len(rounds)),
                LOG_KEYS.train_nll_mean: float(train_mean.mean()),
                LOG_KEYS.train_nll_worst: float(train_worst.mean()),
                LOG_KEYS.val_meta: float(kept_meta.mean()),
            }
        )
        kept = None  # the kept twin's statistics of the last round, if it scored with them
        if self._twin_statistics:
            kept = self._twin_statistics[int(winner[0])][:2]
        stats.update(self._validation_statistics(val_data, kept))
        stats.update(objective_stats(self.meta_objective))  # e.g. a closed-loop objective's cost
        return stats

    # ------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: twins, both optimisers, policy, RNG, epoch.

        Only tensors, numbers, strings and containers: loadable with
        ``torch.load(weights_only=True)``.
        """
        state = self._base_state()
        state.update(
            twin_params={name: v.detach().clone() for name, v in self.twins.canonical().items()},
            optimizer=self.optimizer.state_dict(),
            policy=self.policy.state_dict(),
            meta_optimizer=self.meta_optimizer.state_dict(),
            loss_coefficients={
                name: getattr(self.loss_module, name).detach().clone() for name in self.index
            },
        )
        return state

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """Restores a :meth:`state_dict` (in place: optimisers keep their parameters)."""
        self.twins.load_canonical(state_dict["twin_params"])
        self.optimizer.load_state_dict(state_dict["optimizer"])
        self.policy.load_state_dict(state_dict["policy"])
        self.meta_optimizer.load_state_dict(state_dict["meta_optimizer"])
        for name, value in state_dict.get("loss_coefficients", {}).items():
            setattr(self.loss_module, name, value)
        self._load_base_state(state_dict)
