"""Test harness: runs ``torchrl-bv ARGS`` and SIGKILLs itself (or waits) at a chosen point.

    python tests/_kill_at.py POINT ARGS...

POINT is one of

* ``before-checkpoint``: when the first checkpoint is about to be written (epoch 0's CSV
  rows are on disk, no checkpoint yet);
* ``half:NAME:N``: halfway through the N-th (1-based) atomic write of the file NAME
  (``last.pt``, ``results.json``, ``alpha_mean.csv``..., or ``FOLDER/NAME`` such as
  ``run/config.yaml`` or ``.hydra/overrides.yaml``): the temporary file holds half of the
  bytes;
* ``rename:NAME:N``: the N-th write of NAME is complete in its temporary file, killed
  just before the rename;
* ``csv-row:N``: halfway through the N-th CSV row the logger writes (a row cut short);
* ``save-dataset[:N]``: halfway through writing a dataset's tensors (``.NAME.partial-*``),
  of the N-th dataset written (default 1);
* ``swap-dataset[:N]``: while ``overwrite`` replaces a dataset, between moving the old one
  aside (``.NAME.replaced-*``) and renaming the new one into place (the N-th rename of a
  new dataset into place, default 1);
* ``hold:FILE``: after the first checkpoint (or before a dataset is saved) touch
  ``FILE.waiting`` and wait until ``FILE`` exists, holding the run's (dataset's) lock;
* ``fsize:BYTES``: no file may grow beyond BYTES (``RLIMIT_FSIZE``, ``SIGXFSZ`` ignored):
  a write past it fails with ``EFBIG``, as a full disk fails with ``ENOSPC``;
* ``none``: run to the end.

Linux only (it reads ``/proc/self/fd``). Not part of the package: the tests use it to kill a
real ``torchrl-bv`` process at every kind of write, as a script or forked (:func:`spawn`).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path


def die() -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    os.kill(os.getpid(), signal.SIGKILL)


def _target(tmp_name: str) -> str:
    """``.last.pt.abc123.tmp`` -> ``last.pt``."""
    return tmp_name[1:].rsplit(".", 2)[0]


def _patch_writes(mode: str, name: str, nth: int) -> None:
    count = {"n": 0}
    real_fdopen, real_replace = os.fdopen, os.replace

    def is_ours(path: str) -> bool:
        base = os.path.basename(path)
        if not (base.startswith(".") and base.endswith(".tmp")):
            return False
        folder = os.path.basename(os.path.dirname(path))
        return (f"{folder}/{_target(base)}" if "/" in name else _target(base)) == name

    class HalfFile:
        def __init__(self, f):
            self._f = f

        def write(self, data):
            data = bytes(data)
            self._f.write(data[: len(data) // 2])
            self._f.flush()
            die()

        def __getattr__(self, attr):
            return getattr(self._f, attr)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return self._f.__exit__(*exc)

    def fdopen(fd, *args, **kwargs):
        f = real_fdopen(fd, *args, **kwargs)
        if mode == "half" and isinstance(fd, int):
            path = os.readlink(f"/proc/self/fd/{fd}")
            if is_ours(path):
                count["n"] += 1
                if count["n"] == nth:
                    return HalfFile(f)
        return f

    def replace(src, dst, *args, **kwargs):
        if mode == "rename" and is_ours(os.fspath(src)):
            count["n"] += 1
            if count["n"] == nth:
                die()
        return real_replace(src, dst, *args, **kwargs)

    os.fdopen, os.replace = fdopen, replace


def _hold(release: Path) -> None:
    Path(f"{release}.waiting").touch()
    while not release.exists():
        time.sleep(0.05)


def arm(point: str) -> None:
    """Patches this process so that it dies (or waits) at ``point`` (module docstring)."""
    import torchrl_bv.data
    import torchrl_bv.data.storage as storage
    import torchrl_bv.trainers  # noqa: F401  (the package's `fit` attribute is the function)

    fit_module = sys.modules["torchrl_bv.trainers.fit"]
    if point == "before-checkpoint":
        fit_module.save_checkpoint = lambda *a, **k: die()
    elif point.startswith(("half:", "rename:")):
        mode, name, nth = point.split(":")
        _patch_writes(mode, name, int(nth))
    elif point.startswith("csv-row:"):
        from torchrl.record.loggers.csv import CSVExperiment

        nth, count = int(point.split(":")[1]), {"n": 0}
        real_add = CSVExperiment.add_scalar

        def add_scalar(self, name, value, global_step=None):
            count["n"] += 1
            if count["n"] == nth:
                path = os.path.join(self.log_dir, "scalars", f"{name}.csv")
                with open(path, "a") as f:
                    f.write(f"{global_step},{value}"[:-3])  # no newline, digits missing
                die()
            return real_add(self, name, value, global_step=global_step)

        CSVExperiment.add_scalar = add_scalar
    elif point.split(":")[0] == "swap-dataset":
        real_rename, nth, count = os.rename, int((point.split(":") + ["1"])[1]), {"n": 0}

        def rename(src, dst, *a, **k):
            if ".partial-" in os.path.basename(os.fspath(src)):
                count["n"] += 1
                if count["n"] == nth:
                    die()
            return real_rename(src, dst, *a, **k)

        os.rename = rename
    elif point.split(":")[0] == "save-dataset":
        real_memmap = storage.TensorDictBase.memmap
        nth, count = int((point.split(":") + ["1"])[1]), {"n": 0}

        def memmap(self, prefix=None, **kwargs):
            count["n"] += 1
            if count["n"] < nth:
                return real_memmap(self, prefix=prefix, **kwargs)
            real_memmap(self[: len(self) // 2], prefix=prefix, **kwargs)
            die()

        storage.TensorDictBase.memmap = memmap
    elif point.startswith("hold:"):
        release = Path(point.split(":", 1)[1])
        real_save, real_dataset = fit_module.save_checkpoint, storage.save_dataset

        def save_checkpoint(*a, writer=None, **k):
            path = real_save(*a, **k)  # in this thread: on disk while the lock is held
            _hold(release)
            return path

        def save_dataset(*a, **k):
            _hold(release)
            return real_dataset(*a, **k)

        fit_module.save_checkpoint = save_checkpoint
        sys.modules["torchrl_bv.data.collect"].save_dataset = save_dataset
    elif point.startswith("fsize:"):
        import resource

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        limit = int(point.split(":", 1)[1])
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    elif point != "none":
        raise SystemExit(f"unknown point {point!r}")


def spawn(point: str, args: list[str], *, cwd: str | os.PathLike, env: dict[str, str]) -> int:
    """Forks a child that runs ``torchrl-bv ARGS`` armed at ``point``; returns its pid.

    The child is a real process (its own pid, killed by a real SIGKILL) but starts with
    the test process's imports, which saves seconds per kill. stdout/stderr go to
    ``cwd/child.out``.
    """
    pid = os.fork()
    if pid:
        return pid
    code = 1
    try:
        out = os.open(Path(cwd) / "child.out", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(out, 1)
        os.dup2(out, 2)
        sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", closefd=False)  # noqa: SIM115
        os.chdir(cwd)
        os.environ.update(env)
        arm(point)
        from torchrl_bv.cli import main as cli_main

        code = cli_main(list(args))
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code if isinstance(code, int) else 1)


def main() -> int:
    point, args = sys.argv[1], sys.argv[2:]
    arm(point)
    import torch

    torch.set_num_threads(1)
    from torchrl_bv.cli import main as cli_main

    return cli_main(args)


if __name__ == "__main__":
    sys.exit(main())
