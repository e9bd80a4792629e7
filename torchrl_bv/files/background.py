"""Atomic writes done by one background thread, so that the caller does not wait for the disk.

:class:`BackgroundWriter` hands bytes that are already serialised to
:func:`~torchrl_bv.files.atomic_write` (temporary file, ``fsync``, rename) in a thread and
returns at once. One write is in flight at a time: :meth:`BackgroundWriter.submit` first
waits for the previous one, so files are replaced in submission order, and an error of a
write (e.g. ``ENOSPC``) is raised by the next :meth:`~BackgroundWriter.submit` or
:meth:`~BackgroundWriter.wait`. Leaving the ``with`` block waits for the last write.

Durability: when ``submit`` returns, nothing is on disk yet; a process killed then (even
with ``SIGKILL``) leaves the previous content of the file, never half of the new one (the
rename is atomic). After :meth:`~BackgroundWriter.wait` returns the new content is on disk,
``fsync``-ed, as after a direct :func:`~torchrl_bv.files.atomic_write`.

Examples:
    >>> import tempfile, pathlib
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> with BackgroundWriter() as writer:
    ...     writer.submit(folder / "a.bin", b"first")
    ...     writer.submit(folder / "a.bin", b"second")  # waits for "first"
    >>> (folder / "a.bin").read_bytes()
    b'second'
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from types import TracebackType

from torchrl_bv.files.atomic import atomic_write

__all__ = ["BackgroundWriter"]


class BackgroundWriter:
    """Writes files atomically in a background thread, one at a time, in order."""

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def submit(self, path: str | os.PathLike, data: bytes | bytearray | memoryview) -> None:
        """Starts writing ``data`` to ``path`` atomically; returns without waiting for it.

        ``data`` must not change until the write is done (pass bytes you do not keep).

        Raises:
            OSError: the *previous* write failed (the file it wrote keeps its old content).
        """
        self.wait()
        self._thread = threading.Thread(
            target=self._write, args=(Path(path), data), name="torchrl_bv-writer"
        )
        self._thread.start()

    def _write(self, path: Path, data: bytes | bytearray | memoryview) -> None:
        try:
            atomic_write(path, lambda f: f.write(data))
        except BaseException as err:  # handed to the caller's thread by wait()
            self._error = err

    def wait(self) -> None:
        """Blocks until the write in flight (if any) is on disk; raises its error."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        error, self._error = self._error, None
        if error is not None:
            raise error

    def __enter__(self) -> BackgroundWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        # Wait in any case (the file is then complete or untouched); a write error is
        # raised only when no other exception is already leaving the block.
        try:
            self.wait()
        except Exception:
            if exc_type is None:
                raise
