"""Atomic file writes: a hidden temporary file in the same folder, fsync, then a rename.

Every file that marks progress (``config.yaml``, ``results.json``, checkpoints, trimmed CSV
logs, reports) is written with :func:`atomic_write`, so a reader (or a resumed run) sees the
old content or the new one, never half of it. The temporary file is named
``.<name>.<random>.tmp`` next to the target; one left behind by a process killed with
``SIGKILL`` is removed by :func:`remove_temp_files` the next time the owner of the folder
(the holder of its lock) starts.

Files get the mode an ordinary ``open(path, "w")`` would give (``0o666`` minus the user's
umask), not the ``0o600`` of :func:`tempfile.mkstemp`.

Examples:
    >>> import tempfile, pathlib
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> atomic_write_text(folder / "a.txt", "hello")
    >>> (folder / "a.txt").read_text()
    'hello'
    >>> oct((folder / "a.txt").stat().st_mode & 0o777) == oct(user_file_mode())
    True
    >>> _ = (folder / ".a.txt.x1y2.tmp").write_text("half")  # left by a killed writer
    >>> [p.name for p in remove_temp_files(folder)], sorted(p.name for p in folder.iterdir())
    (['.a.txt.x1y2.tmp'], ['a.txt'])
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "TEMP_SUFFIX",
    "atomic_write",
    "atomic_write_text",
    "remove_temp_files",
    "user_file_mode",
]

TEMP_SUFFIX = ".tmp"
_UMASK_LOCK = threading.Lock()


def user_file_mode() -> int:
    """``0o666`` minus the process umask: the mode ``open(path, "w")`` gives a new file.

    Read from ``/proc/self/status`` where available, else by setting and restoring the
    umask (under a lock, so threads of this module do not race on it).
    """
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return 0o666 & ~int(line.split()[1], 8)
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> Path:
    """Writes ``path`` atomically: ``write(f)`` fills a temporary file that is then renamed.

    Args:
        path: the file to (re)place; its folder is created when missing.
        write: called with the temporary file opened in binary mode.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        OSError: the folder or the file cannot be written (e.g. ``ENOSPC``, disk full); the
            error names ``path`` and the temporary file is removed, the old content kept.
    """
    path = Path(path)
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMP_SUFFIX, dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), user_file_mode())
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
    except OSError as err:
        raise OSError(err.errno, err.strerror or str(err), str(path)) from err
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Writes ``text`` (UTF-8) to ``path`` with :func:`atomic_write`."""
    atomic_write(path, lambda f: f.write(text.encode()))


def remove_temp_files(folder: str | os.PathLike) -> list[Path]:
    """Removes the temporary files :func:`atomic_write` left in ``folder`` (not recursive).

    Call it only while holding the lock that guards ``folder``: another writer's temporary
    file would otherwise be taken for a leftover.

    Returns:
        The removed paths.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    pattern = re.compile(r"^\..+\.[^.]+" + re.escape(TEMP_SUFFIX) + "$")
    removed = []
    for p in sorted(folder.iterdir()):
        if pattern.match(p.name) and p.is_file() and not p.is_symlink():
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed
