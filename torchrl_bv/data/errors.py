"""Exceptions raised by :mod:`torchrl_bv.data`, each with a one-line message.

All derive from :class:`DatasetError` (a :class:`ValueError`), so a command-line front end can
catch one class and print the message. Messages name the path (or field) and the problem.

Examples:
    >>> from torchrl_bv.data.errors import DatasetChecksumError, DatasetError
    >>> issubclass(DatasetChecksumError, DatasetError)
    True
    >>> str(DatasetChecksumError("/data/ll", "content checksum abc != recorded def"))
    '/data/ll: content checksum abc != recorded def'
"""

from __future__ import annotations

from os import PathLike

__all__ = [
    "CollectionError",
    "DatasetChecksumError",
    "DatasetEnvMismatchError",
    "DatasetError",
    "DatasetExistsError",
    "DatasetMetadataError",
    "DatasetMissingFileError",
    "DatasetSchemaError",
    "DatasetValueError",
    "SplitError",
    "WindowError",
]


class DatasetError(ValueError):
    """Base class: a dataset (or a request about one) is not what was expected.

    Args:
        path: the dataset directory (or ``None`` for in-memory data).
        problem: what is wrong, in one line.
    """

    def __init__(self, path: str | PathLike | None, problem: str) -> None:
        self.path = None if path is None else str(path)
        self.problem = problem
        super().__init__(problem if path is None else f"{path}: {problem}")


class DatasetExistsError(DatasetError, FileExistsError):
    """The output directory already holds something and ``overwrite`` is false."""


class DatasetMissingFileError(DatasetError, FileNotFoundError):
    """The dataset directory, its metadata file or one of its tensor files is missing."""


class DatasetMetadataError(DatasetError):
    """The metadata file is unreadable, incomplete or of an unknown format version."""


class DatasetChecksumError(DatasetError):
    """The stored tensors do not match the checksum recorded in the metadata."""


class DatasetSchemaError(DatasetError):
    """A tensor is missing, unexpected, or has the wrong shape or dtype."""


class DatasetValueError(DatasetError):
    """A tensor holds NaN or infinite values."""


class DatasetEnvMismatchError(DatasetError):
    """The dataset was collected on another environment than the one requested."""


class SplitError(DatasetError):
    """A split cannot be made (bad fractions, too few episodes)."""


class WindowError(DatasetError):
    """Sequence windows cannot be drawn (no episode long enough, bad horizon)."""


class CollectionError(DatasetError):
    """A collection request is invalid (bad size, unknown operator)."""
