"""Exclusive inter-process locks on a lock file (``fcntl.flock``), naming their holder.

A run directory (``<run>/.lock``) and a dataset (``.<name>.lock`` beside it) are each guarded
by one lock, taken by ``train`` for the whole run, by every run of a sweep for its own
directory and by ``collect`` (and ``train`` when it collects into the cache) for the dataset.

The lock is the kernel's ``flock`` on the open file, not the file's existence: the kernel
drops it when the holder exits, however it dies (``kill -9`` included), so a lock file left
by a dead process never blocks anyone. The file holds JSON about the current holder (pid,
host, start time, command), written once the lock is taken and cleared when it is released,
so a refused process can say who holds it.

``flock`` works on local file systems and on NFS (Linux >= 2.6.12 maps it to NFS locks).
Where :mod:`fcntl` is missing (Windows) no lock is taken.

Examples:
    >>> import tempfile, pathlib
    >>> lock_file = pathlib.Path(tempfile.mkdtemp()) / ".lock"
    >>> with exclusive_lock(lock_file, what="run directory /tmp/run"):
    ...     lock_holder(lock_file)["pid"] == os.getpid()
    True
    >>> lock_holder(lock_file) is None  # released: no holder recorded
    True
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import socket
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from torchrl_bv.files.atomic import user_file_mode

__all__ = ["LockHeldError", "describe_holder", "exclusive_lock", "lock_holder"]


class LockHeldError(RuntimeError):
    """Another live process holds the lock; the message names it (pid, host, start time).

    Attributes:
        path (Path): the lock file.
        holder (dict or None): what the holder recorded (``pid``, ``host``, ``started``,
            ``command``), ``None`` when it has not written it yet.
    """

    def __init__(self, message: str, path: Path, holder: dict[str, Any] | None) -> None:
        super().__init__(message)
        self.path = path
        self.holder = holder


def lock_holder(lock_file: str | os.PathLike) -> dict[str, Any] | None:
    """The holder recorded in ``lock_file`` (``None``: missing, empty or unreadable)."""
    try:
        info = json.loads(Path(lock_file).read_text() or "null")
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def describe_holder(holder: dict[str, Any] | None) -> str:
    """``pid 12 on host node1 since 2026-01-01 10:00:00 UTC`` (or a placeholder).

    Examples:
        >>> describe_holder({"pid": 12, "host": "node1", "started": "2026-01-01 10:00:00 UTC"})
        'pid 12 on host node1 since 2026-01-01 10:00:00 UTC'
        >>> describe_holder(None)
        'another process (it has not recorded its pid yet)'
    """
    if not holder:
        return "another process (it has not recorded its pid yet)"
    return (
        f"pid {holder.get('pid', '?')} on host {holder.get('host', '?')} "
        f"since {holder.get('started', '?')}"
    )


def _holder_record() -> str:
    started = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    command = " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv else ""
    info = {"pid": os.getpid(), "host": socket.gethostname(), "started": started}
    return json.dumps({**info, "command": command}) + "\n"


@contextlib.contextmanager
def exclusive_lock(
    lock_file: str | os.PathLike,
    *,
    what: str,
    wait: bool = False,
    on_wait: Callable[[str], None] | None = None,
) -> Iterator[None]:
    """Holds an exclusive lock on ``lock_file`` (created when missing) for the ``with`` body.

    Args:
        lock_file: the lock file; its folder must exist.
        what: what the lock guards, for the message (e.g. ``"run directory runs/x"``).
        wait: block until the holder releases it instead of raising.
        on_wait: called with the holder's description before blocking (``wait=True``).

    Raises:
        LockHeldError: another process holds the lock and ``wait`` is false.
        OSError: the lock file cannot be created or opened.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows: no lock (atomic renames still hold)
        yield
        return
    lock_file = Path(lock_file)
    fd = os.open(lock_file, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, user_file_mode())
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = describe_holder(lock_holder(lock_file))
            if not wait:
                raise LockHeldError(
                    f"{what} is in use by {holder} (lock {lock_file}); wait for it to finish "
                    "or stop that process (a lock of a dead process is released by itself).",
                    lock_file,
                    lock_holder(lock_file),
                ) from None
            if on_wait is not None:
                on_wait(holder)
            fcntl.flock(fd, fcntl.LOCK_EX)
        os.ftruncate(fd, 0)
        os.pwrite(fd, _holder_record().encode(), 0)
        os.fsync(fd)
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
