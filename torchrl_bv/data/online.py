"""A dataset that grows by whole episodes: the run's dataset of online model-based RL.

The on-disk format is :mod:`torchrl_bv.data.storage`'s, unchanged (the same validation,
checksum and loader); what the growth adds is recorded in ``metadata.json``, under
``collection["online"]`` (:data:`~torchrl_bv.names.ONLINE_METADATA`)::

    {"initial_transitions": N0, "initial_episodes": E0, "source": {...},
     "iterations": [{"iteration": 0, "first_episode": ..., "episodes": M,
                     "transitions": n, ...}, ...]}

- :func:`start_online_dataset` writes the starting data (the first ``N0`` rows);
- :func:`append_episodes` appends one iteration's episodes, with new episode ids (one past
  the largest so far, in their order), and rewrites the directory **atomically**
  (:func:`~torchrl_bv.data.storage.save_dataset` with ``overwrite``: a kill at any point
  leaves the old dataset or the new one, never a mixture; call
  :func:`~torchrl_bv.data.storage.remove_partial_writes` before reading it again, which
  also puts the old one back if the kill came between its two renames);
- :func:`online_splits` splits it by episode so that an episode keeps its split as the
  dataset grows: the starting episodes as :func:`~torchrl_bv.data.split_by_episode` splits
  them, every appended episode by its own seeded draw (``numpy``'s generator seeded with
  ``[seed, episode id]``) with the split fractions as probabilities.

Examples:
    >>> import tempfile
    >>> from torchrl_bv.data import DatasetMetadata
    >>> from torchrl_bv.data.synthetic import example_transitions
    >>> meta = DatasetMetadata(env_name="lunar_lander", operator="example", seed=0)
    >>> path = f"{tempfile.mkdtemp()}/run_data"
    >>> ds = start_online_dataset(path, example_transitions(num_episodes=4), meta)
    >>> new = example_transitions(num_episodes=2, episode_length=3)
    >>> ds = append_episodes(ds, new, {"iteration": 0})
    >>> len(ds), ds.data["episode"].unique().tolist()
    (26, [0, 1, 2, 3, 4, 5])
    >>> online_record(ds.metadata)["iterations"]
    [{'episodes': 2, 'first_episode': 4, 'iteration': 0, 'transitions': 6}]
    >>> splits = online_splits(ds.data, online_record(ds.metadata), fractions=(0.5, 0.25, 0.25))
    >>> sum(len(s) for s in splits)
    26
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from torchrl_bv.data.keys import KEYS
from torchrl_bv.data.splits import DEFAULT_FRACTIONS, DatasetSplits, split_by_episode
from torchrl_bv.data.storage import (
    DatasetMetadata,
    OfflineDataset,
    load_dataset,
    save_dataset,
    validate_transitions,
)
from torchrl_bv.names import ONLINE_METADATA

__all__ = [
    "append_episodes",
    "episode_split",
    "first_episodes",
    "online_record",
    "online_splits",
    "start_online_dataset",
]


def online_record(metadata: DatasetMetadata) -> dict[str, Any]:
    """The dataset's online record (module docstring); a plain dataset is all starting data.

    Examples:
        >>> from torchrl_bv.data import DatasetMetadata
        >>> meta = DatasetMetadata(env_name="lunar_lander", operator="x", seed=0, size=10,
        ...                        num_episodes=2)
        >>> online_record(meta)
        {'initial_transitions': 10, 'initial_episodes': 2, 'iterations': []}
    """
    record = (metadata.collection or {}).get(ONLINE_METADATA)
    if record is None:
        return {
            "initial_transitions": metadata.size,
            "initial_episodes": metadata.num_episodes,
            "iterations": [],
        }
    return copy.deepcopy(dict(record))


def first_episodes(data: TensorDictBase, size: int) -> TensorDictBase:
    """The fewest leading episodes of ``data`` that hold at least ``size`` transitions.

    All of ``data`` when it holds fewer; rows are in dataset order (episode, then step).

    Examples:
        >>> from torchrl_bv.data.synthetic import example_transitions
        >>> data = example_transitions(num_episodes=4, episode_length=5)
        >>> len(first_episodes(data, 6)), len(first_episodes(data, 100))
        (10, 20)
    """
    episode = data.get(KEYS.episode)
    ends = torch.nonzero(episode[1:] != episode[:-1]).flatten() + 1  # first row of each next
    bounds = torch.cat([ends, torch.tensor([len(episode)])])
    reached = torch.nonzero(bounds >= size).flatten()
    stop = int(bounds[reached[0]]) if reached.numel() else len(episode)
    return data[:stop]


def start_online_dataset(
    path: str | os.PathLike,
    data: TensorDictBase,
    metadata: DatasetMetadata,
    *,
    source: Mapping[str, Any] | None = None,
) -> OfflineDataset:
    """Writes the starting data of a growing dataset (atomically) and loads it.

    ``metadata`` describes ``data`` (environment, operator, seed); its ``collection`` gets
    the online record with ``source`` (where the starting data came from).
    """
    meta = copy.deepcopy(metadata)
    num_episodes = int(torch.unique(data.get(KEYS.episode)).numel())
    meta.collection = {
        **(meta.collection or {}),
        ONLINE_METADATA: {
            "initial_transitions": int(data.shape[0]),
            "initial_episodes": num_episodes,
            "source": dict(source or {}),
            "iterations": [],
        },
    }
    save_dataset(data, path, metadata=meta)
    return load_dataset(path, env_name=meta.env_name)


def append_episodes(
    dataset: OfflineDataset, episodes: TensorDictBase, iteration: Mapping[str, Any]
) -> OfflineDataset:
    """Appends whole ``episodes`` to ``dataset`` on disk, atomically; returns it reloaded.

    The new episodes get the ids ``max + 1, max + 2, ...`` in their order; ``iteration``
    (JSON data, e.g. ``{"iteration": 3, ...}``) is recorded with ``first_episode``,
    ``episodes`` and ``transitions`` in the online record. The combined data are validated
    against the environment's schema before anything is written
    (:class:`~torchrl_bv.data.errors.DatasetSchemaError`,
    :class:`~torchrl_bv.data.errors.DatasetValueError`: the dataset stays as it was).
    """
    old = dataset.data.to_tensordict()  # in memory: the files are replaced below
    new = episodes.to_tensordict()
    schema = dataset.metadata.schema
    validate_transitions(new, schema.fields(dataset.metadata.env_kwargs), path=dataset.path)
    ids = new.get(KEYS.episode)
    _, inverse = torch.unique_consecutive(ids, return_inverse=True)
    first = int(old.get(KEYS.episode).max()) + 1 if len(old) else 0
    new.set(KEYS.episode, (inverse + first).to(torch.int64))
    combined = torch.cat([old, new], 0)
    meta = copy.deepcopy(dataset.metadata)
    record = online_record(meta)
    record["iterations"].append(
        {
            **dict(iteration),
            "first_episode": first,
            "episodes": int(inverse.max()) + 1 if len(inverse) else 0,
            "transitions": int(new.shape[0]),
        }
    )
    meta.collection = {**(meta.collection or {}), ONLINE_METADATA: record}
    save_dataset(combined, dataset.path, metadata=meta, overwrite=True)
    return load_dataset(dataset.path, env_name=meta.env_name)


def episode_split(episode_id: int, *, fractions: Sequence[float], seed: int) -> int:
    """The split (0 train, 1 validation, 2 test) of an appended episode: a seeded draw.

    ``numpy.random.default_rng([seed, episode_id]).random()`` against the cumulative
    ``fractions``; the same episode id and seed always give the same split.

    Examples:
        >>> [episode_split(i, fractions=(0.7, 0.2, 0.1), seed=0) for i in range(8)]
        [0, 1, 0, 1, 1, 0, 0, 0]
    """
    u = float(np.random.default_rng([int(seed), int(episode_id)]).random())
    return 0 if u < fractions[0] else 1 if u < fractions[0] + fractions[1] else 2


def online_splits(
    data: TensorDictBase,
    record: Mapping[str, Any],
    *,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    seed: int = 0,
) -> DatasetSplits:
    """Train / validation / test of a grown dataset (module docstring), by episode.

    The first ``record["initial_transitions"]`` rows are split by
    :func:`~torchrl_bv.data.split_by_episode` (``fractions``, ``seed``), the rows after
    them episode by episode with :func:`episode_split`; each split holds its starting
    episodes, then its appended ones, in dataset order.
    """
    n0 = int(record["initial_transitions"])
    start = split_by_episode(data[:n0], fractions=fractions, seed=seed)
    rest = data[n0:]
    if len(rest) == 0:
        return start
    ids = rest.get(KEYS.episode)
    unique, inverse = torch.unique_consecutive(ids, return_inverse=True)
    parts = torch.tensor(
        [episode_split(int(i), fractions=fractions, seed=seed) for i in unique.tolist()]
    )[inverse]
    return DatasetSplits(
        *(torch.cat([start[s], rest[(parts == s).nonzero().squeeze(-1)]], 0) for s in range(3))
    )
