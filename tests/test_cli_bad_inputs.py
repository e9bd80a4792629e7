"""Damaged run directories and datasets, odd values and odd paths: one line each, status 2."""

import json
import os
import shutil

import numpy as np
import pytest
import torch
from _kill_at import spawn
from tensordict import TensorDict

from torchrl_bv.data import load_dataset
from torchrl_bv.data.storage import METADATA_FILE, content_checksum
from torchrl_bv.meta import TwinMetaOptimizer

ARGS = ("recipe=lunar_lander/spmo_mo", "profile=smoke", "train.epochs=3")


def one_line(status, err, *needles):
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2 and len(lines) == 1 and "Traceback" not in err, (status, err)
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def stopped_run(cli, tmp_path, datasets, monkeypatch):
    """A run stopped (Ctrl-C) after 2 of 3 epochs, in a directory given by `hydra.run.dir`."""

    def make(*extra):
        original = TwinMetaOptimizer.train_epoch

        def train_epoch(self, *args, **kwargs):
            if self.epoch == 2:
                raise KeyboardInterrupt
            return original(self, *args, **kwargs)

        monkeypatch.setattr(TwinMetaOptimizer, "train_epoch", train_epoch)
        args = (*ARGS, f"dataset.path={datasets['lunar_lander']}", *extra)
        status, _, err = cli("train", *args)
        assert status == 130 and "resume=true" in err, err
        monkeypatch.setattr(TwinMetaOptimizer, "train_epoch", original)
        return args

    return make


def test_train_run_dir_with_equal_signs_in_its_name(cli, tmp_path, stopped_run):
    stopped_run("seed=3")  # auto-named: runs/lunar_lander/spmo_mo/dataset.path=...,seed=3,...
    (run_dir,) = [
        p.parent for p in (tmp_path / "runs").rglob("config.yaml") if ".hydra" not in p.parts
    ]
    assert "=" in run_dir.name and "," in run_dir.name
    mistyped = run_dir.parent / run_dir.name.replace("seed=3", "seed=4")
    status, _, err = cli("train", mistyped.relative_to(tmp_path))
    one_line(status, err, f"{mistyped.relative_to(tmp_path)}: not a torchrl-bv run directory")
    status, _, err = cli("train", run_dir.relative_to(tmp_path))
    assert status == 0, err
    assert json.loads((run_dir / "results.json").read_text())["seed"] == 3


@pytest.mark.parametrize(
    "damage,needles",
    [
        ("no_trainer", ["last.pt: damaged checkpoint, it lacks its 'trainer' entry"]),
        ("truncated", ["last.pt: not a readable checkpoint"]),
        ("bad_epoch", ["last.pt: damaged checkpoint"]),
        ("bad_state", ["last.pt: damaged checkpoint, its state does not fit this run"]),
        ("config_yaml", ["config.yaml: not readable YAML"]),
        ("config_list", ["config.yaml: expected a mapping of the run's settings, got ListConfig"]),
        ("overrides_yaml", ["overrides.yaml: not a readable list of overrides"]),
    ],
)
def test_damaged_run_directory(cli, tmp_path, stopped_run, damage, needles):
    args = stopped_run("hydra.run.dir=run")
    run = tmp_path / "run"
    ckpt = run / "checkpoints" / "last.pt"
    state = torch.load(ckpt, weights_only=True)
    if damage == "no_trainer":
        del state["trainer"]
        torch.save(state, ckpt)
    elif damage == "truncated":
        ckpt.write_bytes(ckpt.read_bytes()[:1000])
    elif damage == "bad_epoch":
        state["epoch"] = 7
        torch.save(state, ckpt)
    elif damage == "bad_state":
        state["trainer"] = {"nothing": torch.zeros(1)}
        torch.save(state, ckpt)
    elif damage == "config_yaml":
        (run / "config.yaml").write_text("seed: [0\nenv: : :\n")
    elif damage == "config_list":
        (run / "config.yaml").write_text("- seed\n")
    elif damage == "overrides_yaml":
        (run / ".hydra" / "overrides.yaml").write_text("- [oops\n")
    if damage == "overrides_yaml":
        status, _, err = cli("train", run)
    else:
        status, _, err = cli("train", *args, "resume=true")
    one_line(status, err, *needles)
    assert not (run / "results.json").exists()


def test_disk_full_while_checkpointing(cli, tmp_path, datasets):
    args = [*ARGS, f"dataset.path={datasets['lunar_lander']}", "hydra.run.dir=run"]
    pid = spawn("fsize:100000", ["train", *args], cwd=tmp_path, env={})
    _, status = os.waitpid(pid, 0)
    err = (tmp_path / "child.out").read_text()
    assert os.WIFEXITED(status), err
    one_line(os.WEXITSTATUS(status), err, "run/checkpoints/last.pt: File too large.")
    assert os.listdir(tmp_path / "run" / "checkpoints") == []  # the temporary file is gone
    status, _, err = cli("train", *args, "resume=true")  # space is back: the run goes on
    assert status == 0, err


def _edited_dataset(src, dst, edit):
    shutil.copytree(src, dst)
    meta = json.loads((dst / METADATA_FILE).read_text())
    edit(dst, meta)
    (dst / METADATA_FILE).write_text(json.dumps(meta))
    return dst


def _outlier(path, meta):
    obs = np.memmap(path / "tensors" / "observation.memmap", dtype=np.float32, mode="r+")
    obs[40] = 3e38
    obs.flush()
    del obs
    meta["checksum"] = content_checksum(TensorDict.load_memmap(path / "tensors"))


@pytest.mark.parametrize(
    "edit,needles",
    [
        (_outlier, ["'observation' holds 1 value(s) beyond +-1e+18", "first at index 5"]),
        (lambda p, m: m.update(seed="zero"), ["metadata.json: seed: expected an integer"]),
        (
            lambda p, m: m.update(num_episodes="many"),
            ["metadata.json: num_episodes: expected an integer, got 'many'"],
        ),
        (lambda p, m: m.update(size=0), ["holds no transitions", "empty dataset"]),
        (
            lambda p, m: m.update(env_kwargs=[1]),
            ["metadata.json: env_kwargs: expected a JSON object"],
        ),
    ],
)
def test_damaged_dataset(cli, tmp_path, datasets, edit, needles):
    bad = _edited_dataset(datasets["lunar_lander"], tmp_path / "bad", edit)
    status, _, err = cli("train", *ARGS, f"dataset.path={bad}", f"hydra.run.dir={tmp_path / 'run'}")
    one_line(status, err, str(bad), *needles)
    assert not (tmp_path / "run").exists()


def test_save_dataset_refuses_empty_data(tmp_path, datasets):
    from torchrl_bv.data import save_dataset
    from torchrl_bv.data.errors import DatasetValueError

    ds = load_dataset(datasets["predator_prey"])
    with pytest.raises(DatasetValueError, match="no transitions to save"):
        save_dataset(ds.data[:0], tmp_path / "empty", metadata=ds.metadata)
    assert not (tmp_path / "empty").exists()


@pytest.mark.parametrize(
    "args,needles",
    [
        (["seed=99999999999999999999"], ["seed: expected an integer in [0, 2**64 - 1]"]),
        (["seed=-1"], ["seed: expected an integer in [0, 2**64 - 1]", "got -1"]),
        (["split.seed=18446744073709551616"], ["split.seed: expected an integer in [0, 2**64"]),
        (["dataset.seed=-3"], ["dataset.seed: expected an integer in [0, 2**64 - 1]"]),
        (["threads=-1"], ["threads: expected an integer >= 0, got -1."]),
        (["meta.warmup_epochs=-1"], ["meta.warmup_epochs: expected an integer >= 0, got -1."]),
        (["meta.entropy_coef=-1"], ["meta.entropy_coef: expected a finite number >= 0"]),
        (["optimizer.lr=inf"], ["optimizer.lr: expected a finite number >= 0, got inf."]),
        (["dataset.num_envs=0"], ["dataset.num_envs: expected an integer >= 1, got 0."]),
        (
            ["dataset.path=null", "dataset.cache_dir=/proc/no/cache"],
            ["dataset.cache_dir=/proc/no/cache: cannot create /proc/no/cache"],
        ),
        (["split.fractions=[1.0,0.0,0.0]"], ["split.fractions: expected 3 shares", "each > 0"]),
        (["split.fractions=[0.5,0.5,0.0]"], ["split.fractions: expected 3 shares"]),
        (["split.fractions=[0.9,0.1]"], ["split.fractions: expected 3 shares"]),
        (["split.fractions=[2,-1,0]"], ["split.fractions: expected 3 shares"]),
        (["split.fractions=[0.5,0.3,0.3]"], ["split.fractions: expected 3 shares", "together 1"]),
        (
            ["split.by=transition", "split.fractions=[0.9998,0.0001,0.0001]"],
            ["split.fractions=[0.9998, 0.0001, 0.0001]: the validation split", "is empty"],
        ),
    ],
)
def test_bad_values_leave_no_run_directory(cli, tmp_path, datasets, args, needles):
    status, _, err = cli(
        "train", *ARGS, f"dataset.path={datasets['lunar_lander']}", *args, "hydra.run.dir=run"
    )
    one_line(status, err, *needles)
    assert not (tmp_path / "run").exists()


def test_collect_seed_and_interrupt(cli, tmp_path, monkeypatch):
    status, _, err = cli("collect", "predator_prey", "--seed", "-1", "--out", "pp")
    one_line(status, err, "seed: expected an integer in [0, 2**64 - 1]", "got -1")

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("torchrl_bv.experiment.collect.collect_dataset", interrupted)
    status, _, err = cli("collect", "predator_prey", "--out", "pp", "--size", "30")
    assert status == 130
    assert "no dataset was written" in err and "resume" not in err and "epoch" not in err
    assert sorted(p.name for p in tmp_path.iterdir() if "pp" in p.name) == [".pp.lock"]


@pytest.mark.parametrize(
    "args,needles",
    [
        (["dataset.path=/data/my runs#1"], ["""'dataset.path="/data/my runs#1"'"""]),
        (["dataset.path=/data/bob's data"], ['''"dataset.path='/data/bob\\'s data'"''']),
        (["dataset.path=/data/é b"], ["""'dataset.path="/data/é b"'"""]),
        (["dataset.path=/data/a;b"], ["""'dataset.path="/data/a;b"'"""]),
        (["dataset.path=/data/my", "runs"], ["'runs' is not a key=value override", "quoted"]),
    ],
)
def test_unquoted_values_explain_the_quoting(cli, args, needles):
    status, _, err = cli("train", *args)
    one_line(status, err, *needles)


def test_suggested_quoting_works(cli, tmp_path, datasets):
    odd = tmp_path / "bob's data #1"
    shutil.copytree(datasets["predator_prey"], odd)
    status, _, err = cli("train", f"dataset.path={odd}")
    line = one_line(status, err)
    suggestion = line.rsplit(": ", 1)[1]
    import shlex

    (override,) = shlex.split(suggestion)
    status, _, err = cli(
        "train", "recipe=predator_prey/mean", "profile=smoke", override, "hydra.run.dir=run"
    )
    assert status == 0, err
    assert json.loads((tmp_path / "run" / "results.json").read_text())["dataset"] == str(odd)
