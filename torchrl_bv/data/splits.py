"""Deterministic train / validation / test splits, by episode (default) or by transition.

**By episode** (:func:`split_by_episode`, the reference choice): the episodes are shuffled
with a seeded generator and laid end to end; the two cuts are put at the episode boundaries
whose cumulative transition counts are closest to ``f_train * N`` and
``(f_train + f_val) * N``. Each split therefore holds whole episodes only (open-loop windows
never straddle two splits) and its share of transitions is within one episode length of the
requested fraction. Inside a split, episodes keep their dataset order.

**By transition** (:func:`split_random`): a seeded permutation of all transitions, cut at
``round(f * N)``. Consecutive states of an episode then usually land in different splits, so
such splits suit one-step losses but give few or no sequence windows.

Examples:
    >>> from torchrl_bv.data import split_by_episode
    >>> from torchrl_bv.data.synthetic import example_transitions
    >>> data = example_transitions(num_episodes=20, episode_length=10)
    >>> splits = split_by_episode(data, fractions=(0.7, 0.21, 0.09), seed=0)
    >>> [len(s) for s in splits]
    [140, 40, 20]
    >>> splits.validation["episode"].unique().numel()
    4
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from tensordict import TensorDictBase

from torchrl_bv.data.errors import SplitError
from torchrl_bv.data.keys import KEYS

__all__ = ["DEFAULT_FRACTIONS", "DatasetSplits", "split_by_episode", "split_random"]

DEFAULT_FRACTIONS = (0.7, 0.21, 0.09)


class DatasetSplits(NamedTuple):
    """The three splits, each a ``TensorDict`` of batch size ``[N_split]`` (in memory)."""

    train: TensorDictBase
    validation: TensorDictBase
    test: TensorDictBase


def _check_fractions(fractions: Sequence[float]) -> tuple[float, float, float]:
    if len(fractions) != 3 or any(not 0.0 <= f <= 1.0 for f in fractions):
        raise SplitError(None, f"fractions: expected 3 values in [0, 1], got {list(fractions)}")
    if abs(sum(fractions) - 1.0) > 1e-6:
        raise SplitError(None, f"fractions: expected values summing to 1, got {list(fractions)}")
    return tuple(float(f) for f in fractions)


def split_by_episode(
    data: TensorDictBase,
    *,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    seed: int = 0,
    episode_key: str = KEYS.episode,
) -> DatasetSplits:
    """Split whole episodes into train / validation / test (see the module docstring).

    Args:
        data: transitions ``[N]`` with an episode id per transition.
        fractions: target shares of *transitions* (train, validation, test), summing to 1.
        seed: seed of the episode shuffle; the same seed gives the same split.
        episode_key: key of the episode ids.

    Returns:
        :class:`DatasetSplits` (train, validation, test).

    Raises:
        SplitError: bad fractions, or fewer episodes than splits with a non-zero fraction.
    """
    fracs = _check_fractions(fractions)
    episode = data.get(episode_key)
    ids, lengths = torch.unique(episode, return_counts=True)
    wanted = sum(f > 0 for f in fracs)
    if ids.numel() < wanted:
        raise SplitError(
            None, f"{ids.numel()} episode(s) cannot fill {wanted} non-empty splits by episode"
        )
    gen = torch.Generator().manual_seed(seed)
    order = torch.randperm(ids.numel(), generator=gen)
    bounds = torch.cat([torch.zeros(1, dtype=torch.int64), torch.cumsum(lengths[order], 0)])
    n, num_episodes = int(bounds[-1]), ids.numel()
    has_train, has_val, has_test = (int(f > 0) for f in fracs)
    # each cut is the nearest boundary, clamped so that every split with a non-zero
    # fraction keeps at least one episode (possible since num_episodes >= wanted)
    cut1 = int(torch.argmin((bounds - fracs[0] * n).abs()))
    cut1 = min(max(cut1, has_train), num_episodes - has_val - has_test)
    cut2 = cut1 + int(torch.argmin((bounds[cut1:] - (fracs[0] + fracs[1]) * n).abs()))
    cut2 = min(max(cut2, cut1 + has_val), num_episodes - has_test)
    split_of_episode = torch.empty(ids.numel(), dtype=torch.int64)
    split_of_episode[order[:cut1]] = 0
    split_of_episode[order[cut1:cut2]] = 1
    split_of_episode[order[cut2:]] = 2
    split_of_transition = split_of_episode[torch.searchsorted(ids, episode)]
    parts = [data[(split_of_transition == s).nonzero().squeeze(-1)] for s in range(3)]
    return DatasetSplits(*parts)


def split_random(
    data: TensorDictBase, *, fractions: Sequence[float] = DEFAULT_FRACTIONS, seed: int = 0
) -> DatasetSplits:
    """Split individual transitions at random (episodes are spread over the splits).

    Each split keeps its transitions in dataset order. Sizes are ``round(f_train * N)``,
    ``round((f_train + f_val) * N) - round(f_train * N)`` and the rest.

    Examples:
        >>> from torchrl_bv.data.synthetic import example_transitions
        >>> splits = split_random(example_transitions(num_episodes=10, episode_length=10))
        >>> [len(s) for s in splits]
        [70, 21, 9]
    """
    fracs = _check_fractions(fractions)
    n = data.shape[0]
    gen = torch.Generator().manual_seed(seed)
    perm = torch.randperm(n, generator=gen)
    cut1, cut2 = round(fracs[0] * n), round((fracs[0] + fracs[1]) * n)
    parts = [perm[:cut1], perm[cut1:cut2], perm[cut2:]]
    return DatasetSplits(*(data[torch.sort(p).values] for p in parts))
