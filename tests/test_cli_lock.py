"""One process per run directory and per dataset; reading a finished dataset writes nothing."""

import json
import os
import shutil
import socket
import stat
import time
from pathlib import Path

import pytest
from _kill_at import spawn

from torchrl_bv.report import read_scalar_csv

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="forks a second process")

ARGS = ("recipe=lunar_lander/mean", "profile=smoke", "train.epochs=3")


def _start_holding(tmp_path, *args):
    """A second process that runs ``torchrl-bv ARGS`` and waits, lock held, for a file."""
    release = tmp_path / "release"
    pid = spawn(f"hold:{release}", [str(a) for a in args], cwd=tmp_path, env={})
    deadline = time.monotonic() + 120
    while not Path(f"{release}.waiting").exists():
        assert time.monotonic() < deadline, (tmp_path / "child.out").read_text()
        time.sleep(0.05)
    return pid, release


def _finish(pid, release, tmp_path):
    release.touch()
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, (
        tmp_path / "child.out"
    ).read_text()


def _refused(status, err, pid):
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert f"is in use by pid {pid} on host {socket.gethostname()} since " in lines[0], err
    return lines[0]


def test_second_train_on_a_running_run_dir_is_refused(cli, tmp_path, datasets):
    run_dir = tmp_path / "run"
    data = f"dataset.path={datasets['lunar_lander']}"
    pid, release = _start_holding(tmp_path, "train", *ARGS, data, f"hydra.run.dir={run_dir}")
    try:
        holder = json.loads((run_dir / ".lock").read_text())
        assert holder["pid"] == pid and holder["host"] == socket.gethostname()
        before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
        # the same command, the same with resume=true, and `train RUN_DIR`: all refused
        for extra in ([], ["resume=true"]):
            status, _, err = cli("train", *ARGS, data, f"hydra.run.dir={run_dir}", *extra)
            line = _refused(status, err, pid)
            assert f"run directory {run_dir} is in use" in line
        status, _, err = cli("train", run_dir)
        _refused(status, err, pid)
        # nothing of the running one changed, not even Hydra's record of its overrides
        assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before
    finally:
        _finish(pid, release, tmp_path)
    # the holder ran to the end alone: every epoch logged once
    for csv in (run_dir / "logs/train/scalars").glob("*.csv"):
        assert len(csv.read_text().splitlines()) == 3, csv.name
    assert sorted(read_scalar_csv(run_dir / "logs/train/scalars/val_meta.csv")) == [0, 1, 2]
    assert (run_dir / ".lock").read_text() == ""
    status, out, err = cli("train", run_dir)  # free again: "already finished"
    assert status == 0 and "already finished" in out + err


def test_run_of_a_sweep_takes_the_lock_of_its_directory(cli, tmp_path, datasets):
    data = f"dataset.path={datasets['lunar_lander']}"
    pid, release = _start_holding(tmp_path, "train", *ARGS, data, "hydra.run.dir=sweep/one")
    try:
        status, _, err = cli(
            "sweep",
            *ARGS,
            data,
            "hydra.sweep.dir=sweep",
            "hydra.sweep.subdir=one",
            "hydra/launcher=basic",
        )
        line = _refused(status, err, pid)
        assert "run directory" in line and "sweep/one is in use" in line
    finally:
        _finish(pid, release, tmp_path)


def test_second_collect_of_a_dataset_is_refused(cli, tmp_path):
    args = ("collect", "predator_prey", "out=pp", "size=50", "progress=false")
    pid, release = _start_holding(tmp_path, *args)
    try:
        start = time.monotonic()
        status, _, err = cli(*args)
        line = _refused(status, err, pid)
        assert f"dataset {tmp_path / 'pp'} is in use" in line or "dataset pp is in use" in line
        assert time.monotonic() - start < 30  # refused at once, not after a collection
        # train collecting the same cache entry would wait; one reading another dataset not
    finally:
        _finish(pid, release, tmp_path)
    assert (tmp_path / "pp" / "metadata.json").is_file()


def test_train_waits_for_a_collection_of_its_dataset(cli, tmp_path):
    import threading

    pid, release = _start_holding(
        tmp_path, "collect", "predator_prey", "size=60", "seed=3", "progress=false"
    )
    threading.Timer(3.0, release.touch).start()  # the collection finishes 3 s later
    start = time.monotonic()
    status, out, err = cli(
        "train",
        "recipe=predator_prey/mean",
        "profile=smoke",
        "dataset.size=60",
        "dataset.seed=3",
        "hydra.run.dir=run",
    )
    _, code = os.waitpid(pid, 0)
    assert os.WIFEXITED(code) and os.WEXITSTATUS(code) == 0
    assert status == 0, err
    # Without the wait both would collect and the second to save would fail ("already
    # exists"): both succeeding means train waited and used the dataset the collect wrote.
    assert time.monotonic() - start >= 3.0
    assert (tmp_path / "run" / "results.json").is_file()


def test_read_only_dataset_is_used_without_writing(cli, tmp_path, datasets):
    root = tmp_path / "ro"
    shutil.copytree(datasets["predator_prey"], root / "pp")
    modes = {}
    for p in [root, *root.rglob("*")]:
        modes[p] = p.stat().st_mode
        p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    try:
        before = sorted(p.name for p in root.iterdir())
        status, _, err = cli(
            "train",
            "recipe=predator_prey/mean",
            "profile=smoke",
            f"dataset.path={root / 'pp'}",
            "hydra.run.dir=run",
        )
        assert status == 0, err
        assert sorted(p.name for p in root.iterdir()) == before  # no lock file beside it
    finally:
        for p, mode in modes.items():
            p.chmod(mode)


def test_files_follow_the_umask(cli, tmp_path, datasets):
    old = os.umask(0o002)
    try:
        status, _, err = cli(
            "train", *ARGS, f"dataset.path={datasets['lunar_lander']}", "hydra.run.dir=run"
        )
        assert status == 0, err
        status, _, err = cli("report", "run")
        assert status == 0, err
    finally:
        os.umask(old)
    run = tmp_path / "run"
    for name in ("config.yaml", "results.json", "checkpoints/last.pt", "report/report.md", ".lock"):
        assert stat.S_IMODE((run / name).stat().st_mode) == 0o664, name


def test_sigterm_stops_a_run_cleanly_and_it_resumes(cli, tmp_path, datasets):
    import signal

    run_dir = tmp_path / "run"
    data = f"dataset.path={datasets['lunar_lander']}"
    pid, release = _start_holding(tmp_path, "train", *ARGS, data, f"hydra.run.dir={run_dir}")
    os.kill(pid, signal.SIGTERM)
    _, status = os.waitpid(pid, 0)
    out = (tmp_path / "child.out").read_text()
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 143, out
    assert "torchrl-bv train: terminated (SIGTERM); finished epochs are checkpointed" in out
    assert "Traceback" not in out
    status, _, err = cli("train", run_dir)
    assert status == 0, err
    assert sorted(read_scalar_csv(run_dir / "logs/train/scalars/val_meta.csv")) == [0, 1, 2]
