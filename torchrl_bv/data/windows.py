"""Sequence windows for open-loop objectives: H + 1 consecutive states inside one episode.

The horizon H is the number of steps ahead of the scored state (``H = 1``: the one-step
prediction, as in :class:`torchrl_bv.meta.OpenLoopNLL`). A window of horizon H starting at
transition i is the H transitions i, ..., i + H - 1; it holds the H + 1 states
``observation[i : i + H]`` and ``("next", "observation")[i + H - 1]`` with the H actions in
between. A start is valid when all these transitions belong to the same episode with
consecutive ``step`` values, so windows never cross an episode boundary or a gap left by
a split.

Examples:
    >>> from torchrl_bv.data import sample_windows
    >>> from torchrl_bv.data.synthetic import example_transitions
    >>> data = example_transitions(episode_length=[4, 12])
    >>> windows = sample_windows(data, horizon=4, num_windows=5, seed=0)
    >>> windows.batch_size
    torch.Size([5, 4])
    >>> bool((windows["episode"] == windows["episode"][:, :1]).all())
    True
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_bv.data.errors import WindowError
from torchrl_bv.data.keys import KEYS

__all__ = ["longest_run", "sample_windows", "window_starts"]


def _links(data: TensorDictBase) -> torch.Tensor:
    """``links[i]``: transition i + 1 directly follows transition i in the same episode.

    On the CPU whatever the data's device (a no-op for CPU data), so window indices are
    built, drawn (CPU generators) and returned there: the same windows on every device,
    and a CPU index selects from data on any device.
    """
    episode, step = data.get(KEYS.episode), data.get(KEYS.step)
    return ((episode[1:] == episode[:-1]) & (step[1:] == step[:-1] + 1)).cpu()


def longest_run(data: TensorDictBase) -> int:
    """Length of the longest run of consecutive transitions of one episode.

    Examples:
        >>> from torchrl_bv.data.synthetic import example_transitions
        >>> longest_run(example_transitions(episode_length=[3, 4]))
        4
    """
    links = _links(data)
    if links.numel() == 0:
        return int(data.shape[0] > 0)
    index = torch.arange(links.numel())
    last_break = torch.cummax(torch.where(links, -1, index), 0).values
    return int((index - last_break).max()) + 1


def window_starts(data: TensorDictBase, *, horizon: int) -> torch.Tensor:
    """Indices i at which a window of ``horizon`` transitions fits (see module docstring).

    Examples:
        >>> from torchrl_bv.data.synthetic import example_transitions
        >>> window_starts(example_transitions(episode_length=[3, 4]), horizon=3).tolist()
        [0, 3, 4]
    """
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise WindowError(None, f"horizon: expected an integer >= 1, got {horizon!r}")
    n = data.shape[0]
    if n < horizon:
        return torch.zeros(0, dtype=torch.int64)
    linked = _links(data)
    count = torch.cat([torch.zeros(1, dtype=torch.int64), torch.cumsum(linked.long(), 0)])
    starts = torch.arange(n - horizon + 1)
    return starts[count[starts + horizon - 1] - count[starts] == horizon - 1]


def sample_windows(
    data: TensorDictBase,
    *,
    horizon: int,
    num_windows: int,
    seed: int = 0,
    replace: bool = False,
) -> TensorDictBase:
    """Draw ``num_windows`` windows of ``horizon`` transitions, each inside one episode.

    Args:
        data: transitions ``[N]`` (a dataset or one of its splits).
        horizon: H >= 1, the number of steps ahead of the scored state (H transitions,
            H + 1 states per window).
        num_windows: K.
        seed: seed of the draw; the same seed gives the same windows.
        replace: draw start indices with replacement. Without replacement (default) K may
            not exceed the number of valid starts.

    Returns:
        A ``TensorDict`` of batch size ``[K, H]`` (in memory), ``[k, j]`` being the
        transition j steps after the window's start.

    Raises:
        WindowError: bad ``horizon``/``num_windows``, no episode long enough for
            ``horizon``, or fewer valid windows than ``num_windows`` without replacement.
    """
    if not isinstance(num_windows, int) or num_windows < 1:
        raise WindowError(None, f"num_windows: expected an integer >= 1, got {num_windows!r}")
    starts = window_starts(data, horizon=horizon)
    if starts.numel() == 0:
        raise WindowError(
            None,
            f"no episode is long enough for horizon={horizon} (needs {horizon} consecutive "
            f"transitions, the longest run has {longest_run(data)})",
        )
    gen = torch.Generator().manual_seed(seed)
    if replace:
        chosen = starts[torch.randint(starts.numel(), (num_windows,), generator=gen)]
    else:
        if num_windows > starts.numel():
            raise WindowError(
                None,
                f"num_windows={num_windows} exceeds the {starts.numel()} distinct windows for "
                f"horizon={horizon}; lower it or pass replace=True",
            )
        chosen = starts[torch.randperm(starts.numel(), generator=gen)[:num_windows]]
    index = chosen.unsqueeze(-1) + torch.arange(horizon)
    return data[index]
