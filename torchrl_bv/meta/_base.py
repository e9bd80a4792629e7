"""Alias: the epoch-trainer base lives in :mod:`torchrl_bv.trainers.base`."""

from torchrl_bv.trainers.base import (
    LOG_KEYS,
    EpochLogKeys,
    EpochTrainerBase,
    _check_val_objectives,
    _non_negative_float,
    _positive_int,
    column_stats,
    model_data_keys,
)

__all__ = [
    "LOG_KEYS",
    "EpochLogKeys",
    "EpochTrainerBase",
    "_check_val_objectives",
    "_non_negative_float",
    "_positive_int",
    "column_stats",
    "model_data_keys",
]
