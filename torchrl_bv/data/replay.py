"""A torchrl ``TensorDictReplayBuffer`` over a dataset, with or without a copy.

Examples:
    >>> from torchrl_bv.data import make_replay_buffer
    >>> from torchrl_bv.data.synthetic import example_transitions
    >>> data = example_transitions(num_episodes=4, episode_length=8)
    >>> rb = make_replay_buffer(data, batch_size=16, seed=0)
    >>> len(rb), rb.sample().batch_size
    (32, torch.Size([16]))
    >>> rb = make_replay_buffer(data, batch_size=8, storage="lazy_tensor")
    >>> sorted(rb.sample().keys())
    ['action', 'episode', 'index', 'next', 'observation', 'step']
"""

from __future__ import annotations

import os
from typing import Literal

import torch
from tensordict import TensorDictBase
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    RandomSampler,
    TensorDictReplayBuffer,
    TensorStorage,
)
from torchrl.data.replay_buffers.samplers import Sampler

__all__ = ["make_replay_buffer"]

StorageKind = Literal["wrap", "lazy_tensor", "lazy_memmap"]


def make_replay_buffer(
    data: TensorDictBase,
    *,
    batch_size: int,
    storage: StorageKind = "wrap",
    sampler: Sampler | None = None,
    scratch_dir: str | os.PathLike | None = None,
    seed: int | None = None,
) -> TensorDictReplayBuffer:
    """Put transitions ``[N]`` in a ``TensorDictReplayBuffer``.

    Args:
        data: transitions, e.g. ``load_dataset(path).data`` or a split.
        batch_size: default sample size.
        storage: ``"wrap"`` uses ``TensorStorage(data)`` (no copy: a loaded dataset stays
            memory-mapped); ``"lazy_tensor"`` copies into a ``LazyTensorStorage`` in RAM;
            ``"lazy_memmap"`` copies into a ``LazyMemmapStorage`` under ``scratch_dir``.
        sampler: torchrl sampler (default ``RandomSampler``).
        scratch_dir: directory of the ``"lazy_memmap"`` storage (a temporary one if ``None``).
        seed: when given, the buffer samples with its own ``torch.Generator`` seeded with
            it (torchrl's ``generator`` argument): the same seed gives the same batches,
            and torch's global generator is left alone. ``None`` uses the global one.

    Raises:
        ValueError: unknown ``storage`` or ``batch_size`` < 1.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size: expected an integer >= 1, got {batch_size}")
    n = data.shape[0]
    if storage == "wrap":
        store = TensorStorage(data)
    elif storage == "lazy_tensor":
        store = LazyTensorStorage(n)
    elif storage == "lazy_memmap":
        store = LazyMemmapStorage(n, scratch_dir=scratch_dir)
    else:
        raise ValueError(
            f"storage: expected 'wrap', 'lazy_tensor' or 'lazy_memmap', got {storage!r}"
        )
    generator = None if seed is None else torch.Generator().manual_seed(seed)
    rb = TensorDictReplayBuffer(
        storage=store,
        sampler=sampler or RandomSampler(),
        batch_size=batch_size,
        generator=generator,
    )
    if storage != "wrap":
        rb.extend(data)
    return rb
