"""``torchrl-bv train ... 'population.alpha=[...]'``: one stacked run, one run directory per member.

Each member's CSV logs and test metrics equal a separate ``loss.alpha=...`` run's within
``rtol=1e-5`` (measured: at most 2e-7 relative on these smoke runs; the batched matmuls'
backward rounds differently from one ``addmm``), bitwise for a population of one; a
killed population resumes to byte-equal logs.
"""

import json
import os
from pathlib import Path

import pytest
import yaml
from _kill_at import spawn

from torchrl_bv.report import find_runs

ARGS = ("recipe=lunar_lander/spmo", "profile=smoke")
RTOL = 1e-5


def scalars(run):
    folder = Path(run) / "logs/train/scalars"
    return {p.name: p.read_text() for p in sorted(folder.glob("*.csv"))}


def rows(text):
    return [tuple(float(x) for x in line.split(",")) for line in text.split()]


def test_members_equal_separate_runs_and_read_as_runs(cli, tmp_path, datasets):
    data = f"dataset.path={datasets['lunar_lander']}"
    status, out, err = cli("train", *ARGS, data, "population.alpha=[0,0.5]", "hydra.run.dir=pop")
    assert status == 0, err
    pop = tmp_path / "pop"
    assert not (pop / "config.yaml").exists() and (pop / "population.yaml").is_file()
    assert (pop / "checkpoints/last.pt").is_file()
    for alpha in ("0", "0.5"):
        status, _, err = cli("train", *ARGS, data, f"loss.alpha={alpha}", f"hydra.run.dir=a{alpha}")
        assert status == 0, err
        member, single = pop / f"alpha={alpha}", tmp_path / f"a{alpha}"
        assert yaml.safe_load((member / "config.yaml").read_text()) == yaml.safe_load(
            (single / "config.yaml").read_text()
        )
        got, want = scalars(member), scalars(single)
        assert list(got) == list(want) and "train_mean_branch.csv" in got
        for name in want:
            a, b = rows(got[name]), rows(want[name])
            assert [r[0] for r in a] == [r[0] for r in b]
            assert [r[1] for r in a] == pytest.approx([r[1] for r in b], rel=RTOL), name
        a = json.loads((member / "results.json").read_text())
        b = json.loads((single / "results.json").read_text())
        assert a["test"] == pytest.approx(b["test"], rel=RTOL)
        assert a["final_hyperparameters"] == b["final_hyperparameters"]
        assert a["divergence"]["diverged"] is False and a["epochs"] == b["epochs"]
        assert a["population"]["members"] == ["alpha=0", "alpha=0.5"]
        assert a["train_seconds"] == pytest.approx(a["population"]["train_seconds"] / 2)
    runs = find_runs(pop)  # the report's reader sees the members, not the population
    assert [r.path.name for r in runs] == ["alpha=0", "alpha=0.5"]
    assert [r.method for r in runs] == ["SPMO alpha=0", "SPMO alpha=0.5"]
    assert find_runs(tmp_path / "a0.5")[0].settings == runs[1].settings  # one condition
    status, _, err = cli("report", pop)
    assert status == 0, err
    status, out, err = cli("train", pop)  # finished: skipped
    assert status == 0 and "already finished" in out + err


def test_population_of_one_is_bitwise_a_single_run(cli, tmp_path, datasets):
    data = f"dataset.path={datasets['lunar_lander']}"
    assert cli("train", *ARGS, data, "population.alpha=[0.3]", "hydra.run.dir=pop")[0] == 0
    assert cli("train", *ARGS, data, "loss.alpha=0.3", "hydra.run.dir=single")[0] == 0
    member, single = tmp_path / "pop/alpha=0.3", tmp_path / "single"
    assert scalars(member) == scalars(single)
    a = json.loads((member / "results.json").read_text())
    b = json.loads((single / "results.json").read_text())
    assert a["test"] == b["test"] and a["divergence"] == b["divergence"]


def test_a_cvar_population_of_q(cli, tmp_path, datasets):
    data = f"dataset.path={datasets['lunar_lander']}"
    args = ("train", "recipe=lunar_lander/cvar", "profile=smoke", data, "train.epochs=1")
    status, _, err = cli(*args, "population.q=[0.1,1]", "hydra.run.dir=pop")
    assert status == 0, err
    for q in (0.1, 1.0):
        member = tmp_path / f"pop/q={q:g}"
        assert yaml.safe_load((member / "config.yaml").read_text())["loss"]["q"] == q
        assert rows(scalars(member)["q_mean.csv"])[0][1] == pytest.approx(q)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("population.alpha=[]", "population.alpha: expected at least one value"),
        ("population.q=[0.1]", "SPMOLoss declares no coefficient 'q'"),
        ("population.alpha=[0.5,0.5]", "alpha=0.5 is given twice"),
        ("population.alpha=0.5", "population.alpha: expected a list of values in brackets"),
        ("population.alpha=[2]", "alpha must be in [0, 1]"),
    ],
)
def test_bad_populations_are_refused_in_one_line(cli, tmp_path, datasets, override, message):
    data = f"dataset.path={datasets['lunar_lander']}"
    status, _, err = cli("train", *ARGS, data, *override.split(), "hydra.run.dir=pop")
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2 and len(lines) == 1 and message in lines[0], err
    assert not (tmp_path / "pop").exists()  # nothing left behind


def test_a_compiled_population_falls_back_to_eager_with_one_line(
    cli, tmp_path, datasets, monkeypatch
):
    # train.compile=true reaches the population's trainer: with no compiler (simulated
    # here; the compiled numbers are tests/test_compile.py's) it says so in one line and
    # trains eagerly, bitwise the eager population.
    from torchrl_bv import _compile

    def no_compiler(self):
        raise RuntimeError("InductorError: CppCompileError: no C++ compiler\nlong details")

    monkeypatch.setattr(_compile.LazyCompiled, "_build", no_compiler)
    data = f"dataset.path={datasets['lunar_lander']}"
    pop = ("population.alpha=[0,0.5]",)
    status, out, err = cli("train", *ARGS, data, *pop, "train.compile=true", "hydra.run.dir=c")
    assert status == 0, err
    lines = [line for line in (out + err).splitlines() if "running it eagerly" in line]
    assert len(lines) == 1 and "the population's training step" in lines[0], out + err
    assert cli("train", *ARGS, data, *pop, "hydra.run.dir=e")[0] == 0
    for alpha in ("0", "0.5"):
        assert scalars(tmp_path / f"c/alpha={alpha}") == scalars(tmp_path / f"e/alpha={alpha}")


def test_a_meta_optimised_recipe_is_refused(cli, tmp_path, datasets):
    data = f"dataset.path={datasets['lunar_lander']}"
    args = ("train", "recipe=lunar_lander/spmo_mo", "profile=smoke", data)
    status, _, err = cli(*args, "population.alpha=[0,1]", "hydra.run.dir=pop")
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    assert "method.meta=true" in err and "recipe=lunar_lander/spmo" in err


def test_a_diverged_member_does_not_stop_the_others(cli, tmp_path, datasets):
    data = f"dataset.path={datasets['lunar_lander']}"
    # alpha = 1e38 overflows the loss (inf, then NaN): that member stops, the other trains
    args = (*ARGS, data, "+loss.allow_alpha_above_one=true", "population.alpha=[0.5,1e38]")
    status, _, err = cli("train", *args, "hydra.run.dir=pop")
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 3 and len(lines) == 1 and "1 of 2 members (alpha=1e+38" in lines[0], err
    good = json.loads((tmp_path / "pop/alpha=0.5/results.json").read_text())
    bad = json.loads((tmp_path / "pop/alpha=1e+38/results.json").read_text())
    assert good["divergence"]["diverged"] is False
    assert (
        bad["divergence"]["diverged"] is True
        and "NaN/inf in epoch 0" in bad["divergence"]["reason"]
    )
    assert len(rows(scalars(tmp_path / "pop/alpha=0.5")["val_meta.csv"])) == 2
    assert scalars(tmp_path / "pop/alpha=1e+38") == {}  # no epoch finished
    status, _, err = cli("train", tmp_path / "pop")  # finished, still diverged: still 3
    assert status == 3 and "training diverged" in err


def test_a_sweep_of_populations(cli, tmp_path, datasets):
    sweep = tmp_path / "sweep"
    status, _, err = cli(
        "sweep",
        *ARGS,
        f"dataset.path={datasets['lunar_lander']}",
        "train.epochs=1",
        "population.alpha=[0,1]",
        "seed=0,1",
        f"hydra.sweep.dir={sweep}",
    )
    assert status == 0, err
    runs = find_runs(sweep)
    assert sorted((r.seed, r.alpha) for r in runs) == [(0, 0.0), (0, 1.0), (1, 0.0), (1, 1.0)]
    parents = sorted(r.path.parent.name for r in runs)  # named by the sweep, then alpha=
    assert all("population.alpha=_0,1_" in p for p in parents)
    assert [p.rsplit(",seed=", 1)[1][0] for p in parents] == ["0", "0", "1", "1"]


def _killed(point, args, cwd):
    pid = spawn(point, [str(a) for a in args], cwd=cwd, env={"TORCHRL_BV_CACHE": f"{cwd}/cache"})
    _, status = os.waitpid(pid, 0)
    log = (Path(cwd) / "child.out").read_text() if (Path(cwd) / "child.out").exists() else ""
    return status, log


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="the kill harness (Linux)")
@pytest.mark.parametrize(
    "point",
    ["rename:last.pt:2", "csv-row:30", "half:results.json:2"],
    ids=["before renaming the second checkpoint", "in a CSV row", "between members' results"],
)
def test_a_killed_population_resumes_exactly(cli, tmp_path, datasets, point):
    data = f"dataset.path={datasets['lunar_lander']}"
    args = ("train", *ARGS, data, "train.epochs=3", "population.alpha=[0,1]")
    status, log = _killed("none", (*args, f"hydra.run.dir={tmp_path / 'unbroken'}"), tmp_path)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, log[-2000:]
    status, log = _killed(point, (*args, f"hydra.run.dir={tmp_path / 'run'}"), tmp_path)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == 9, log[-2000:]
    status, _, err = cli("train", tmp_path / "run")
    assert status == 0, err
    for alpha in ("0", "1"):
        unbroken, resumed = tmp_path / f"unbroken/alpha={alpha}", tmp_path / f"run/alpha={alpha}"
        assert scalars(resumed) == scalars(unbroken)
        a = json.loads((resumed / "results.json").read_text())
        b = json.loads((unbroken / "results.json").read_text())
        assert a["test"] == b["test"] and a["divergence"] == b["divergence"]
    assert not list((tmp_path / "run").rglob("*.tmp"))
