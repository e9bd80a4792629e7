"""Small synthetic datasets in the binding layout, for documentation examples and tests.

States are random but the bookkeeping is exact: episodes are contiguous, ``step`` counts
from 0, the last transition of each episode is ``done`` and ``("next", "observation")`` of
step t is the ``observation`` of step t + 1.

Examples:
    >>> from torchrl_bv.data.synthetic import example_predator_prey_transitions
    >>> td = example_predator_prey_transitions(num_episodes=2, episode_length=3)
    >>> td["adversary", "observation"].shape, td["agent", "action"].dtype
    (torch.Size([6, 3, 16]), torch.int64)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict

from torchrl_bv.data.keys import KEYS, PREDATOR_PREY

__all__ = ["example_predator_prey_transitions", "example_transitions"]


def _lengths(num_episodes: int, episode_length: int | Sequence[int]) -> torch.Tensor:
    if isinstance(episode_length, int):
        return torch.full((num_episodes,), episode_length, dtype=torch.int64)
    return torch.as_tensor(list(episode_length), dtype=torch.int64)


def _chain(lengths: torch.Tensor, dims: tuple[int, ...], gen: torch.Generator):
    """Observations and next observations chained inside each episode."""
    n = int(lengths.sum())
    episode = torch.repeat_interleave(torch.arange(lengths.numel()), lengths)
    states = torch.randn(n + lengths.numel(), *dims, generator=gen)
    # transition i of episode e reads state i + e and i + e + 1 (one extra state per episode)
    index = torch.arange(n) + episode
    return states[index], states[index + 1]


def _bookkeeping(lengths: torch.Tensor) -> dict:
    n = int(lengths.sum())
    episode = torch.repeat_interleave(torch.arange(lengths.numel()), lengths)
    starts = torch.cumsum(lengths, 0) - lengths
    step = torch.arange(n) - starts[episode]
    done = (step == lengths[episode] - 1).unsqueeze(-1)
    return {
        KEYS.next_done: done,
        KEYS.next_terminated: done.clone(),
        KEYS.next_truncated: torch.zeros(n, 1, dtype=torch.bool),
        KEYS.episode: episode,
        KEYS.step: step,
    }


def example_transitions(
    *, num_episodes: int = 2, episode_length: int | Sequence[int] = 5, seed: int = 0
) -> TensorDict:
    """Random LunarLander-shaped transitions (8-D observation, 2-D action).

    Args:
        num_episodes: number of episodes (ignored when ``episode_length`` is a sequence).
        episode_length: one length for all episodes, or the length of each.
        seed: seed of the random states.

    Examples:
        >>> td = example_transitions(episode_length=[3, 2])
        >>> td["episode"].tolist(), td["step"].tolist()
        ([0, 0, 0, 1, 1], [0, 1, 2, 0, 1])
        >>> bool((td["next", "observation"][:2] == td["observation"][1:3]).all())
        True
    """
    gen = torch.Generator().manual_seed(seed)
    lengths = _lengths(num_episodes, episode_length)
    n = int(lengths.sum())
    obs, next_obs = _chain(lengths, (8,), gen)
    return TensorDict(
        {
            KEYS.observation: obs,
            KEYS.action: torch.rand(n, 2, generator=gen) * 2 - 1,
            KEYS.next_observation: next_obs,
            KEYS.next_reward: torch.randn(n, 1, generator=gen),
            **_bookkeeping(lengths),
        },
        batch_size=[n],
    )


def example_predator_prey_transitions(
    *, num_episodes: int = 2, episode_length: int | Sequence[int] = 5, seed: int = 0
) -> TensorDict:
    """Random ``simple_tag``-shaped transitions (3 predators 16-D, 1 prey 14-D, 5 moves)."""
    gen = torch.Generator().manual_seed(seed)
    lengths = _lengths(num_episodes, episode_length)
    n = int(lengths.sum())
    fields = _bookkeeping(lengths)
    groups = {PREDATOR_PREY.adversary: (3, 16), PREDATOR_PREY.agent: (1, 14)}
    for group, (agents, dim) in groups.items():
        obs, next_obs = _chain(lengths, (agents, dim), gen)
        fields[KEYS.group(group, KEYS.observation)] = obs
        fields[KEYS.next_group(group, KEYS.observation)] = next_obs
        fields[KEYS.group(group, KEYS.action)] = torch.randint(0, 5, (n, agents), generator=gen)
        fields[KEYS.next_group(group, KEYS.reward)] = torch.randn(n, agents, 1, generator=gen)
    return TensorDict(fields, batch_size=[n])
