"""kill -9 at every kind of write, then resume: the run ends exactly like an unbroken one.

Each scenario kills a real ``torchrl-bv train`` process (``tests/_kill_at.py``) one or more
times, then resumes it with ``torchrl-bv train RUN_DIR``; the CSV logs must be byte-equal
and the test metrics bit-equal to those of an uninterrupted run, and nothing the killed
writers left (temporary files) may survive the resume.
"""

import json
import os
from pathlib import Path

import pytest
from _kill_at import spawn

pytestmark = pytest.mark.skipif(
    not Path("/proc/self/fd").is_dir(), reason="the kill harness reads /proc/self/fd (Linux)"
)

ARGS = ("recipe=lunar_lander/spmo_mo", "profile=smoke", "train.epochs=3")


def run_killable(point, *args, cwd, check_killed=True):
    """Runs ``torchrl-bv ARGS`` in a forked process armed at ``point``; returns its status."""
    pid = spawn(point, [str(a) for a in args], cwd=cwd, env={"TORCHRL_BV_CACHE": f"{cwd}/cache"})
    _, status = os.waitpid(pid, 0)
    log = (Path(cwd) / "child.out").read_text() if (Path(cwd) / "child.out").exists() else ""
    if check_killed:
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == 9, (point, status, log[-2000:])
    else:
        assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, log[-2000:]
    return status


def files(run_dir):
    """Every file of a run except Hydra's record, the log and the lock."""
    skip = {".hydra", "train.log", ".lock"}
    return sorted(
        p.relative_to(run_dir).as_posix()
        for p in run_dir.rglob("*")
        if p.is_file() and not skip & set(p.relative_to(run_dir).parts)
    )


@pytest.fixture(scope="module")
def unbroken(tmp_path_factory, datasets):
    root = tmp_path_factory.mktemp("unbroken")
    run_dir = root / "run"
    data = f"dataset.path={datasets['lunar_lander']}"
    run_killable(
        "none", "train", *ARGS, data, f"hydra.run.dir={run_dir}", cwd=root, check_killed=False
    )
    return run_dir


SCENARIOS = {
    "before the first checkpoint": ["before-checkpoint"],
    "while writing Hydra's record": ["half:.hydra/hydra.yaml:1"],
    "while writing config.yaml": ["half:run/config.yaml:1"],
    "while writing a CSV row": ["csv-row:20"],
    "while writing the first checkpoint": ["half:last.pt:1"],
    "while writing the second checkpoint": ["half:last.pt:2"],
    "before renaming a checkpoint": ["rename:last.pt:2"],
    "while a resume trims the logs": ["rename:last.pt:2", "half:alpha_mean.csv:1"],
    "while writing results.json": ["half:results.json:1"],
    "twice before the first checkpoint": ["before-checkpoint", "before-checkpoint"],
}


@pytest.mark.parametrize("kills", list(SCENARIOS.values()), ids=list(SCENARIOS))
def test_kill_then_resume_equals_unbroken_run(cli, tmp_path, datasets, unbroken, kills):
    run_dir = tmp_path / "run"
    data = f"dataset.path={datasets['lunar_lander']}"
    run_killable(kills[0], "train", *ARGS, data, f"hydra.run.dir={run_dir}", cwd=tmp_path)
    for point in kills[1:]:
        run_killable(point, "train", str(run_dir), cwd=tmp_path)
    assert not (run_dir / "results.json").exists()
    holder = json.loads((run_dir / ".lock").read_text())  # the dead process's record
    assert holder["pid"] != os.getpid()

    status, out, err = cli("train", run_dir)  # the stale lock of the dead pid does not block
    assert status == 0, err
    assert files(run_dir) == files(unbroken)  # no .tmp left behind
    for csv in sorted((unbroken / "logs/train/scalars").glob("*.csv")):
        resumed = run_dir / "logs/train/scalars" / csv.name
        assert resumed.read_bytes() == csv.read_bytes(), csv.name
    a = json.loads((run_dir / "results.json").read_text())
    b = json.loads((unbroken / "results.json").read_text())
    assert a["test"] == b["test"] and a["divergence"] == b["divergence"]
    assert (run_dir / ".lock").read_text() == ""  # released: no holder recorded


def test_kill_before_anything_is_recorded_needs_the_command_again(cli, tmp_path, datasets):
    run_dir = tmp_path / "run"
    args = ("train", *ARGS, f"dataset.path={datasets['lunar_lander']}", f"hydra.run.dir={run_dir}")
    run_killable("half:.hydra/overrides.yaml:1", *args, cwd=tmp_path)
    status, _, err = cli("train", run_dir)  # nothing says how it was started
    assert status == 2 and "no .hydra/overrides.yaml" in err
    status, _, err = cli(*args)  # the command again: nothing had started, so no resume=true
    assert status == 0, err
    assert not list(run_dir.rglob("*.tmp"))


def test_deleted_checkpoint_restarts_from_epoch_0(cli, tmp_path, datasets, unbroken):
    run_dir = tmp_path / "run"
    data = f"dataset.path={datasets['lunar_lander']}"
    run_killable("rename:last.pt:3", "train", *ARGS, data, f"hydra.run.dir={run_dir}", cwd=tmp_path)
    (run_dir / "checkpoints" / "last.pt").unlink()
    status, _, err = cli("train", *ARGS, data, f"hydra.run.dir={run_dir}", "resume=true")
    assert status == 0, err
    for csv in sorted((unbroken / "logs/train/scalars").glob("*.csv")):
        assert (run_dir / "logs/train/scalars" / csv.name).read_bytes() == csv.read_bytes()


def test_kill_while_collecting_leaves_nothing_that_looks_valid(cli, tmp_path):
    out = tmp_path / "pp"
    args = ("collect", "predator_prey", f"out={out}", "size=50", "progress=false")
    run_killable("save-dataset", *args, cwd=tmp_path)
    assert not out.exists()
    assert [p.name for p in tmp_path.glob(".pp.partial-*")]  # the interrupted write
    status, _, err = cli(*args)
    assert status == 0, err
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".pp")) == [".pp.lock"]


def test_kill_while_overwriting_a_dataset_keeps_one(cli, tmp_path):
    out = tmp_path / "pp"
    args = ("collect", "predator_prey", f"out={out}", "size=50", "progress=false")
    assert cli(*args)[0] == 0
    old = (out / "metadata.json").read_text()
    run_killable("swap-dataset", *args, "seed=1", "overwrite=true", cwd=tmp_path)
    assert not out.exists() and list(tmp_path.glob(".pp.replaced-*"))  # the old one, aside
    status, _, err = cli(*args, "seed=1")  # the next collection puts it back first
    assert status == 2 and "already exists" in err
    assert (out / "metadata.json").read_text() == old
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".pp")) == [".pp.lock"]
