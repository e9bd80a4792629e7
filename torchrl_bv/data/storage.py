"""On-disk transition datasets: a directory with a memory-mapped TensorDict and a metadata file.

Layout of a dataset directory::

    DIR/
      metadata.json      environment, operator, seed, sizes, package versions, checksum
      tensors/           TensorDict.memmap() of the [N] transitions (docs/architecture.md 1)

:func:`save_dataset` writes everything under a hidden temporary name next to ``DIR`` and
renames it to ``DIR`` only once complete, so an interrupted collection never leaves a
directory that looks valid. :func:`load_dataset` validates what it reads and raises one
:class:`~torchrl_bv.data.errors.DatasetError` subclass per problem, with a one-line message
naming the path.

The checksum is SHA-256 over, for every stored key in sorted order, the key, dtype, shape
and raw bytes of the tensor (about 15 ms for the 6.7 MB of the 70k-transition LunarLander
dataset).

Examples:
    >>> import tempfile, torch
    >>> from torchrl_bv.data import load_dataset, save_dataset, DatasetMetadata
    >>> from torchrl_bv.data.synthetic import example_transitions
    >>> data = example_transitions(num_episodes=2, episode_length=5)
    >>> meta = DatasetMetadata(env_name="lunar_lander", operator="example", seed=0)
    >>> root = tempfile.mkdtemp()
    >>> path = save_dataset(data, f"{root}/ll", metadata=meta)
    >>> ds = load_dataset(path, env_name="lunar_lander")
    >>> ds.data.batch_size, ds.metadata.num_episodes, len(ds.metadata.checksum)
    (torch.Size([10]), 2, 64)
    >>> save_dataset(data, path, metadata=meta)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    torchrl_bv.data.errors.DatasetExistsError: .../ll: already exists (pass overwrite=True ...)
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import json
import os
import shutil
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from torchrl_bv.data.errors import (
    DatasetChecksumError,
    DatasetEnvMismatchError,
    DatasetError,
    DatasetExistsError,
    DatasetMetadataError,
    DatasetMissingFileError,
    DatasetSchemaError,
    DatasetValueError,
)
from torchrl_bv.data.keys import KEYS
from torchrl_bv.data.schema import EnvSchema, FieldSpec, get_schema

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MAX_ABS_VALUE",
    "METADATA_FILE",
    "TENSORS_DIR",
    "DatasetMetadata",
    "OfflineDataset",
    "check_writable",
    "content_checksum",
    "load_dataset",
    "package_versions",
    "remove_partial_writes",
    "save_dataset",
    "validate_transitions",
]

FORMAT_NAME = "torchrl_bv.dataset"
FORMAT_VERSION = 1
METADATA_FILE = "metadata.json"
# Largest magnitude a float entry may have. No simulator state or action comes near it, and
# float32 arithmetic on such values overflows: squares beyond ~1.8e19 are inf, so the
# variance of a normaliser or a squared residual would be inf/NaN (a finite 3e38 outlier
# gave a NaN scale). A value this large is a corrupt entry, refused with its key and index.
MAX_ABS_VALUE = 1e18
TENSORS_DIR = "tensors"
_VERSIONED_PACKAGES = (
    "torchrl_bv",
    "torch",
    "torchrl",
    "tensordict",
    "numpy",
    "gymnasium",
    "pettingzoo",
    "mpe2",
)


def package_versions() -> dict[str, str]:
    """Installed versions of the packages that shape a dataset (``"missing"`` if absent)."""
    versions = {}
    for name in _VERSIONED_PACKAGES:
        try:
            versions[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            versions[name] = "missing"
    return versions


# JSON types of the DatasetMetadata fields, by the annotation's base name.
_JSON_TYPES: dict[str, tuple[type, str]] = {
    "str": (str, "a string"),
    "int": (int, "an integer"),
    "dict": (dict, "a JSON object"),
}


def _base_type(annotation: str) -> str:
    return annotation.split("[", 1)[0].split("|", 1)[0].strip()


def _has_type(value: Any, annotation: str) -> bool:
    """Whether a JSON value fits a :class:`DatasetMetadata` field annotation (as a string)."""
    if value is None:
        return "None" in annotation
    kind, _ = _JSON_TYPES.get(_base_type(annotation), (object, ""))
    return isinstance(value, kind) and not (kind is int and isinstance(value, bool))


@dataclass
class DatasetMetadata:
    """What ``metadata.json`` records about a dataset.

    ``size``, ``num_episodes``, ``checksum`` and ``versions`` are filled in by
    :func:`save_dataset`; the rest describes how the data were made.

    Attributes:
        env_name: short environment name (``"lunar_lander"`` or ``"predator_prey"``).
        operator: who produced the actions (``"scripted"``, ``"keyboard"``, ...).
        seed: collection seed.
        env_id: the library's environment id (filled from ``env_name`` when empty).
        env_kwargs: environment constructor arguments (schema defaults when empty).
        operator_params: the operator's parameters.
        requested_size: transitions (or environment steps) asked for.
        collection: collector settings (number of vectorised envs, ...).
        size: number of stored transitions N.
        num_episodes: number of (whole) episodes.
        versions: package versions at collection time.
        checksum: SHA-256 of the stored tensors (see :func:`content_checksum`).
        format: format name.
        format_version: format version.
    """

    env_name: str
    operator: str
    seed: int
    env_id: str = ""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    operator_params: dict[str, Any] = field(default_factory=dict)
    requested_size: int | None = None
    collection: dict[str, Any] = field(default_factory=dict)
    size: int = 0
    num_episodes: int = 0
    versions: dict[str, str] = field(default_factory=dict)
    checksum: str = ""
    format: str = FORMAT_NAME
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        schema = get_schema(self.env_name)
        self.env_name = schema.name
        self.env_id = self.env_id or schema.env_id
        self.env_kwargs = schema.full_kwargs(self.env_kwargs)

    @property
    def schema(self) -> EnvSchema:
        """The environment schema of this dataset."""
        return get_schema(self.env_name)

    def to_json(self) -> str:
        """Deterministic JSON text (sorted keys), so equal metadata gives equal bytes."""
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True) + "\n"

    @classmethod
    def from_json(cls, text: str, *, path: str | os.PathLike | None = None) -> DatasetMetadata:
        """Parse ``metadata.json`` text.

        Raises:
            DatasetMetadataError: invalid JSON, missing or unknown fields, a field of the
                wrong type (``seed: "zero"``), other format.
        """
        where = path if path is None else Path(path) / METADATA_FILE
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as err:
            raise DatasetMetadataError(
                where, f"not valid JSON ({err.msg} at line {err.lineno})"
            ) from None
        if not isinstance(raw, dict):
            raise DatasetMetadataError(where, "expected a JSON object")
        if raw.get("format") != FORMAT_NAME or raw.get("format_version") != FORMAT_VERSION:
            raise DatasetMetadataError(
                where,
                f"format {raw.get('format')!r} version {raw.get('format_version')!r}, "
                f"expected {FORMAT_NAME!r} version {FORMAT_VERSION}",
            )
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(raw) - names)
        missing = sorted(
            n for n in ("env_name", "operator", "seed", "size", "checksum") if n not in raw
        )
        if unknown or missing:
            raise DatasetMetadataError(
                where, f"missing fields {missing} / unknown fields {unknown}"
            )
        for f in dataclasses.fields(cls):
            if f.name in raw and not _has_type(raw[f.name], str(f.type)):
                expected = _JSON_TYPES[_base_type(str(f.type))][1]
                null = " or null" if "None" in str(f.type) else ""
                raise DatasetMetadataError(
                    where, f"{f.name}: expected {expected}{null}, got {raw[f.name]!r}"
                )
        try:
            return cls(**raw)
        except DatasetError as err:
            raise DatasetMetadataError(where, err.problem) from None
        except TypeError as err:
            raise DatasetMetadataError(where, str(err)) from None


@dataclass
class OfflineDataset:
    """A loaded dataset: memory-mapped transitions plus their metadata.

    ``data`` is a locked, memory-mapped ``TensorDict`` of batch size ``[N]``; indexing it
    (``data[idx]``) returns ordinary in-memory tensors. It can back a torchrl replay buffer
    without a copy, see :meth:`replay_buffer`.

    Attributes:
        path: the dataset directory.
        data: the transitions (layout of ``docs/architecture.md`` section 1).
        metadata: what ``metadata.json`` records.

    Examples:
        >>> import tempfile
        >>> from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
        >>> from torchrl_bv.data import load_dataset, save_dataset, DatasetMetadata
        >>> from torchrl_bv.data.synthetic import example_transitions
        >>> root = tempfile.mkdtemp()
        >>> meta = DatasetMetadata(env_name="lunar_lander", operator="example", seed=0)
        >>> ds = load_dataset(save_dataset(example_transitions(), f"{root}/ds", metadata=meta))
        >>> rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(len(ds), scratch_dir=root),
        ...                             batch_size=4)
        >>> rb.extend(ds.data).shape
        torch.Size([10])
        >>> rb.sample()["next", "observation"].shape
        torch.Size([4, 8])
        >>> len(ds.replay_buffer(batch_size=4))  # or wrap the memory map without a copy
        10
    """

    path: Path
    data: TensorDictBase
    metadata: DatasetMetadata

    def __len__(self) -> int:
        return self.data.shape[0]

    @property
    def num_episodes(self) -> int:
        """Number of episodes."""
        return self.metadata.num_episodes

    def replay_buffer(self, **kwargs: Any):
        """A torchrl ``TensorDictReplayBuffer`` over the data (see :func:`make_replay_buffer`)."""
        from torchrl_bv.data.replay import make_replay_buffer

        return make_replay_buffer(self.data, **kwargs)


def _key_name(key: NestedKey) -> str:
    return key if isinstance(key, str) else "/".join(key)


def _tensor_file(root: Path, key: NestedKey) -> Path:
    parts = (key,) if isinstance(key, str) else tuple(key)
    return root.joinpath(*parts[:-1], f"{parts[-1]}.memmap")


def content_checksum(data: TensorDictBase) -> str:
    """SHA-256 over every leaf's key, dtype, shape and bytes, in sorted key order.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"x": torch.zeros(3)}, batch_size=[3])
        >>> a = content_checksum(td)
        >>> td["x"][1] = 1.0
        >>> a == content_checksum(td)
        False
    """
    digest = hashlib.sha256()
    leaves = {_key_name(k): k for k in data.keys(include_nested=True, leaves_only=True)}
    for name in sorted(leaves):
        tensor = data.get(leaves[name])
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def _first_bad(tensor: torch.Tensor) -> tuple[int, int]:
    bad = ~torch.isfinite(tensor.reshape(tensor.shape[0], -1)).all(-1)
    count = int((~torch.isfinite(tensor)).sum())
    return count, int(bad.nonzero()[0, 0])


def validate_transitions(
    data: TensorDictBase,
    fields: Mapping[NestedKey, FieldSpec],
    *,
    path: str | os.PathLike | None = None,
    size: int | None = None,
) -> None:
    """Check keys, shapes, dtypes and finiteness of ``data`` against ``fields``.

    Args:
        data: transitions with batch size ``[N]``.
        fields: ``{key: (trailing shape, dtype)}`` (from :class:`~torchrl_bv.data.EnvSchema`).
        path: named in error messages.
        size: expected N (``None``: any).

    Raises:
        DatasetSchemaError: batch size, a missing/unexpected key, a shape or a dtype is wrong.
        DatasetValueError: a float tensor holds NaN, inf or a value beyond
            :data:`MAX_ABS_VALUE` (count and first row named).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"x": torch.tensor([[0.0], [float("nan")]])}, batch_size=[2])
        >>> validate_transitions(td, {"x": ((1,), torch.float32)})
        Traceback (most recent call last):
        ...
        torchrl_bv.data.errors.DatasetValueError: 'x' holds 1 NaN/inf value(s), first at index 1
    """
    if data.batch_dims != 1 or (size is not None and data.shape[0] != size):
        raise DatasetSchemaError(
            path, f"batch size {list(data.batch_size)}, expected [{size if size else 'N'}]"
        )
    present = {_key_name(k): k for k in data.keys(include_nested=True, leaves_only=True)}
    expected = {_key_name(k): k for k in fields}
    if set(present) != set(expected):
        missing, extra = sorted(set(expected) - set(present)), sorted(set(present) - set(expected))
        raise DatasetSchemaError(path, f"missing tensors {missing}, unexpected tensors {extra}")
    n = data.shape[0]
    for name, key in sorted(expected.items()):
        shape, dtype = fields[key]
        tensor = data.get(key)
        if tuple(tensor.shape) != (n, *shape) or tensor.dtype != dtype:
            raise DatasetSchemaError(
                path,
                f"{name!r} is {str(tensor.dtype).removeprefix('torch.')}{list(tensor.shape)}, "
                f"expected {str(dtype).removeprefix('torch.')}{[n, *shape]}",
            )
    for name, key in sorted(expected.items()):
        tensor = data.get(key)
        if tensor.is_floating_point() and n and not torch.isfinite(tensor).all():
            count, first = _first_bad(tensor)
            raise DatasetValueError(
                path, f"{name!r} holds {count} NaN/inf value(s), first at index {first}"
            )
        if tensor.is_floating_point() and n:
            huge = tensor.reshape(n, -1).abs() > MAX_ABS_VALUE
            if huge.any():
                first = int(huge.any(-1).nonzero()[0, 0])
                raise DatasetValueError(
                    path,
                    f"{name!r} holds {int(huge.sum())} value(s) beyond +-{MAX_ABS_VALUE:.0e} "
                    f"(largest magnitude {float(tensor.abs().max()):.3g}), first at index "
                    f"{first}: not a recorded state (a corrupt entry?), and float32 "
                    "statistics of it overflow",
                )


def check_writable(path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Refuse an existing output path unless ``overwrite`` (called before collecting).

    ``overwrite`` only ever replaces an empty directory or a dataset directory (one with a
    ``metadata.json``): a mistyped ``--out`` pointing at a directory of other files must
    not delete them.

    Raises:
        DatasetExistsError: ``path`` exists and ``overwrite`` is false, or it is a file, a
            symbolic link or a non-empty directory that is not a dataset.
    """
    path = Path(path)
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise DatasetExistsError(path, "already exists (pass overwrite=True to replace it)")
        if path.is_symlink() or not path.is_dir():
            raise DatasetExistsError(path, "exists and is not a directory; refusing to replace it")
        if not (path / METADATA_FILE).is_file() and any(path.iterdir()):
            raise DatasetExistsError(
                path,
                f"is a non-empty directory without {METADATA_FILE} (not a dataset); "
                "refusing to replace it",
            )
    return path


_PARTIAL = ".partial-"
_REPLACED = ".replaced-"


def remove_partial_writes(path: str | os.PathLike) -> list[Path]:
    """Cleans up after a :func:`save_dataset` of ``path`` that was killed (``SIGKILL``).

    Removes the hidden ``.NAME.partial-*`` directories it was writing. A killed
    ``overwrite`` may also have left the previous dataset as ``.NAME.replaced-*``: it is
    removed when ``path`` exists, and renamed back to ``path`` when the kill came between
    the two renames (so the old dataset is not lost). Call it only while holding the
    dataset's lock, so that no live writer's directory is taken for a leftover.

    Returns:
        The removed (or restored) leftovers.

    Examples:
        >>> import pathlib, tempfile
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> (root / ".ds.partial-0123abcd").mkdir()
        >>> [p.name for p in remove_partial_writes(root / "ds")], list(root.iterdir())
        (['.ds.partial-0123abcd'], [])
    """
    path = Path(path)
    if not path.parent.is_dir():
        return []
    found = []
    for marker in (_PARTIAL, _REPLACED):
        found += sorted(path.parent.glob(f".{glob.escape(path.name)}{marker}*"))
    for leftover in found:
        if _REPLACED in leftover.name and not path.exists() and leftover.is_dir():
            os.rename(leftover, path)  # the kill came between the renames: restore
        elif leftover.is_dir() and not leftover.is_symlink():
            shutil.rmtree(leftover, ignore_errors=True)
        else:
            leftover.unlink(missing_ok=True)
    return found


def _count_episodes(data: TensorDictBase) -> int:
    episode = data.get(KEYS.episode)
    return int(torch.unique(episode).numel()) if episode.numel() else 0


def save_dataset(
    data: TensorDictBase,
    path: str | os.PathLike,
    *,
    metadata: DatasetMetadata,
    overwrite: bool = False,
) -> Path:
    """Write ``data`` and ``metadata`` as a dataset directory, atomically.

    ``metadata.size``, ``num_episodes``, ``versions`` and ``checksum`` are filled in (the
    passed object is updated). The data are validated first, so an invalid dataset is never
    written.

    Args:
        data: transitions with batch size ``[N]`` in the layout of the metadata's environment.
        path: the dataset directory to create.
        metadata: description of the data.
        overwrite: replace an existing dataset directory.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        DatasetExistsError: ``path`` exists and ``overwrite`` is false.
        DatasetSchemaError, DatasetValueError: ``data`` does not fit the schema, or is empty.
    """
    path = check_writable(path, overwrite=overwrite)
    fields = metadata.schema.fields(metadata.env_kwargs)
    validate_transitions(data, fields, path=path)
    if data.shape[0] == 0:
        raise DatasetValueError(path, "no transitions to save (an empty dataset is of no use)")
    metadata.size = data.shape[0]
    metadata.num_episodes = _count_episodes(data)
    metadata.versions = package_versions()
    metadata.checksum = content_checksum(data)

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}{_PARTIAL}{uuid.uuid4().hex[:12]}"
    try:
        tmp.mkdir()
        data.memmap(prefix=tmp / TENSORS_DIR, num_threads=0)
        (tmp / METADATA_FILE).write_text(metadata.to_json())
        if path.exists():
            trash = path.parent / f".{path.name}{_REPLACED}{uuid.uuid4().hex[:12]}"
            os.rename(path, trash)
            os.rename(tmp, path)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.rename(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _check_env_kwargs(path: Path, metadata: DatasetMetadata, wanted: Mapping[str, Any]) -> None:
    schema = metadata.schema
    unknown = sorted(set(wanted) - set(schema.default_kwargs))
    if unknown:
        raise DatasetEnvMismatchError(
            path,
            f"unknown environment argument(s) {unknown} requested for {schema.name}; "
            f"expected some of {sorted(schema.default_kwargs)}",
        )
    wanted, recorded = schema.full_kwargs(wanted), schema.full_kwargs(metadata.env_kwargs)
    for name in schema.default_kwargs:
        have = recorded[name]
        if have != wanted[name]:
            raise DatasetEnvMismatchError(
                path,
                f"collected with {name}={have!r}, but {name}={wanted[name]!r} was requested "
                "(collect a dataset with these options, or point dataset.path elsewhere)",
            )


def load_dataset(
    path: str | os.PathLike,
    *,
    env_name: str | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    verify_checksum: bool = True,
) -> OfflineDataset:
    """Load and validate a dataset directory written by :func:`save_dataset`.

    Checks, in order: the directory and ``metadata.json`` exist and parse; the environment
    is ``env_name`` and was built with ``env_kwargs`` (when given); every tensor file
    exists; keys, shapes and dtypes match the environment's layout; float tensors are
    finite; the content checksum matches.

    Args:
        path: the dataset directory.
        env_name: expected environment, short name or id (``"lunar_lander"`` or
            ``"LunarLander-v3"``); ``None`` accepts any supported one.
        env_kwargs: expected environment arguments (unset ones at the schema's defaults),
            e.g. the observation options a recipe asks for; ``None`` accepts any.
        verify_checksum: recompute the checksum (cheap; disable only for huge datasets).

    Returns:
        An :class:`OfflineDataset` whose ``data`` can back a ``TensorDictReplayBuffer``.

    Raises:
        DatasetMissingFileError: the directory, the metadata file or a tensor file is missing.
        DatasetMetadataError: ``metadata.json`` is invalid.
        DatasetEnvMismatchError: the dataset comes from another environment, or from the
            same one built with other arguments than ``env_kwargs``.
        DatasetSchemaError: a tensor has the wrong shape or dtype, or keys differ.
        DatasetValueError: the dataset is empty, or holds NaN, inf or absurdly large values
            (count and first index in the message).
        DatasetChecksumError: the tensors changed since they were written.
    """
    path = Path(path)
    if not path.is_dir():
        raise DatasetMissingFileError(path, "no such dataset directory")
    meta_file = path / METADATA_FILE
    if not meta_file.is_file():
        raise DatasetMissingFileError(path, f"missing {METADATA_FILE} (not a dataset directory)")
    metadata = DatasetMetadata.from_json(meta_file.read_text(), path=path)
    if env_name is not None:
        wanted = get_schema(env_name)
        if wanted.name != metadata.env_name:
            raise DatasetEnvMismatchError(
                path,
                f"collected on {metadata.env_id!r} ({metadata.env_name}), "
                f"but {wanted.env_id!r} ({wanted.name}) was requested",
            )
    if env_kwargs is not None:
        _check_env_kwargs(path, metadata, env_kwargs)
    if metadata.size == 0:
        raise DatasetValueError(
            path,
            "holds no transitions (size 0 in metadata.json): an empty dataset; collect it again",
        )
    fields = metadata.schema.fields(metadata.env_kwargs)
    tensors = path / TENSORS_DIR
    if not (tensors / "meta.json").is_file():
        raise DatasetMissingFileError(path, f"missing {TENSORS_DIR}/meta.json")
    for key in sorted(fields, key=_key_name):
        file = _tensor_file(tensors, key)
        if not file.is_file():
            raise DatasetMissingFileError(path, f"missing tensor file {file.relative_to(path)}")
    try:
        data = TensorDict.load_memmap(tensors)
    except (OSError, ValueError, RuntimeError, KeyError) as err:
        raise DatasetSchemaError(path, f"cannot map {TENSORS_DIR}/ ({err})") from None
    validate_transitions(data, fields, path=path, size=metadata.size)
    if verify_checksum:
        actual = content_checksum(data)
        if actual != metadata.checksum:
            raise DatasetChecksumError(
                path,
                f"content checksum {actual[:12]}... differs from the recorded "
                f"{metadata.checksum[:12]}... (files changed after writing)",
            )
    return OfflineDataset(path=path, data=data, metadata=metadata)
