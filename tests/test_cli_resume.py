"""A killed run continues from its checkpoint and ends exactly where an unbroken run ends."""

import json

import pytest
from omegaconf import OmegaConf

from torchrl_bv.meta import TwinMetaOptimizer
from torchrl_bv.report import read_scalar_csv

ARGS = ("recipe=lunar_lander/spmo_mo", "profile=smoke", "train.epochs=3")


@pytest.fixture
def interrupt_at_epoch(monkeypatch):
    def arm(epoch):
        original = TwinMetaOptimizer.train_epoch

        def train_epoch(self, *args, **kwargs):
            if self.epoch == epoch:
                raise KeyboardInterrupt
            return original(self, *args, **kwargs)

        monkeypatch.setattr(TwinMetaOptimizer, "train_epoch", train_epoch)
        return lambda: monkeypatch.setattr(TwinMetaOptimizer, "train_epoch", original)

    return arm


def test_resume_after_kill_matches_unbroken_run(cli, tmp_path, datasets, interrupt_at_epoch):
    data = f"dataset.path={datasets['lunar_lander']}"
    status, _, err = cli("train", *ARGS, data, f"hydra.run.dir={tmp_path / 'unbroken'}")
    assert status == 0, err
    unbroken = json.loads((tmp_path / "unbroken" / "results.json").read_text())

    run_dir = tmp_path / "killed"
    disarm = interrupt_at_epoch(2)
    status, _, err = cli("train", *ARGS, data, f"hydra.run.dir={run_dir}")
    assert status == 130 and "resume=true" in err
    assert not (run_dir / "results.json").exists()  # does not look finished
    assert (run_dir / "config.yaml").is_file() and any((run_dir / "checkpoints").iterdir())
    assert sorted(read_scalar_csv(run_dir / "logs/train/scalars/alpha_mean.csv")) == [0, 1]

    status, _, err = cli("train", *ARGS, data, f"hydra.run.dir={run_dir}")
    assert status == 2 and "resume=true" in err  # refuses to start over silently
    disarm()
    status, _, err = cli("train", str(run_dir))  # resume from the run directory
    assert status == 0, err
    resumed = json.loads((run_dir / "results.json").read_text())
    assert resumed["test"] == unbroken["test"]
    for name in ("alpha_mean", "alpha_sample", "val_meta"):
        a = read_scalar_csv(run_dir / f"logs/train/scalars/{name}.csv")
        b = read_scalar_csv(tmp_path / "unbroken" / f"logs/train/scalars/{name}.csv")
        assert a == b, name

    status, out, err = cli("train", *ARGS, data, f"hydra.run.dir={run_dir}", "resume=true")
    assert status == 0 and "already finished" in out + err
    status, _, err = cli("train", *ARGS, data, f"hydra.run.dir={run_dir}")
    assert status == 2 and "holds a finished run" in err


def test_resume_refuses_a_changed_config(cli, tmp_path, datasets, interrupt_at_epoch):
    run_dir = tmp_path / "run"
    interrupt_at_epoch(1)
    data = f"dataset.path={datasets['lunar_lander']}"
    assert cli("train", *ARGS, data, f"hydra.run.dir={run_dir}")[0] == 130
    status, _, err = cli("train", *ARGS, data, f"hydra.run.dir={run_dir}", "resume=true", "seed=5")
    assert status == 2
    assert "cannot resume, seed was 0 and is now 5" in err
    assert OmegaConf.load(run_dir / "config.yaml").seed == 0
    assert "seed=5" not in (run_dir / ".hydra" / "overrides.yaml").read_text()  # record kept


def _csv_files(run_dir):
    folder = run_dir / "logs" / "train" / "scalars"
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.csv"))}


def test_extending_a_finished_run_ends_like_the_longer_run(
    cli, tmp_path, datasets, interrupt_at_epoch
):
    data = f"dataset.path={datasets['lunar_lander']}"
    six = ("recipe=lunar_lander/spmo_mo", "profile=smoke", "train.epochs=6", data)
    status, _, err = cli("train", *six, f"hydra.run.dir={tmp_path / 'six'}")
    assert status == 0, err
    longer = json.loads((tmp_path / "six" / "results.json").read_text())

    run_dir = tmp_path / "three"
    status, _, err = cli("train", *ARGS, data, f"hydra.run.dir={run_dir}")
    assert status == 0, err
    status, _, err = cli("train", *ARGS, data, f"hydra.run.dir={run_dir}")
    assert status == 2 and "train.epochs=N" in err  # the refusal names the extension
    status, _, err = cli("train", run_dir, "train.epochs=2")
    assert status == 2 and "train.epochs was 3 and is now 2" in err and "not shortened" in err

    disarm = interrupt_at_epoch(4)  # the extension is killed during its second epoch
    status, _, err = cli("train", run_dir, "train.epochs=6")
    assert status == 130, err
    assert not (run_dir / "results.json").exists()  # no longer looks finished (3 epochs)
    saved = OmegaConf.load(run_dir / "config.yaml")
    assert saved.train.epochs == 6
    assert OmegaConf.to_container(saved.continued) == [{"from_epochs": 3, "to_epochs": 6}]
    disarm()
    status, _, err = cli("train", run_dir)  # the recorded overrides now ask for 6 epochs
    assert status == 0, err

    extended = json.loads((run_dir / "results.json").read_text())
    assert _csv_files(run_dir) == _csv_files(tmp_path / "six")  # bitwise
    for key in ("test", "divergence", "final_hyperparameters", "epochs", "split_sizes"):
        assert extended[key] == longer[key], key
    assert extended["continued"] == [{"from_epochs": 3, "to_epochs": 6}]
    assert "continued" not in longer
    status, out, err = cli("train", run_dir)
    assert status == 0 and "already finished" in out + err
