"""Training loops: the torchrl Trainer hook, the plain ``fit`` loop, checkpoints."""

from torchrl_bv.trainers.checkpoint import (
    get_rng_state,
    load_checkpoint,
    run_fingerprint,
    save_checkpoint,
    set_rng_state,
)
from torchrl_bv.trainers.errors import CheckpointError
from torchrl_bv.trainers.fit import CHECKPOINT_NAME, fit, scalars_dir
from torchrl_bv.trainers.hook import OfflineEpochs, TwinMetaHook

__all__ = [
    "CHECKPOINT_NAME",
    "CheckpointError",
    "OfflineEpochs",
    "TwinMetaHook",
    "fit",
    "get_rng_state",
    "load_checkpoint",
    "run_fingerprint",
    "save_checkpoint",
    "scalars_dir",
    "set_rng_state",
]
