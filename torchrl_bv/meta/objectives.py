"""Meta-objectives: scalars computed from a trained world model on validation data.

A meta-objective is any callable ``(world_model, validation_data) -> float``; the twin
scheme never differentiates it. The two provided here are those of the reference
experiments (``docs/method.md`` section 3), computed on the raw NLL (no utopia shift),
under :func:`torch.no_grad` and in batches.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import torch
from tensordict import TensorDictBase
from torch import nn

from torchrl_bv.objectives import functional as F
from torchrl_bv.objectives.common import valid_mask

__all__ = ["MetaObjective", "OpenLoopNLL", "WeightedMeanWorst", "nll_statistics"]


@runtime_checkable
class MetaObjective(Protocol):
    """What :class:`~torchrl_bv.meta.TwinMetaOptimizer` accepts: lower is better."""

    def __call__(self, world_model: nn.Module, data: TensorDictBase) -> float:
        """Scores ``world_model`` on ``data``."""
        ...


def _check_batch_size(batch_size: int) -> int:
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive int, got {batch_size!r}")
    return batch_size


@torch.no_grad()
def nll_statistics(
    world_model: nn.Module, data: TensorDictBase, *, batch_size: int = 16384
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
    _check_batch_size(batch_size)
    if data.batch_size.numel() == 0:
        raise ValueError("data must hold at least one sample, got an empty TensorDict")
    total = count = worst = None
    for chunk in data.split(batch_size):
        nll = -world_model.agent_log_prob(chunk)
        mask = valid_mask(world_model, chunk)
        chunk_total, chunk_count = F.column_sum(nll, mask), F.column_count(nll, mask)
        chunk_worst = F.column_worst(nll, mask, empty=-math.inf)
        if total is None:
            total, count, worst = chunk_total, chunk_count, chunk_worst
        else:
            total, count = total + chunk_total, count + chunk_count
            # maximum (not fmax) so that a NaN anywhere makes the result NaN.
            worst = torch.maximum(worst, chunk_worst)
    if total is None:
        raise ValueError("data must hold at least one sample, got an empty TensorDict")
    return total / count.clamp_min(1), worst


class WeightedMeanWorst:
    """``(1 - w) * mean(NLL) + w * max(NLL)`` over the whole validation set.

    With several model columns (agents), the statistic is computed per column (each
    agent's mean and worst over its own samples) and the columns are *averaged*, so values
    stay on the scale of a single agent's NLL.

    Args:
        w: weight of the worst sample, in ``[0, 1]``.

    Keyword Args:
        batch_size: validation samples evaluated at once. Defaults to ``16384``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> class Fixed(torch.nn.Module):
        ...     def agent_log_prob(self, td): return -td["nll"]
        ...     def agent_mask(self, td): return None
        >>> data = TensorDict(nll=torch.tensor([[1.0, 0.0], [2.0, 0.0], [6.0, 4.0]]),
        ...                   batch_size=[3])
        >>> WeightedMeanWorst(0.25)(Fixed(), data)  # mean(0.75*3 + 0.25*6, 0.75*4/3 + 0.25*4)
        2.875
    """

    def __init__(self, w: float = 0.5, *, batch_size: int = 16384) -> None:
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0.0 <= w <= 1.0:
            raise ValueError(f"w must be a float in [0, 1], got {w!r}")
        self.w = float(w)
        self.batch_size = _check_batch_size(batch_size)

    def __call__(self, world_model: nn.Module, data: TensorDictBase) -> float:
        """Scores ``world_model`` on ``data`` (lower is better)."""
        mean, worst = nll_statistics(world_model, data, batch_size=self.batch_size)
        return float(((1.0 - self.w) * mean + self.w * worst).mean())

    def __repr__(self) -> str:
        return f"{type(self).__name__}(w={self.w})"


class OpenLoopNLL:
    """NLL of the state ``horizon + 1`` steps ahead after an open-loop mean rollout.

    For each validation window starting at ``t_k`` the model's *mean* prediction is rolled
    forward ``horizon`` steps from the recorded state ``s_{t_k}`` with the recorded
    actions; the score is ``-log p(s_{t_k+H+1} | s_hat_{t_k+H}, a_{t_k+H})``, averaged over
    the windows. ``horizon=0`` is the one-step NLL. For a multi-group model every group's
    model rolls its own agents' observations forward and the per-agent scores are
    averaged (valid agents only).

    Windows are TensorDicts of batch size ``[K, L]`` with ``L >= horizon + 1`` consecutive
    transitions of one episode (layout of ``docs/architecture.md`` section 1); flat
    transition data ``[N]`` is cut into windows once by ``window_sampler`` (default
    :func:`torchrl_bv.data.sample_windows`) with ``num_sequences`` and ``seed``, and the
    windows are cached for that data object, so every epoch scores the same windows.

    Args:
        horizon: number ``H >= 0`` of open-loop steps before the scored one.

    Keyword Args:
        num_sequences: number ``K`` of windows drawn from flat data (``None``, or more
            than the data holds: every distinct window). Ignored when windows are passed.
        seed: seed of the window draw.
        batch_size: windows rolled out at once. Defaults to ``4096``.
        window_sampler: ``(data, *, horizon, num_windows, seed) -> TensorDict[K, H+1]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(2, 1, hidden_sizes=(8,))
        >>> def td(*shape):
        ...     return TensorDict(observation=torch.randn(*shape, 2), action=torch.randn(*shape, 1),
        ...                       next=TensorDict(observation=torch.randn(*shape, 2),
        ...                                       batch_size=shape), batch_size=shape)
        >>> windows = td(5, 4)  # 5 windows of 4 transitions: H = 3 fits
        >>> score = OpenLoopNLL(horizon=3)(model, windows)
        >>> isinstance(score, float)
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
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 0:
            raise ValueError(f"horizon must be an int >= 0, got {horizon!r}")
        if num_sequences is not None and (
            isinstance(num_sequences, bool)
            or not isinstance(num_sequences, int)
            or num_sequences < 1
        ):
            raise ValueError(f"num_sequences must be None or a positive int, got {num_sequences!r}")
        if isinstance(seed, bool) or not isinstance(seed, int):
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
            if data.shape[1] < self.horizon + 1:
                raise ValueError(
                    f"windows must hold at least horizon + 1 = {self.horizon + 1} transitions, "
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

    @torch.no_grad()
    def column_nll(self, world_model: nn.Module, windows: TensorDictBase) -> torch.Tensor:
        """Open-loop NLL per window and model column, ``[K, M]`` (masks not applied).

        Args:
            world_model: a ``GaussianWorldModel`` or ``MultiGroupWorldModel``.
            windows: ``[K, L]`` windows with ``L >= horizon + 1``.
        """
        submodels = world_model.submodels()
        obs_keys = [m.tensor_keys.observation for m in submodels]
        state = [windows[:, 0].get(key) for key in obs_keys]
        for j in range(self.horizon):
            step = windows[:, j].copy()
            for i, (model, key) in enumerate(zip(submodels, obs_keys)):
                step.set(key, state[i])
                state[i] = model.get_dist(step).mean
        last = windows[:, self.horizon].copy()
        for key, value in zip(obs_keys, state):
            last.set(key, value)
        return -world_model.agent_log_prob(last)

    def __call__(self, world_model: nn.Module, data: TensorDictBase) -> float:
        """Mean open-loop NLL over the windows of ``data`` (lower is better)."""
        windows = self.windows(data)
        if windows.batch_size.numel() == 0:
            raise ValueError("data must hold at least one window, got an empty TensorDict")
        total = count = None
        with torch.no_grad():
            for chunk in windows.split(self.batch_size):
                nll = self.column_nll(world_model, chunk)
                mask = valid_mask(world_model, chunk[:, self.horizon])
                chunk_total, chunk_count = F.column_sum(nll, mask), F.column_count(nll, mask)
                total = chunk_total if total is None else total + chunk_total
                count = chunk_count if count is None else count + chunk_count
        if total is None:
            raise ValueError("data must hold at least one window, got an empty TensorDict")
        valid = count > 0
        return float((total[valid] / count[valid]).mean())

    def __repr__(self) -> str:
        return f"{type(self).__name__}(horizon={self.horizon}, num_sequences={self.num_sequences})"
