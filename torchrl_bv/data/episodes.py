"""Whole episodes out of a collector's ``[B, T]`` output: episode ids and step indices.

Each of the B rows is one environment's uninterrupted stream (torchrl collectors reset an
environment right after its ``("next", "done")``), starting with a reset. An episode is
complete when its last transition is done; transitions after a row's last done belong to an
episode still running when collection stopped, and are dropped.

Complete episodes are ranked by the time step at which they ended (ties: lower row first),
which is the order in which a single environment would have delivered them; the returned
data hold the first episodes of that ranking, contiguous, with ``episode`` = rank and
``step`` = index inside the episode.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> done = torch.tensor([[0, 1, 0, 0, 1, 0], [0, 0, 1, 0, 0, 0]], dtype=torch.bool)
    >>> td = TensorDict({("next", "done"): done.unsqueeze(-1),
    ...                  "t": torch.arange(6).expand(2, 6)}, [2, 6])
    >>> complete_transitions(done)
    8
    >>> out = whole_episodes(td)
    >>> out["episode"].tolist(), out["step"].tolist(), out["t"].tolist()
    ([0, 0, 1, 1, 1, 2, 2, 2], [0, 1, 0, 1, 2, 0, 1, 2], [0, 1, 0, 1, 2, 2, 3, 4])
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_bv.data.keys import KEYS

__all__ = ["complete_transitions", "whole_episodes"]


def complete_transitions(done: torch.Tensor) -> int:
    """Number of transitions ``[B, T]`` that belong to a completed episode."""
    t = torch.arange(done.shape[-1])
    last = torch.where(done, t, -1).max(-1).values
    return int((last + 1).sum())


def whole_episodes(rollout: TensorDictBase, *, size: int | None = None) -> TensorDictBase:
    """Flatten complete episodes of a ``[B, T]`` rollout to ``[N]`` (see module docstring).

    Args:
        rollout: collector output with ``("next", "done")`` of shape ``[B, T, 1]``.
        size: keep the fewest first-ranked episodes holding at least ``size`` transitions
            (all complete episodes when ``None`` or when there are fewer).

    Returns:
        ``[N]`` transitions with ``"episode"`` and ``"step"`` added (int64).
    """
    done = rollout.get(KEYS.next_done).reshape(rollout.shape)
    rows, steps = done.shape
    t = torch.arange(steps).expand(rows, steps)
    local = torch.cumsum(done.long(), 1) - done.long()  # episode number inside the row
    complete = local < done.sum(1, keepdim=True)
    prev_end = torch.cummax(torch.where(done, t, -1), 1).values
    prev_end = torch.cat([torch.full((rows, 1), -1), prev_end[:, :-1]], 1)
    step = t - prev_end - 1

    end_t, end_row = done.T.nonzero(as_tuple=True)  # sorted by time, then row
    rank = torch.full((rows, int(done.sum(1).max()) + 1 if done.any() else 1), -1)
    rank[end_row, local[end_row, end_t]] = torch.arange(end_t.numel())
    episode = torch.where(complete, rank.gather(1, local.clamp_max(rank.shape[1] - 1)), -1)

    lengths = torch.bincount(episode[complete], minlength=end_t.numel())
    keep = end_t.numel()
    if size is not None and int(lengths.sum()) >= size:
        keep = int(torch.searchsorted(torch.cumsum(lengths, 0), size)) + 1
    mask = complete & (episode < keep)
    flat_episode, flat_step = episode[mask], step[mask]
    order = torch.argsort(flat_episode * steps + flat_step)
    out = rollout[mask][order]
    out.set(KEYS.episode, flat_episode[order])
    out.set(KEYS.step, flat_step[order])
    return out
