"""Shared fixtures of the CLI, recipe, sweep and report tests."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

# The models are small (100-unit layers): one intra-op thread is faster than two, and
# several CPU-bound tests or sweep workers sharing two cores would otherwise oversubscribe.
torch.set_num_threads(1)


def make_fake_run(
    run_dir: Path,
    *,
    env: str = "lunar_lander",
    label: str = "SPMO+MO",
    meta: bool = True,
    w: float | None = 0.5,
    horizon: int | None = None,
    seed: int = 0,
    scalars: dict[str, list[float]] | None = None,
    test: dict[str, float] | None = None,
    extra_cfg: dict | None = None,
) -> Path:
    """A run directory as ``torchrl-bv train`` writes it, logged with torchrl's CSVLogger."""
    from torchrl.record.loggers.csv import CSVLogger

    run_dir.mkdir(parents=True, exist_ok=True)
    if horizon is not None:
        meta_objective = {"_target_": "torchrl_bv.meta.OpenLoopNLL", "horizon": horizon}
    else:
        meta_objective = {"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": w}
    cfg = {
        "env": env,
        "method": {"name": label.split("+")[0].lower(), "label": label, "meta": meta},
        "seed": seed,
        "meta_objective": meta_objective,
        **(extra_cfg or {}),
    }
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
    logger = CSVLogger(exp_name="train", log_dir=str(run_dir / "logs"))
    for name, values in (scalars or {}).items():
        for epoch, value in enumerate(values):
            logger.log_scalar(name, value, step=epoch)
    for f in logger.experiment.files.values():
        f.close()
    if test is not None:
        (run_dir / "results.json").write_text(json.dumps({"test": test}))
    return run_dir


@pytest.fixture
def fake_run_factory():
    return make_fake_run


@pytest.fixture(scope="session")
def datasets(tmp_path_factory):
    """Tiny datasets of both environments, collected once per test session."""
    from torchrl_bv.data import collect_lunar_lander, collect_predator_prey

    root = tmp_path_factory.mktemp("datasets")
    return {
        "lunar_lander": collect_lunar_lander(
            root / "lunar_lander", size=1500, seed=0, num_envs=4, progress=False
        ),
        "predator_prey": collect_predator_prey(
            root / "predator_prey", size=300, seed=0, progress=False
        ),
    }


@pytest.fixture
def cli(tmp_path, monkeypatch, capsys):
    """Runs ``torchrl-bv`` in-process; returns (status, stdout, stderr)."""
    from torchrl_bv.cli import main

    monkeypatch.setenv("TORCHRL_BV_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)

    def run(*args):
        capsys.readouterr()
        status = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return status, out, err

    return run


@pytest.fixture
def compose_train():
    """``compose_train(*overrides, **kw)``: the train recipe composed by Hydra, as the CLI does."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from torchrl_bv.experiment.rundir import register_resolvers
    from torchrl_bv.experiment.schema import register_schemas

    register_schemas()
    register_resolvers()
    GlobalHydra.instance().clear()
    with initialize_config_module("torchrl_bv.recipes", version_base="1.3"):
        yield lambda *overrides, **kw: compose("train", overrides=list(overrides), **kw)
    GlobalHydra.instance().clear()
