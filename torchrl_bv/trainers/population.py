"""A population of fixed-coefficient learners trained as one stacked model.

A grid search over a loss coefficient (``alpha = 0, 0.1, ..., 1``) trains one model per
value on the same data; :class:`PopulationTrainer` trains them all at once, as the
learners of the model's stacked copy (``world_model.stacked(T)``, one batched matrix
product per layer), stepped by one optimiser with one learner per member (t-Adam's
Student-t statistics per member), exactly like the twins of
:class:`~torchrl_bv.meta.TwinMetaOptimizer` but with no meta-policy and no winner:
member ``t`` keeps its own coefficients for the whole run.

Every member sees the mini-batches a separate :class:`~torchrl_bv.trainers.FixedAlphaTrainer`
run with the same seed sees (one shuffle per epoch from the same generator), and reports
the same statistics, so a member's numbers equal a separate run's within the rounding
of the batched matrix products (measured in ``tests/test_population.py``; a population
of one is bitwise a single run).
"""

from __future__ import annotations

import copy
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule
from torchrl.objectives.common import AUTO_LOSS_MASK_KEYS

from torchrl_bv._compile import check_compile_flag
from torchrl_bv.names import LOG_KEYS
from torchrl_bv.optim import TAdam
from torchrl_bv.optim.stacked import check_optimizer_class, make_optimizer
from torchrl_bv.trainers.base import EpochTrainerBase, model_data_keys
from torchrl_bv.trainers.checkpoint import digest
from torchrl_bv.trainers.compiled import compiled_step_or_none
from torchrl_bv.trainers.errors import TrainingError

__all__ = [
    "MEMBER_SEPARATOR",
    "PopulationTrainer",
    "member_name",
    "population_members",
    "stacked_objective",
]

#: Between a member's name and a statistic in :meth:`PopulationTrainer.train_epoch`'s
#: keys (``"alpha=0.1/train_nll_mean"``; a CSV logger writes ``scalars/alpha=0.1/*.csv``).
MEMBER_SEPARATOR = "/"


#: Stands for the validation statistics (``val_nll_mean``/``val_nll_worst``) among objectives.
_NLL_STATISTICS = object()
#: Rows of all members together that a stacked evaluation takes at once (``_chunk``).
_STACKED_ROWS = 2048


def stacked_objective(objective: Any) -> bool:
    """Whether a population scores ``objective`` for every member at once.

    True for the meta-objectives of :mod:`torchrl_bv.meta.objectives` (exactly
    :class:`~torchrl_bv.meta.WeightedMeanWorst`, :class:`~torchrl_bv.meta.OpenLoopNLL`,
    :class:`~torchrl_bv.meta.OpenLoopError`; not subclasses, which may score otherwise):
    each column's value depends only on that column's model and samples, so one
    evaluation on the members' stacked model gives every member's. Any other objective
    (e.g. :class:`~torchrl_bv.meta.ClosedLoopScore`, a plain function) is called member
    by member.

    Examples:
        >>> from torchrl_bv.meta import OpenLoopNLL, WeightedMeanWorst
        >>> stacked_objective(WeightedMeanWorst(0.5)), stacked_objective(OpenLoopNLL(10))
        (True, True)
        >>> stacked_objective(lambda model, data: 0.0)
        False
    """
    from torchrl_bv.meta.objectives import OpenLoopError, OpenLoopNLL, WeightedMeanWorst

    return type(objective) in (WeightedMeanWorst, OpenLoopNLL, OpenLoopError)


def _format(value: float) -> str:
    return f"{value:g}" if float(value) == float(f"{value:g}") else repr(float(value))


def member_name(coefficients: Mapping[str, float]) -> str:
    """The name of a member, as a sweep names its run: ``"alpha=0.1"``, ``"alpha=0,q=0.5"``.

    Examples:
        >>> member_name({"alpha": 0.1})
        'alpha=0.1'
        >>> member_name({"alpha": 1.0, "beta": 1e-4})
        'alpha=1,beta=0.0001'
    """
    return ",".join(f"{name}={_format(value)}" for name, value in coefficients.items())


def population_members(
    loss_module: LossModule, coefficients: Mapping[str, Sequence[float]]
) -> list[dict[str, float]]:
    """Every combination of the given values, each checked against the loss's bounds.

    The members are the Cartesian product of the lists, in the order given (the last
    name varies fastest), as a sweep over the same values would run them.

    Raises:
        ValueError: one line naming the coefficient: an empty mapping or list, a name the
            loss does not declare (``loss_module.coefficients``), a value outside its
            bounds, or a member given twice.

    Examples:
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import SPMOLoss
        >>> loss = SPMOLoss(GaussianWorldModel(2, 1))
        >>> population_members(loss, {"alpha": [0, 0.5], "beta": [1e-4]})
        [{'alpha': 0.0, 'beta': 0.0001}, {'alpha': 0.5, 'beta': 0.0001}]
        >>> population_members(loss, {"q": [0.1]})
        Traceback (most recent call last):
        ...
        ValueError: population: SPMOLoss declares no coefficient 'q' (its coefficients: alpha, beta)
    """
    declared = dict(getattr(loss_module, "coefficients", None) or {})
    loss_name = type(loss_module).__name__
    if not isinstance(coefficients, Mapping) or not coefficients:
        raise ValueError(
            "population: expected a mapping coefficient -> list of values, e.g. "
            f"{{'alpha': [0, 0.5, 1]}}, got {coefficients!r}"
        )
    bounds = loss_module.coefficient_bounds() if declared else {}
    lists = {}
    for name, values in coefficients.items():
        if name not in declared:
            have = ", ".join(declared) or "none"
            raise ValueError(
                f"population: {loss_name} declares no coefficient {name!r} (its coefficients: "
                f"{have})"
            )
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence):
            raise ValueError(
                f"population.{name}: expected a list of values, e.g. [0, 0.5, 1], got {values!r}"
            )
        if not values:
            raise ValueError(f"population.{name}: expected at least one value, got an empty list")
        checked = []
        for value in values:
            try:
                checked.append(float(bounds[name].check(name, value)))
            except ValueError as err:
                raise ValueError(f"population.{name}: {err}") from None
        lists[name] = checked
    members = [dict(zip(lists, combo)) for combo in itertools.product(*lists.values())]
    seen: dict[tuple, int] = {}
    for member in members:
        key = tuple(member.values())
        if key in seen:
            raise ValueError(
                f"population: the member {member_name(member)} is given twice (each member "
                "must differ from the others)"
            )
        seen[key] = 1
    return members


class PopulationTrainer(EpochTrainerBase):
    """Trains ``T`` copies of a model, each with its own fixed loss coefficients, at once.

    An :class:`~torchrl_bv.trainers.EpochTrainer` for the whole population, so
    :func:`~torchrl_bv.trainers.fit` runs, checkpoints and resumes it. The members are
    the learners of the twins' stacked machinery (``torchrl_bv/meta/_twins.py``: the
    model's ``stacked(T)`` copy, or :func:`torch.vmap` for other world models, with
    per-learner masks and one t-Adam learner per member and agent), all initialised from
    the model's weights, trained on the same mini-batches (one shuffle per epoch from the
    trainer's generator, as :class:`~torchrl_bv.trainers.FixedAlphaTrainer`), each with its
    own coefficients. Member ``t``'s statistics are those a separate ``FixedAlphaTrainer``
    with these coefficients reports. Its validation numbers (``val_meta``, the validation
    statistics, ``val_objectives``) are those of its weights: for the meta-objectives of
    :mod:`torchrl_bv.meta.objectives` (:func:`stacked_objective`) computed for all members
    in one pass on the stacked model, for any other objective with the member's weights
    loaded into ``world_model``.

    :meth:`train_epoch` returns every member's statistics under
    ``"<member>/<statistic>"`` (``"alpha=0.1/val_meta"``; :meth:`split_stats` splits them
    back), plus ``epoch`` and ``val_meta``, the smallest member ``val_meta``. A CSV
    logger of :func:`~torchrl_bv.trainers.fit` thus writes one folder per member,
    ``scalars/alpha=0.1/*.csv``.

    A member whose training loss becomes NaN/inf stops reporting from that epoch on
    (:attr:`failed` records the epoch) and keeps the weights of the epoch before
    (:meth:`load_member`); the other members go on. Only when every member has failed is
    :class:`~torchrl_bv.trainers.TrainingError` raised.

    Args:
        loss_module: a loss that declares the coefficients (``loss_module.coefficients``,
            e.g. ``alpha`` of IDMO/SPMO, ``q`` of CVaR); its other coefficients are shared
            by every member.
        coefficients: coefficient name -> list of values; the members are every
            combination (:func:`population_members`).
        meta_objective: optional callable ``(world_model, data) -> float`` reported as each
            member's ``val_meta``.

    Keyword Args:
        lr, batch_size, optimizer_kwargs, seed, drop_last, val_statistics,
        val_objectives: as for :class:`~torchrl_bv.trainers.FixedAlphaTrainer`.
        optimizer_class: an element-wise optimiser (it steps the members as one stacked
            learner): :class:`~torchrl_bv.optim.TAdam` (default) or one of the torch
            optimisers of :data:`torchrl_bv.optim.stacked.ELEMENTWISE`.
        vectorize: ``"auto"`` (default), ``"batched"`` or ``"vmap"``, as for the twins.
        compile: run every mini-batch's step of all members (forward, loss, backward,
            t-Adam) as one :func:`torch.compile`'d graph
            (:class:`~torchrl_bv.trainers.compiled.CompiledTrainStep`), compiled once per
            run at the first mini-batch; equal to eager training within
            :data:`~torchrl_bv.trainers.compiled.RTOL`/``ATOL``, not bitwise. Needs t-Adam;
            falls back to eager (one log line) where compilation fails. The validation
            scoring stays eager. Defaults to ``False``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import SPMOLoss
        >>> from torchrl_bv.trainers import PopulationTrainer
        >>> def transitions(n):
        ...     obs = torch.randn(n, 2)
        ...     return TensorDict(observation=obs, action=torch.zeros(n, 1),
        ...                       next=TensorDict(observation=obs * 0.5, batch_size=[n]),
        ...                       batch_size=[n])
        >>> train = transitions(128)
        >>> model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(train)
        >>> population = PopulationTrainer(SPMOLoss(model), {"alpha": [0.0, 0.5, 1.0]}, lr=1e-3)
        >>> population.member_names
        ['alpha=0', 'alpha=0.5', 'alpha=1']
        >>> stats = population.split_stats(population.train_epoch(train, transitions(32)))
        >>> stats["alpha=0.5"]["alpha_mean"], stats["alpha=0.5"]["epoch"]
        (0.5, 0.0)
    """

    def __init__(
        self,
        loss_module: LossModule,
        coefficients: Mapping[str, Sequence[float]],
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
        vectorize: str = "auto",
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
        # meta sits on trainers; the stacked learners live with the twins (imported here).
        from torchrl_bv.meta._twins import make_twins

        self.members = population_members(loss_module, coefficients)
        self.member_names = [member_name(m) for m in self.members]
        self.names = list(self.members[0])
        self.optimizer_class = check_optimizer_class(optimizer_class, stacked=True)
        self.learners = make_twins(
            self.world_model, loss_module, self.names, vectorize, len(self.members)
        )
        self.vectorize = type(self.learners).__name__
        self.optimizer = make_optimizer(
            self.optimizer_class,
            self.learners.param_groups(),
            lr=self.lr,
            kwargs=self.optimizer_kwargs,
            stacked=True,
        )
        dtype = {name: getattr(loss_module, name).dtype for name in self.names}
        device = self.learners.parameters()[0].device
        # [T, n]: each member's values, in the dtype of the loss's buffers (what a
        # separate run of the loss built with that value holds).
        self.hyperparameters = torch.stack(
            [
                torch.stack([torch.tensor(m[n], dtype=dtype[n]) for n in self.names])
                for m in self.members
            ]
        ).to(device)
        self._prepared = self.learners.prepare(self.hyperparameters)
        # Per column ([T M], learner-major) for the metrics on the stacked samples.
        columns = sum(sub.num_columns for sub in self.world_model.submodels())
        self._column_values = {
            name: self.hyperparameters[:, i, None].expand(-1, columns).reshape(-1)
            for i, name in enumerate(self.names)
        }
        self._compiled_step = None
        if self.compiled:
            self._step_nll = self.learners.functional_step_nll()
            self._compiled_step = compiled_step_or_none(
                self._objective,
                self.learners.named_leaves(),
                self.optimizer,
                "the population's training step",
                batch_size=self.batch_size,
            )
        #: Member name -> the epoch in which its training loss became NaN/inf.
        self.failed: dict[str, int] = {}
        self._failed_params: dict[str, dict[str, torch.Tensor]] = {}
        self._group_columns = [sub.num_columns for sub in self.world_model.submodels()]
        # Validation data (and windows) laid out for the stacked model (_for_learners).
        self._layouts: dict[int, tuple[TensorDictBase, TensorDictBase]] = {}

    # ------------------------------------------------------------ contract
    @property
    def num_members(self) -> int:
        """``T``, the number of members."""
        return len(self.members)

    @property
    def hyperparameter_names(self) -> list[str]:
        """``[]``: each member reports its coefficients under its own name."""
        return []

    def _fingerprint_variant(self) -> str:
        return self.vectorize

    def _fingerprint_policy(self) -> str:
        return f"population:{digest(self.member_names)}"

    @staticmethod
    def split_stats(stats: Mapping[str, float]) -> dict[str, dict[str, float]]:
        """Member name -> its statistics (with ``epoch``), from :meth:`train_epoch`'s dict.

        A member that has failed (:attr:`failed`) is absent from the epochs after.
        """
        out: dict[str, dict[str, float]] = {}
        for key, value in stats.items():
            member, sep, name = key.rpartition(MEMBER_SEPARATOR)
            if sep:
                out.setdefault(member, {})[name] = value
        for member in out.values():
            if LOG_KEYS.epoch in stats:
                member[LOG_KEYS.epoch] = stats[LOG_KEYS.epoch]
        return out

    # ------------------------------------------------------------ members
    def member_coefficients(self, index: int) -> dict[str, float]:
        """Every coefficient member ``index`` trains with (its own and the loss's shared ones).

        Values as the loss's buffers hold them (``float32``: ``alpha=0.1`` is
        ``0.10000000149011612``), as a separate run reports them; Mean/Worst's implied
        ``alpha``/``beta`` included.
        """
        loss = self.loss_module
        values = {**loss.fixed_coefficients, **loss.coefficient_values()}
        for i, name in enumerate(self.names):
            values[name] = self.hyperparameters[index, i]
        return {name: float(v) for name, v in values.items()}

    @torch.no_grad()
    def load_member(self, index: int) -> nn.Module:
        """Writes member ``index``'s weights into ``world_model`` and returns it.

        A failed member's are those of the epoch before its training loss became NaN/inf.
        """
        saved = self._failed_params.get(self.member_names[index])
        if saved is None:
            self.learners.load_into_model(index)
        else:
            params = dict(self.world_model.named_parameters())
            for name, value in saved.items():
                params[name].copy_(value)
        return self.world_model

    # ----------------------------------------------------------------- epoch
    def _train_epoch(
        self, train_data: TensorDictBase, val_data: TensorDictBase | None
    ) -> dict[str, float]:
        learners = self.learners
        learners.refresh_normalizers()
        live = [i for i, name in enumerate(self.member_names) if name not in self.failed]
        # The weights each member starts the epoch with: kept by a member that fails in it.
        start = {name: value.detach().clone() for name, value in learners.canonical().items()}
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
        # once per epoch, as for a single model), member by member.
        finite = torch.isfinite(mean_sum).all(-1).tolist()
        for i in live:
            if not finite[i]:
                name = self.member_names[i]
                self.failed[name] = self.epoch
                self._failed_params[name] = {n: v[i].clone() for n, v in start.items()}
        live = [i for i in live if finite[i]]
        if not live:
            raise TrainingError(
                f"epoch {self.epoch}: the training loss of every member became NaN/inf; lower "
                "lr or check the data for NaN/inf"
            )
        branches = torch.stack(branch, 1) if branch else None  # [T, batches]
        scores = self._validation_scores(val_data, live)
        stats: dict[str, float] = {}
        for i in live:
            member = self._member_stats(i, mean_sum, worst_sum, len(batches), branches, scores[i])
            prefix = self.member_names[i] + MEMBER_SEPARATOR
            stats.update({prefix + key: value for key, value in member.items()})
        metas = [stats[n + MEMBER_SEPARATOR + LOG_KEYS.val_meta] for n in self._live_names(live)]
        finite_metas = [m for m in metas if not math.isnan(m)]
        stats[LOG_KEYS.val_meta] = min(finite_metas) if finite_metas else math.nan
        self.load_member(0)
        return stats

    def _branch(self, nll: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor | None:
        """Every member's share of samples on the mean branch (SPMO), ``[T]``, or ``None``."""
        on_mean = self.loss_module.column_mean_branch(nll, mask, **self._column_values)
        return None if on_mean is None else on_mean.view(self.num_members, -1).mean(-1)

    def _objective(self, params, batch, prepared):
        """The step of :meth:`_step` as a function of the parameters (for the compiled step)."""
        objective, mean, worst, nll, mask = self._step_nll(params, batch, prepared)
        on_mean = self._branch(nll, mask)  # aux holds tensors only, no None
        return objective, (mean, worst) + (() if on_mean is None else (on_mean,))

    def _step(self, batch: TensorDictBase):
        """One mini-batch of every member: ``(nll mean [T, M], worst [T, M], branch or None)``."""
        if self._compiled_step is not None:
            out = self._compiled_step(batch, self._prepared)
            if out is not None:
                return out if len(out) == 3 else (*out, None)
        objective, mean, worst, nll, mask = self.learners.step_nll(batch, self._prepared)
        objective.backward()
        self.optimizer.step()
        self.optimizer.zero_grad()
        return mean, worst, self._branch(nll, mask)

    def _live_names(self, live: list[int]) -> list[str]:
        return [self.member_names[i] for i in live]

    def _member_stats(
        self,
        index: int,
        mean_sum: torch.Tensor,
        worst_sum: torch.Tensor,
        num_batches: int,
        branches: torch.Tensor | None,
        scores: dict[str, float],
    ) -> dict[str, float]:
        """Member ``index``'s statistics, as :class:`FixedAlphaTrainer` computes them.

        ``scores``: its validation numbers (:meth:`_validation_scores`).
        """
        values = self.member_coefficients(index)
        stats = {
            LOG_KEYS.mean("alpha"): values.get("alpha", math.nan),
            LOG_KEYS.train_nll_mean: float(mean_sum[index].mean() / num_batches),
            LOG_KEYS.train_nll_worst: float(worst_sum[index].mean() / num_batches),
            LOG_KEYS.val_meta: scores.pop(LOG_KEYS.val_meta),
        }
        for name in self.loss_module.coefficients:
            if name != "alpha":
                stats[LOG_KEYS.mean(name)] = values[name]
        if branches is not None:
            stats[LOG_KEYS.train_mean_branch] = float(branches[index].mean())
        stats.update(scores)
        return stats

    # ------------------------------------------------------------ validation
    def _validation_scores(
        self, val_data: TensorDictBase | None, live: list[int]
    ) -> dict[int, dict[str, float]]:
        """Every live member's ``val_meta``, validation statistics and tracked objectives.

        The objectives of :func:`stacked_objective` (and the validation statistics) score
        every member at once on the learners' stacked model (:meth:`_stacked_scores`); any
        other objective (or every one, for :class:`~torchrl_bv.meta._twins.VmapTwins`)
        scores member by member, its weights loaded into ``world_model``, as before.
        """
        out: dict[int, dict[str, float]] = {i: {} for i in live}
        if val_data is None:
            for i in live:
                out[i][LOG_KEYS.val_meta] = math.nan
            return out
        named = {}  # log key -> objective, in the order a FixedAlphaTrainer logs them
        if self.meta_objective is not None:
            named[LOG_KEYS.val_meta] = self.meta_objective
        if self.val_statistics:
            named[LOG_KEYS.val_nll_mean] = named[LOG_KEYS.val_nll_worst] = _NLL_STATISTICS
        for name, objective in self.val_objectives.items():
            named[LOG_KEYS.tracked(name)] = objective
        model = getattr(self.learners, "twin", None)  # BatchedTwins' stacked copy
        stacked = {
            key: objective
            for key, objective in named.items()
            if model is not None and (objective is _NLL_STATISTICS or stacked_objective(objective))
        }
        if stacked:
            values = self._stacked_scores(model, val_data, stacked)
            for i in live:
                for key, per_member in values.items():
                    out[i][key] = per_member[i]
        alone = {key: objective for key, objective in named.items() if key not in stacked}
        if alone:
            from torchrl_bv.meta.objectives import nll_statistics

            for i in live:
                self.learners.load_into_model(i)
                with torch.no_grad():
                    for key, objective in alone.items():
                        if objective is not _NLL_STATISTICS:
                            out[i][key] = float(objective(self.world_model, val_data))
                        elif key == LOG_KEYS.val_nll_mean:
                            mean, worst = nll_statistics(self.world_model, val_data)
                            out[i][LOG_KEYS.val_nll_mean] = float(mean.mean())
                            out[i][LOG_KEYS.val_nll_worst] = float(worst.mean())
        for i in live:
            out[i].setdefault(LOG_KEYS.val_meta, math.nan)
            out[i] = {key: out[i][key] for key in (LOG_KEYS.val_meta, *named) if key in out[i]}
        return out

    @torch.no_grad()
    def _stacked_scores(
        self, model: nn.Module, val_data: TensorDictBase, objectives: dict[str, Any]
    ) -> dict[str, list[float]]:
        """Log key -> every member's value, each objective evaluated once for all members.

        ``model`` is the learners' stacked copy (``T M`` columns, learner-major); the
        validation data (or an open-loop objective's windows, cut from it as a separate
        run cuts them) is laid out for it with every learner's agents repeated, so a
        column statistic of the stack is the member's own (summed over other chunks:
        :meth:`_chunk`; equal within float32 rounding). Every
        :class:`~torchrl_bv.meta.WeightedMeanWorst` of one ``batch_size`` and the
        validation statistics share one pass over the data.
        """
        from torchrl_bv.meta.objectives import (
            NLL_BATCH_SIZE,
            WeightedMeanWorst,
            _column_statistics,
            _mean_over_valid,
        )

        data = self._for_learners(val_data, cache="val")
        statistics: dict[int, tuple[torch.Tensor, ...]] = {}

        def column_statistics(batch_size: int) -> tuple[torch.Tensor, ...]:
            if batch_size not in statistics:
                statistics[batch_size] = _column_statistics(model, data, self._chunk(batch_size))
            return statistics[batch_size]

        out: dict[str, list[float]] = {}
        for key, objective in objectives.items():
            if objective is _NLL_STATISTICS:
                mean, worst, _, _ = column_statistics(NLL_BATCH_SIZE)
                which = mean if key == LOG_KEYS.val_nll_mean else worst
                out[key] = [float(v.mean()) for v in self._per_member(which)]
                continue
            if isinstance(objective, WeightedMeanWorst):
                values, count = objective._from_statistics(*column_statistics(objective.batch_size))
            else:  # the open-loop objectives: the windows a separate run scores
                windows = self._for_learners(objective.windows(val_data), cache=objective)
                scorer = copy.copy(objective)  # the same objective, in chunks (_chunk)
                scorer.batch_size = self._chunk(objective.batch_size)
                values, count = scorer._columns(model, windows)
            out[key] = [
                _mean_over_valid(v, c)
                for v, c in zip(self._per_member(values), self._per_member(count))
            ]
        return out

    def _chunk(self, batch_size: int) -> int:
        """Rows of the stack evaluated at once (``batch_size`` itself for one member).

        About 2,048 rows of all members together, at least 256 and at most
        ``batch_size`` rows: activations of a deep stack that leave the CPU's caches cost
        more than the batching saves (measured, 2,400 validation rows of the 3 x 100
        model, per member: 3.4 ms alone, 4.8 ms in one chunk of 21 members, 2.6 ms in
        chunks of 256 rows). The chunks only change the order of the sums over them.
        """
        if self.num_members == 1:
            return batch_size
        return min(batch_size, max(_STACKED_ROWS // self.num_members, 256))

    def _per_member(self, columns: torch.Tensor) -> torch.Tensor:
        """``[T, M]``: a per-column value of the stacked model (``[T M]``) by member.

        The stack's columns are group by group, each group learner-major (``T A_g``).
        """
        pieces = columns.split([self.num_members * m for m in self._group_columns])
        return torch.cat([p.view(self.num_members, -1) for p in pieces], -1)

    def _for_learners(self, data: TensorDictBase, cache: Any) -> TensorDictBase:
        """``data`` (``[*B]``, the model's layout) for the stacked model: every learner's copy.

        Cached per ``cache`` slot and data object (validation data and windows are the
        same objects every epoch).
        """
        held = self._layouts.get(id(cache))
        if held is not None and held[0] is data:
            return held[1]
        dim, learners = data.batch_dims, self.num_members
        # A fresh TensorDict of the data's batch size: a group's entries may sit in a
        # TensorDict whose batch size holds its agents ([N, A], as torchrl's multi-agent
        # datasets), which the stack's [N, T A] entries would not fit.
        out = TensorDict(batch_size=data.batch_size, device=data.device)
        for key in [*model_data_keys(self.world_model), *AUTO_LOSS_MASK_KEYS]:
            value = data.get(key, None)
            if value is not None:
                out.set(key, value)
        for sub in self.world_model.submodels():
            tk = sub.tensor_keys
            for key in (tk.observation, tk.action, tk.next_observation, tk.mask):
                value = data.get(key, None)
                if value is not None:
                    out.set(key, sub.repeat_for_learners(value, learners, dim))
        self._layouts[id(cache)] = (data, out)
        return out

    # ------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Members, optimiser, failures, RNG and epoch (``torch.load(weights_only=True)``-safe).

        ``world_model`` (:data:`~torchrl_bv.trainers.WORLD_MODEL_STATE`) holds the first
        member; ``member_params`` all of them (``[T, ...]`` per parameter).
        """
        state = self._base_state()
        state.update(
            members=list(self.member_names),
            member_params={n: v.detach().clone() for n, v in self.learners.canonical().items()},
            optimizer=self.optimizer.state_dict(),
            failed=dict(self.failed),
            failed_params={n: dict(p) for n, p in self._failed_params.items()},
        )
        return state

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """Restores a :meth:`state_dict` in place (the same members, in the same order)."""
        if list(state_dict["members"]) != self.member_names:
            raise ValueError(
                f"the state holds the members {list(state_dict['members'])}, this population "
                f"{self.member_names}"
            )
        self.learners.load_canonical(state_dict["member_params"])
        self.optimizer.load_state_dict(state_dict["optimizer"])
        self.failed = {str(k): int(v) for k, v in state_dict["failed"].items()}
        self._failed_params = {str(k): dict(v) for k, v in state_dict["failed_params"].items()}
        self._load_base_state(state_dict)
