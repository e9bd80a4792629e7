"""File-system primitives shared by training, sweeps and collection: atomic writes, locks."""

from torchrl_bv.files.atomic import (
    TEMP_SUFFIX,
    atomic_write,
    atomic_write_text,
    remove_temp_files,
    user_file_mode,
)
from torchrl_bv.files.background import BackgroundWriter
from torchrl_bv.files.lock import LockHeldError, describe_holder, exclusive_lock, lock_holder

__all__ = [
    "TEMP_SUFFIX",
    "BackgroundWriter",
    "LockHeldError",
    "atomic_write",
    "atomic_write_text",
    "describe_holder",
    "exclusive_lock",
    "lock_holder",
    "remove_temp_files",
    "user_file_mode",
]
