"""``torchrl-bv sweep``'s own help, Hydra's help and the launchers that need a plugin."""

import pytest

import torchrl_bv.cli as cli_module


def test_sweep_help_is_the_sweeps(cli):
    status, out, err = cli("sweep", "--help")
    assert status == 0, err
    first = out.splitlines()[0]
    assert first.startswith("torchrl-bv sweep: a Hydra multirun"), first
    assert "torchrl-bv train:" not in out
    assert "== Configuration groups ==" in out and "study: " in out  # Hydra's template
    assert "resume: true" in out  # the composed config of every run of the sweep
    assert "hydra/launcher=local" in out and "ray.init.address" in out


def test_train_help_is_unchanged(cli):
    status, out, err = cli("train", "--help")
    assert status == 0, err
    assert out.startswith("torchrl-bv train: one world-model training run")


def test_sweep_hydra_help(cli):
    status, out, err = cli("sweep", "--hydra-help")
    assert status == 0, err
    assert "Key 'resume' is not in struct" not in err
    assert out.startswith("Hydra (") and "== Flags ==" in out and "hydra/launcher:" in out


def test_flags_after_overrides_and_overrides_after_flags(cli):
    status, out, err = cli("sweep", "--cfg", "job", "seed=4")
    assert status == 0, err
    assert "seed: 4" in out and "resume: true" in out
    status, out, err = cli("sweep", "seed=5", "--cfg", "job")
    assert status == 0, err
    assert "seed: 5" in out


@pytest.mark.parametrize(
    "launcher,install",
    [("ray", "torchrl_bv[ray]"), ("ray_local", "torchrl_bv[ray]"), ("slurm", "torchrl_bv[slurm]")],
)
def test_a_launcher_without_its_plugin_is_one_line(cli, monkeypatch, launcher, install):
    real = cli_module.has_module
    monkeypatch.setattr(
        cli_module, "has_module", lambda name: False if "launcher" in name else real(name)
    )
    status, _, err = cli("sweep", f"hydra/launcher={launcher}", "seed=0,1")
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2 and len(lines) == 1, err
    assert f"launcher {launcher!r} is not installed: pip install '{install}'" in lines[0]
