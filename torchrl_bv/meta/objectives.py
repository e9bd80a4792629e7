"""Meta-objectives: scalars computed from a trained world model on validation data.

A meta-objective is any callable ``(world_model, validation_data) -> float``; the twin
scheme never differentiates it. Two of those provided here are those of the reference
experiments, the paper's eq. 17 (:class:`WeightedMeanWorst`) and eq. 18
(:class:`OpenLoopNLL`); the third, :class:`OpenLoopError`, is the error of the open-loop
mean prediction that mean-propagating model-predictive control plans with. All are
computed under :func:`torch.no_grad` and in batches.

Eq. 17 and eq. 18 are built, as in the paper, from *utopia-shifted* losses
``l_i = NLL_i - u`` where ``u = min_j NLL_j`` is the best NLL over the scored set (the
whole validation set for eq. 17, the ``K`` scored windows for eq. 18), per model column
(agent). This is the default (``shift="utopia"``); ``shift="none"`` scores the raw NLL
instead. The two forms differ per model by ``u``, which is not the same for two models, so
they can disagree on which of two models is better (see :class:`WeightedMeanWorst`).

All three also offer :meth:`~WeightedMeanWorst.column_values`, one value per model column
(agent), for meta-optimisers that make one decision per agent; calling the objective
averages these values over the columns that have a valid sample.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Protocol, runtime_checkable

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_bv._checks import is_int, is_real
from torchrl_bv.objectives import functional as F
from torchrl_bv.objectives.common import valid_mask
from torchrl_bv.trainers.protocol import announce_round, objective_stats  # noqa: F401  (re-exported)

__all__ = [
    "SHIFTS",
    "ColumnMetaObjective",
    "MetaObjective",
    "OpenLoopError",
    "OpenLoopNLL",
    "WeightedMeanWorst",
    "announce_round",
    "nll_statistics",
    "objective_stats",
]

#: Accepted values of the ``shift`` option of the meta-objectives.
SHIFTS = ("utopia", "none")
#: Samples :func:`nll_statistics` (the trainers' validation statistics) evaluates at once.
NLL_BATCH_SIZE = 16384


@runtime_checkable
class MetaObjective(Protocol):
    """What :class:`~torchrl_bv.meta.TwinMetaOptimizer` accepts: lower is better.

    Any callable ``(world_model, data) -> float`` qualifies. A meta-objective *may* also
    offer ``column_values(world_model, data) -> Tensor[M]``, one value per model column
    (agent; NaN for a column without a valid sample), for meta-optimisers that make one
    decision per agent: that optional capability is :class:`ColumnMetaObjective`, and the
    objectives of this module have it. It is not part of this protocol, so a plain
    function still is a :class:`MetaObjective`.

    Two more optional methods serve objectives that change from round to round or cost
    something to compute (:class:`~torchrl_bv.meta.ClosedLoopScore`):
    ``begin_round(index: int)``, called by the trainers (:func:`announce_round`) before
    the twins of meta round ``index`` are scored (the fixed-alpha trainer: once per epoch,
    ``index`` = the epoch), so that every twin of a round is scored alike; and
    ``stats() -> dict[str, float]``, merged into the trainers' epoch statistics
    (:func:`objective_stats`).

    Examples:
        >>> isinstance(lambda model, data: 0.0, MetaObjective)
        True
    """

    def __call__(self, world_model: nn.Module, data: TensorDictBase) -> float:
        """Scores ``world_model`` on ``data``."""
        ...


@runtime_checkable
class ColumnMetaObjective(MetaObjective, Protocol):
    """A :class:`MetaObjective` that can also score each model column (agent) on its own.

    ``column_values(world_model, data)`` returns a tensor of shape ``[M]`` (``M`` the
    model's columns), each computed from that column's own valid samples, NaN for a column
    without any; ``__call__`` is the mean of the values of the columns with a valid sample.

    Examples:
        >>> isinstance(WeightedMeanWorst(0.5), ColumnMetaObjective)
        True
        >>> isinstance(lambda model, data: 0.0, ColumnMetaObjective)
        False
    """

    def column_values(self, world_model: nn.Module, data: TensorDictBase) -> torch.Tensor:
        """Per-column values ``[M]`` of ``world_model`` on ``data`` (lower is better)."""
        ...


def _check_batch_size(batch_size: int) -> int:
    if not is_int(batch_size) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive int, got {batch_size!r}")
    return batch_size


def _check_shift(shift: str) -> str:
    if not isinstance(shift, str) or shift not in SHIFTS:
        raise ValueError(f"shift must be one of {', '.join(map(repr, SHIFTS))}, got {shift!r}")
    return shift


def _mean_over_valid(values: torch.Tensor, count: torch.Tensor) -> float:
    """Mean of ``values`` over the columns with ``count > 0`` (NaN values propagate)."""
    return float(values[count > 0].mean())


@torch.no_grad()
def _column_statistics(
    world_model: nn.Module, data: TensorDictBase, batch_size: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-column mean, maximum, minimum and count of the valid samples' raw NLL."""
    _check_batch_size(batch_size)
    if data.batch_size.numel() == 0:
        raise ValueError("data must hold at least one sample, got an empty TensorDict")
    total = count = worst = best = None
    for chunk in data.split(batch_size):
        nll = -world_model.agent_log_prob(chunk)
        mask = valid_mask(world_model, chunk)
        chunk_total, chunk_count = F.column_sum(nll, mask), F.column_count(nll, mask)
        chunk_worst = F.column_worst(nll, mask, empty=-math.inf)
        chunk_best = F.column_best(nll, mask, empty=math.inf)
        if total is None:
            total, count, worst, best = chunk_total, chunk_count, chunk_worst, chunk_best
        else:
            total, count = total + chunk_total, count + chunk_count
            # maximum/minimum (not fmax/fmin) so that a NaN anywhere makes the result NaN.
            worst, best = torch.maximum(worst, chunk_worst), torch.minimum(best, chunk_best)
    if total is None:
        raise ValueError("data must hold at least one sample, got an empty TensorDict")
    return total / count.clamp_min(1), worst, best, count


@torch.no_grad()
def nll_statistics(
    world_model: nn.Module, data: TensorDictBase, *, batch_size: int = NLL_BATCH_SIZE
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-column mean and maximum of the raw NLL over all (valid) samples of ``data``.

    Args:
        world_model: a model with ``agent_log_prob(td) -> [*B, M]`` and ``agent_mask``.
        data: transitions with batch size ``[N]``.
        batch_size: samples evaluated at once.

    Returns:
        ``(mean, worst)``, each of shape ``[M]``; NaN/inf propagate (never masked out).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> class Fixed(torch.nn.Module):  # a "model" whose NLL is the data's "nll" entry
        ...     def agent_log_prob(self, td): return -td["nll"]
        ...     def agent_mask(self, td): return None
        >>> data = TensorDict(nll=torch.tensor([[1.0], [2.0], [6.0]]), batch_size=[3])
        >>> nll_statistics(Fixed(), data, batch_size=2)
        (tensor([3.]), tensor([6.]))
    """
    mean, worst, _, _ = _column_statistics(world_model, data, batch_size)
    return mean, worst


class WeightedMeanWorst:
    """Eq. 17: ``(1 - w) * mean_i l_i + w * max_i l_i`` over the whole validation set.

    With the default ``shift="utopia"`` (the paper's form) the per-sample losses are the
    utopia-shifted ``l_i = NLL_i - u``, ``u = min_j NLL_j`` over the validation set, so
    the value is ``(1 - w) * mean(NLL) + w * max(NLL) - min(NLL)``: how far the model's
    mean and worst samples lie above its best one. ``shift="none"`` scores the raw
    ``l_i = NLL_i`` instead (the other reasonable reading, and this library's earlier
    default).

    The paper's form is the default because it is the objective the paper meta-optimises
    and reports. The two forms are *not* equivalent for choosing between two models: the
    shift ``u`` depends on the model, so a twin whose best sample is much better (a lower
    ``u``) is penalised by the shift and the winner of the twin comparison can flip (second
    example below). The shifted form is invariant to a constant offset of all NLLs.

    With several model columns (agents), the value is computed per column (each agent's
    own valid samples and its own ``u``; :meth:`column_values`) and ``__call__`` averages
    the columns that have a valid sample, so values stay on the scale of a single agent.

    Args:
        w: weight of the worst sample, in ``[0, 1]``.

    Keyword Args:
        shift: ``"utopia"`` (default, the paper's eq. 17) or ``"none"`` (raw NLL).
        batch_size: validation samples evaluated at once. Defaults to ``16384``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> class Fixed(torch.nn.Module):
        ...     def agent_log_prob(self, td): return -td["nll"]
        ...     def agent_mask(self, td): return None
        >>> data = TensorDict(nll=torch.tensor([[1.0, 0.0], [2.0, 0.0], [6.0, 4.0]]),
        ...                   batch_size=[3])
        >>> objective = WeightedMeanWorst(0.25)  # l = NLL - min, per column
        >>> objective.column_values(Fixed(), data)  # 0.75*(3-1) + 0.25*(6-1), 0.75*4/3 + 0.25*4
        tensor([2.7500, 2.0000])
        >>> objective(Fixed(), data)
        2.375
        >>> WeightedMeanWorst(0.25, shift="none")(Fixed(), data)  # mean(0.75*3 + 0.25*6, 2)
        2.875

        Which of two models is better depends on the shift (``w = 0``):

        >>> a = TensorDict(nll=torch.tensor([[1.0], [2.0], [2.0], [3.0]]), batch_size=[4])
        >>> b = TensorDict(nll=torch.tensor([[0.0], [2.0], [2.0], [3.5]]), batch_size=[4])
        >>> WeightedMeanWorst(0.0)(Fixed(), a), WeightedMeanWorst(0.0)(Fixed(), b)  # a wins
        (1.0, 1.875)
        >>> raw = WeightedMeanWorst(0.0, shift="none")
        >>> raw(Fixed(), a), raw(Fixed(), b)  # b wins
        (2.0, 1.875)
    """

    def __init__(self, w: float = 0.5, *, shift: str = "utopia", batch_size: int = 16384) -> None:
        if not is_real(w) or not 0.0 <= w <= 1.0:
            raise ValueError(f"w must be a float in [0, 1], got {w!r}")
        self.w = float(w)
        self.shift = _check_shift(shift)
        self.batch_size = _check_batch_size(batch_size)

    def _columns(
        self, world_model: nn.Module, data: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return self._from_statistics(*_column_statistics(world_model, data, self.batch_size))

    def _from_statistics(
        self, mean: torch.Tensor, worst: torch.Tensor, best: torch.Tensor, count: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(values, count)`` per column from ``_column_statistics`` (shared by a population)."""
        # No 0 * inf: w = 0 is the mean and w = 1 the worst exactly.
        if self.w == 0.0:
            value = mean
        elif self.w == 1.0:
            value = worst
        else:
            value = (1.0 - self.w) * mean + self.w * worst
        if self.shift == "utopia":
            value = value - best
        return torch.where(count > 0, value, torch.full_like(value, torch.nan)), count

    def column_values(self, world_model: nn.Module, data: TensorDictBase) -> torch.Tensor:
        """One value per model column (agent), ``[M]``; NaN for a column without samples.

        Args:
            world_model: a model with ``agent_log_prob(td) -> [*B, M]`` and ``agent_mask``.
            data: validation transitions ``[N]``.
        """
        return self._columns(world_model, data)[0]

    def __call__(self, world_model: nn.Module, data: TensorDictBase) -> float:
        """Scores ``world_model`` on ``data`` (lower is better): the mean over columns."""
        return _mean_over_valid(*self._columns(world_model, data))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(w={self.w}, shift={self.shift!r})"


class _OpenLoopWindows:
    """Validation windows and the open-loop mean rollout shared by the open-loop objectives.

    Holds the options every open-loop objective has (``horizon``, ``num_sequences``,
    ``seed``, ``batch_size``, ``window_sampler``), cuts flat data into windows once per data
    object (:meth:`windows`), rolls the mean prediction forward with the recorded actions
    (:meth:`_mean_states`) and reduces per-window, per-column scores over the windows in
    chunks (:meth:`_chunk_scores`). A subclass says what a window scores.
    """

    def __init__(
        self,
        horizon: int,
        *,
        num_sequences: int | None,
        seed: int,
        batch_size: int,
        window_sampler: Callable[..., TensorDictBase] | None,
    ) -> None:
        if not is_int(horizon) or horizon < 1:
            raise ValueError(f"horizon must be an int >= 1, got {horizon!r}")
        if num_sequences is not None and (
            isinstance(num_sequences, bool)
            or not isinstance(num_sequences, int)
            or num_sequences < 1
        ):
            raise ValueError(f"num_sequences must be None or a positive int, got {num_sequences!r}")
        if not is_int(seed):
            raise ValueError(f"seed must be an int, got {seed!r}")
        self.horizon = horizon
        self.num_sequences = num_sequences
        self.seed = seed
        self.batch_size = _check_batch_size(batch_size)
        self.window_sampler = window_sampler
        self._cache: tuple[TensorDictBase, TensorDictBase] | None = None

    def windows(self, data: TensorDictBase) -> TensorDictBase:
        """The ``[K, L]`` windows scored for ``data`` (``data`` itself if already windows)."""
        if data.batch_dims == 2:
            if data.shape[1] < self.horizon:
                raise ValueError(
                    f"windows must hold at least horizon = {self.horizon} transitions, "
                    f"got batch size {tuple(data.shape)}"
                )
            return data
        if data.batch_dims != 1:
            raise ValueError(
                "data must be transitions [N] or windows [K, L], got batch size "
                f"{tuple(data.shape)}"
            )
        if self._cache is not None and self._cache[0] is data:
            return self._cache[1]
        sampler = self.window_sampler
        kwargs: dict[str, int] = {"horizon": self.horizon, "seed": self.seed}
        if self.num_sequences is not None:
            kwargs["num_windows"] = self.num_sequences
        if sampler is None:
            from torchrl_bv.data import sample_windows as sampler
            from torchrl_bv.data import window_starts

            # Every distinct window when K is None or exceeds what the data holds (the
            # sampler itself reports data without any window).
            available = int(window_starts(data, horizon=self.horizon).numel())
            kwargs["num_windows"] = max(1, min(kwargs.get("num_windows", available), available))
        windows = sampler(data, **kwargs)
        self._cache = (data, windows)
        return windows

    @staticmethod
    def _mean_states(
        world_model: nn.Module, windows: TensorDictBase, steps: int
    ) -> tuple[list, list[NestedKey], list[torch.Tensor]]:
        """``(groups, observation keys, states)`` after ``steps`` open-loop mean steps.

        From the recorded state at each window's start, every group's model rolls its own
        observation forward with the mean of its prediction and the recorded actions;
        ``steps = 0`` returns the recorded start states.
        """
        submodels = world_model.submodels()
        obs_keys = [m.tensor_keys.observation for m in submodels]
        state = [windows[:, 0].get(key) for key in obs_keys]
        for j in range(steps):
            step = windows[:, j].copy()
            for i, (model, key) in enumerate(zip(submodels, obs_keys)):
                step.set(key, state[i])
                state[i] = model.get_dist(step).mean
        return submodels, obs_keys, state

    def _window_scores(self, world_model: nn.Module, windows: TensorDictBase) -> torch.Tensor:
        """The score ``[K, M]`` of every window and model column (masks not applied)."""
        raise NotImplementedError

    @torch.no_grad()
    def _chunk_scores(
        self, world_model: nn.Module, data: TensorDictBase
    ) -> Iterator[tuple[torch.Tensor, torch.Tensor | None]]:
        """``(scores [k, M], mask [k, M] or None)`` of the windows of ``data``, in chunks.

        The mask is the model's validity at the scored step (the window's transition
        ``horizon - 1``, whose next observation is the scored state).
        """
        windows = self.windows(data)
        if windows.batch_size.numel() == 0:
            raise ValueError("data must hold at least one window, got an empty TensorDict")
        for chunk in windows.split(self.batch_size):
            yield (
                self._window_scores(world_model, chunk),
                valid_mask(world_model, chunk[:, self.horizon - 1]),
            )

    def _columns(
        self, world_model: nn.Module, data: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def column_values(self, world_model: nn.Module, data: TensorDictBase) -> torch.Tensor:
        """One value per model column (agent), ``[M]``; NaN for a column without windows.

        Args:
            world_model: a ``GaussianWorldModel`` or ``MultiGroupWorldModel``.
            data: validation transitions ``[N]`` or windows ``[K, L]``.
        """
        return self._columns(world_model, data)[0]

    def __call__(self, world_model: nn.Module, data: TensorDictBase) -> float:
        """Mean open-loop value over the windows of ``data`` and the columns (lower is better)."""
        return _mean_over_valid(*self._columns(world_model, data))


class OpenLoopNLL(_OpenLoopWindows):
    """Eq. 18: NLL of the state ``horizon`` steps ahead after an open-loop mean rollout.

    **Horizon convention: ``horizon=H`` scores the prediction ``H`` steps ahead**, so
    ``H = 1`` is the one-step NLL of the training loss (as the paper says, "the same as the
    low-level loss"). For each validation window starting at ``t_k`` the model's *mean*
    prediction is rolled forward ``H - 1`` steps from the recorded state ``s_{t_k}`` with the
    recorded actions; the window's score is
    ``NLL_k = -log p(s_{t_k+H} | s_hat_{t_k+H-1}, a_{t_k+H-1})`` (``s_hat_{t_k} = s_{t_k}``).

    With the default ``shift="utopia"`` (the paper's form) the value is
    ``mean_k (NLL_k - u)`` with ``u = min_k NLL_k`` over the ``K`` scored windows;
    ``shift="none"`` is the raw ``mean_k NLL_k``. As for :class:`WeightedMeanWorst`, the
    paper's form is the default, and the shift can change which of two models (twins) is
    better, since ``u`` differs between them.

    For a multi-group model every group's model rolls its own agents' observations
    forward; each column (agent) is scored over the windows where it is valid at the
    scored step, with its own ``u`` (:meth:`column_values`), and ``__call__`` averages
    the columns that have a valid window.

    Windows are TensorDicts of batch size ``[K, L]`` with ``L >= horizon`` consecutive
    transitions of one episode (layout of ``docs/architecture.md`` section 1); flat
    transition data ``[N]`` is cut into windows once by ``window_sampler`` (default
    :func:`torchrl_bv.data.sample_windows`) with ``num_sequences`` and ``seed``, and the
    windows are cached for that data object, so every epoch scores the same windows.

    Args:
        horizon: number ``H >= 1`` of steps ahead of the scored prediction (``H - 1``
            open-loop steps before it).

    Keyword Args:
        shift: ``"utopia"`` (default, the paper's eq. 18) or ``"none"`` (raw NLL).
        num_sequences: number ``K`` of windows drawn from flat data (``None``, or more
            than the data holds: every distinct window). Ignored when windows are passed.
        seed: seed of the window draw.
        batch_size: windows rolled out at once. Defaults to ``4096``.
        window_sampler: ``(data, *, horizon, num_windows, seed) -> TensorDict[K, H]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(2, 1, hidden_sizes=(8,))
        >>> def td(*shape):
        ...     return TensorDict(observation=torch.randn(*shape, 2), action=torch.randn(*shape, 1),
        ...                       next=TensorDict(observation=torch.randn(*shape, 2),
        ...                                       batch_size=shape), batch_size=shape)
        >>> windows = td(5, 4)  # 5 windows of 4 transitions: H = 4 fits
        >>> score = OpenLoopNLL(horizon=4)(model, windows)
        >>> isinstance(score, float)
        True

        With ``H = 1`` the per-window NLL is the model's one-step NLL on the first
        transition; the utopia shift subtracts the best window's:

        >>> nll = -model.agent_log_prob(windows[:, 0])  # [K, 1]
        >>> values = OpenLoopNLL(horizon=1).column_values(model, windows)
        >>> torch.allclose(values, nll.mean(0) - nll.min(0).values)
        True
    """

    def __init__(
        self,
        horizon: int = 1,
        *,
        shift: str = "utopia",
        num_sequences: int | None = None,
        seed: int = 0,
        batch_size: int = 4096,
        window_sampler: Callable[..., TensorDictBase] | None = None,
    ) -> None:
        super().__init__(
            horizon,
            num_sequences=num_sequences,
            seed=seed,
            batch_size=batch_size,
            window_sampler=window_sampler,
        )
        self.shift = _check_shift(shift)

    @torch.no_grad()
    def column_nll(self, world_model: nn.Module, windows: TensorDictBase) -> torch.Tensor:
        """Raw open-loop NLL per window and model column, ``[K, M]`` (masks not applied).

        Args:
            world_model: a ``GaussianWorldModel`` or ``MultiGroupWorldModel``.
            windows: ``[K, L]`` windows with ``L >= horizon``.
        """
        _, obs_keys, state = self._mean_states(world_model, windows, self.horizon - 1)
        last = windows[:, self.horizon - 1].copy()
        for key, value in zip(obs_keys, state):
            last.set(key, value)
        return -world_model.agent_log_prob(last)

    def _window_scores(self, world_model: nn.Module, windows: TensorDictBase) -> torch.Tensor:
        return self.column_nll(world_model, windows)

    @torch.no_grad()
    def _columns(
        self, world_model: nn.Module, data: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor]:
        total = count = best = None
        for nll, mask in self._chunk_scores(world_model, data):
            chunk_total, chunk_count = F.column_sum(nll, mask), F.column_count(nll, mask)
            chunk_best = F.column_best(nll, mask, empty=math.inf)
            if total is None:
                total, count, best = chunk_total, chunk_count, chunk_best
            else:
                total, count = total + chunk_total, count + chunk_count
                best = torch.minimum(best, chunk_best)  # NaN propagates
        if total is None:
            raise ValueError("data must hold at least one window, got an empty TensorDict")
        value = total / count.clamp_min(1)
        if self.shift == "utopia":
            value = value - best
        return torch.where(count > 0, value, torch.full_like(value, torch.nan)), count

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(horizon={self.horizon}, shift={self.shift!r}, "
            f"num_sequences={self.num_sequences})"
        )


class OpenLoopError(_OpenLoopWindows):
    """Mean squared error of the open-loop mean prediction ``horizon`` steps ahead.

    The quantity mean-propagating model-predictive control relies on: for each validation
    window starting at ``t_k``, the model's *mean* prediction is rolled forward ``H`` steps
    from the recorded state ``s_{t_k}`` with the recorded actions, and scored against the
    recorded state ``H`` steps ahead,

    ``E_k = (1 / D) * || s_hat_{t_k+H} - s_{t_k+H} ||^2``  (``s_hat_{t_k} = s_{t_k}``),

    the mean over the ``D`` state dimensions of the squared error, **in raw state space**
    (the units of the data; a dimension with a larger range weighs more). The value is
    ``mean_k E_k``, lower is better. Unlike :class:`OpenLoopNLL` it ignores the predicted
    variance, so it does not reward a model for knowing its own uncertainty, only for a
    good mean; and it has no utopia shift (0 is a perfect prediction for every model).
    ``H = 1`` is the one-step mean squared error.

    Windows, their sampling (``num_sequences``, ``seed``, ``window_sampler``, the cache per
    data object) and the columns are those of :class:`OpenLoopNLL`: for a multi-group
    model every group's model rolls its own agents' observations forward; each column
    (agent) has its own error (``D`` is its group's observation size) over the windows
    where it is valid at the scored step (:meth:`column_values`), and ``__call__``
    averages the columns that have a valid window.

    Args:
        horizon: number ``H >= 1`` of open-loop mean steps before the scored state.

    Keyword Args:
        num_sequences: number ``K`` of windows drawn from flat data (``None``, or more
            than the data holds: every distinct window). Ignored when windows are passed.
        seed: seed of the window draw.
        batch_size: windows rolled out at once. Defaults to ``4096``.
        window_sampler: ``(data, *, horizon, num_windows, seed) -> TensorDict[K, H]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(2, 1, hidden_sizes=(8,))
        >>> windows = TensorDict(observation=torch.randn(5, 3, 2), action=torch.randn(5, 3, 1),
        ...                      next=TensorDict(observation=torch.randn(5, 3, 2),
        ...                                      batch_size=[5, 3]), batch_size=[5, 3])
        >>> objective = OpenLoopError(horizon=3)  # 3 mean steps, scored on s_{t+3}
        >>> isinstance(objective(model, windows), float)
        True

        With ``H = 1`` a window's error is that of the model's one-step mean:

        >>> loc, _ = model.predict(windows["observation"][:, 0], windows["action"][:, 0])
        >>> error = (loc - windows["next", "observation"][:, 0]).square().mean(-1)  # [K]
        >>> torch.allclose(OpenLoopError(horizon=1).column_values(model, windows), error.mean())
        True
    """

    def __init__(
        self,
        horizon: int = 1,
        *,
        num_sequences: int | None = None,
        seed: int = 0,
        batch_size: int = 4096,
        window_sampler: Callable[..., TensorDictBase] | None = None,
    ) -> None:
        super().__init__(
            horizon,
            num_sequences=num_sequences,
            seed=seed,
            batch_size=batch_size,
            window_sampler=window_sampler,
        )

    @torch.no_grad()
    def column_error(self, world_model: nn.Module, windows: TensorDictBase) -> torch.Tensor:
        """Open-loop squared error per window and model column, ``[K, M]`` (masks not applied).

        Args:
            world_model: a ``GaussianWorldModel`` or ``MultiGroupWorldModel``.
            windows: ``[K, L]`` windows with ``L >= horizon``.
        """
        submodels, _, state = self._mean_states(world_model, windows, self.horizon)
        scored = windows[:, self.horizon - 1]
        batch = scored.batch_size
        columns = []
        for model, prediction in zip(submodels, state):
            target = scored.get(model.tensor_keys.next_observation)
            error = (prediction - target).square()
            columns.append(error.reshape(*batch, model.num_columns, -1).mean(-1))
        return torch.cat(columns, -1)

    def _window_scores(self, world_model: nn.Module, windows: TensorDictBase) -> torch.Tensor:
        return self.column_error(world_model, windows)

    @torch.no_grad()
    def _columns(
        self, world_model: nn.Module, data: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor]:
        total = count = None
        for error, mask in self._chunk_scores(world_model, data):
            chunk_total, chunk_count = F.column_sum(error, mask), F.column_count(error, mask)
            if total is None:
                total, count = chunk_total, chunk_count
            else:
                total, count = total + chunk_total, count + chunk_count
        if total is None:
            raise ValueError("data must hold at least one window, got an empty TensorDict")
        value = total / count.clamp_min(1)
        return torch.where(count > 0, value, torch.full_like(value, torch.nan)), count

    def __repr__(self) -> str:
        return f"{type(self).__name__}(horizon={self.horizon}, num_sequences={self.num_sequences})"
