"""Training loops and their contract: the epoch trainers, ``fit``, the Trainer hook, checkpoints.

:class:`EpochTrainer` (``protocol.py``) is what :func:`fit`, :class:`TwinMetaHook`,
:func:`run_fingerprint` and :func:`load_world_model` use of a trainer;
:class:`EpochTrainerBase` implements it up to one method, and :class:`FixedAlphaTrainer`
(the fixed-alpha baselines), :class:`PopulationTrainer` (several fixed-coefficient learners
in one stacked pass) and :class:`~torchrl_bv.meta.TwinMetaOptimizer` (the twins) build on it.
:class:`OnlineLoop` (``online.py``) is online model-based RL around a trainer:
it flies a planning policy in the real environment, grows the dataset and trains on.
"""

from torchrl_bv.trainers.base import EpochTrainerBase, learner_groups, learner_layout
from torchrl_bv.trainers.checkpoint import (
    CHECKPOINT_NAME,
    get_rng_state,
    load_checkpoint,
    load_world_model,
    run_fingerprint,
    save_checkpoint,
    set_rng_state,
)
from torchrl_bv.trainers.errors import CheckpointError, TrainingError
from torchrl_bv.trainers.fit import fit, scalars_dir
from torchrl_bv.trainers.fixed import FixedAlphaTrainer
from torchrl_bv.trainers.hook import OfflineEpochs, TwinMetaHook
from torchrl_bv.trainers.online import ExplorationNoise, OnlineLoop, collect_episodes
from torchrl_bv.trainers.population import PopulationTrainer
from torchrl_bv.trainers.protocol import WORLD_MODEL_STATE, EpochTrainer, check_trainer

__all__ = [
    "CHECKPOINT_NAME",
    "WORLD_MODEL_STATE",
    "CheckpointError",
    "EpochTrainer",
    "EpochTrainerBase",
    "ExplorationNoise",
    "FixedAlphaTrainer",
    "OfflineEpochs",
    "OnlineLoop",
    "PopulationTrainer",
    "TrainingError",
    "TwinMetaHook",
    "check_trainer",
    "collect_episodes",
    "fit",
    "get_rng_state",
    "learner_groups",
    "learner_layout",
    "load_checkpoint",
    "load_world_model",
    "run_fingerprint",
    "save_checkpoint",
    "scalars_dir",
    "set_rng_state",
]
