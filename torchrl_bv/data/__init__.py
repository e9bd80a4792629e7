"""Transition data: collection (torchrl ``Collector``), on-disk datasets, splits, windows.

Typical use::

    path = collect_lunar_lander("data/lunar_lander")          # once
    ds = load_dataset(path, env_name="lunar_lander")           # validated, memory-mapped
    train, validation, test = split_by_episode(ds.data, fractions=(0.7, 0.21, 0.09), seed=0)
    rb = make_replay_buffer(train, batch_size=64)              # torchrl TensorDictReplayBuffer
    windows = sample_windows(validation, horizon=10, num_windows=256, seed=0)  # [K, H]

The TensorDict layout is ``docs/architecture.md`` section 1; keys are in
:mod:`torchrl_bv.data.keys`.

Examples:
    >>> import tempfile
    >>> from torchrl_bv.data import (collect_predator_prey, load_dataset, make_replay_buffer,
    ...                              sample_windows, split_by_episode)
    >>> ds = load_dataset(collect_predator_prey(f"{tempfile.mkdtemp()}/pp", size=250,
    ...                                         progress=False))
    >>> train, validation, test = split_by_episode(ds.data, seed=0)
    >>> [len(s) for s in (train, validation, test)]
    [175, 50, 25]
    >>> rb = make_replay_buffer(train, batch_size=64)
    >>> rb.sample()["adversary", "observation"].shape
    torch.Size([64, 3, 16])
    >>> sample_windows(validation, horizon=10, num_windows=8, seed=0).batch_size
    torch.Size([8, 10])
"""

from torchrl_bv.data.collect import (
    DEFAULT_LUNAR_LANDER_SIZE,
    DEFAULT_PREDATOR_PREY_SIZE,
    SyncVectorGymEnv,
    collect_lunar_lander,
    collect_predator_prey,
    make_lunar_lander_env,
    make_predator_prey_env,
)
from torchrl_bv.data.episodes import whole_episodes
from torchrl_bv.data.errors import (
    CollectionError,
    DatasetChecksumError,
    DatasetEnvMismatchError,
    DatasetError,
    DatasetExistsError,
    DatasetMetadataError,
    DatasetMissingFileError,
    DatasetSchemaError,
    DatasetValueError,
    SplitError,
    WindowError,
)
from torchrl_bv.data.keyboard import collect_lunar_lander_keyboard
from torchrl_bv.data.keys import KEYS, OPERATOR_KEYS, PREDATOR_PREY, TransitionKeys
from torchrl_bv.data.operators import (
    KeyboardPilot,
    KeyboardPilotConfig,
    LunarLanderPilot,
    LunarLanderPilotConfig,
    PredatorPreyConfig,
    PredatorPreyController,
)
from torchrl_bv.data.replay import make_replay_buffer
from torchrl_bv.data.schema import ENV_SCHEMAS, EnvSchema, get_schema
from torchrl_bv.data.splits import DEFAULT_FRACTIONS, DatasetSplits, split_by_episode, split_random
from torchrl_bv.data.storage import (
    DatasetMetadata,
    OfflineDataset,
    content_checksum,
    load_dataset,
    save_dataset,
)
from torchrl_bv.data.windows import sample_windows, window_starts

__all__ = [
    "DEFAULT_FRACTIONS",
    "DEFAULT_LUNAR_LANDER_SIZE",
    "DEFAULT_PREDATOR_PREY_SIZE",
    "ENV_SCHEMAS",
    "KEYS",
    "OPERATOR_KEYS",
    "PREDATOR_PREY",
    "CollectionError",
    "DatasetChecksumError",
    "DatasetEnvMismatchError",
    "DatasetError",
    "DatasetExistsError",
    "DatasetMetadata",
    "DatasetMetadataError",
    "DatasetMissingFileError",
    "DatasetSchemaError",
    "DatasetSplits",
    "DatasetValueError",
    "EnvSchema",
    "KeyboardPilot",
    "KeyboardPilotConfig",
    "LunarLanderPilot",
    "LunarLanderPilotConfig",
    "OfflineDataset",
    "PredatorPreyConfig",
    "PredatorPreyController",
    "SplitError",
    "SyncVectorGymEnv",
    "TransitionKeys",
    "WindowError",
    "collect_lunar_lander",
    "collect_lunar_lander_keyboard",
    "collect_predator_prey",
    "content_checksum",
    "get_schema",
    "load_dataset",
    "make_lunar_lander_env",
    "make_predator_prey_env",
    "make_replay_buffer",
    "sample_windows",
    "save_dataset",
    "split_by_episode",
    "split_random",
    "whole_episodes",
    "window_starts",
]
