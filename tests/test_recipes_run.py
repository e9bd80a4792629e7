"""Every recipe trains end to end (smoke profile) and leaves a complete run directory."""

import itertools
import json
import math

import pytest
from omegaconf import OmegaConf

from torchrl_bv.report import read_scalar_csv

ENVS = ("lunar_lander", "predator_prey")
METHODS = ("mean", "worst", "idmo", "spmo", "idmo_mo", "spmo_mo")
FIXED_ALPHA = {"mean": 0.0, "worst": 1.0, "idmo": 0.5, "spmo": 0.5}
TEST_KEYS = ("meta_objective", "nll_mean", "nll_worst", "open_loop_nll_h1", "open_loop_nll_h10")


def _scalars(run_dir):
    return {p.stem: read_scalar_csv(p) for p in (run_dir / "logs").rglob("scalars/*.csv")}


@pytest.mark.parametrize("env,method", list(itertools.product(ENVS, METHODS)))
def test_recipe_runs_end_to_end(cli, tmp_path, datasets, env, method):
    run_dir = tmp_path / "run"
    status, out, err = cli(
        "train",
        f"recipe={env}/{method}",
        "profile=smoke",
        f"dataset.path={datasets[env]}",
        f"hydra.run.dir={run_dir}",
    )
    assert status == 0, err
    cfg = OmegaConf.load(run_dir / "config.yaml")
    assert cfg.env == env and cfg.train.epochs == 2
    scalars = _scalars(run_dir)
    for name in (
        "alpha_mean",
        "train_nll_mean",
        "train_nll_worst",
        "val_meta",
        "val_nll_mean",
        "val_nll_worst",
    ):
        assert sorted(scalars[name]) == [0, 1], name
        assert all(math.isfinite(v) for v in scalars[name].values()), name
    for epoch in (0, 1):
        assert scalars["train_nll_worst"][epoch] >= scalars["train_nll_mean"][epoch]
        assert scalars["val_nll_worst"][epoch] >= scalars["val_nll_mean"][epoch]
    if method.endswith("_mo"):
        assert all(0.0 < a < 1.0 for a in scalars["alpha_sample"].values())
        assert set(scalars["winner_sample"].values()) <= {0.0, 1.0}
    else:
        assert "alpha_sample" not in scalars
        assert set(scalars["alpha_mean"].values()) == {FIXED_ALPHA[method]}
    assert any((run_dir / "checkpoints").iterdir())
    results = json.loads((run_dir / "results.json").read_text())
    assert sorted(results["test"]) == sorted(TEST_KEYS)
    assert all(math.isfinite(results["test"][k]) for k in TEST_KEYS)
    assert results["test"]["nll_worst"] >= results["test"]["nll_mean"]
    assert sum(results["split_sizes"].values()) == len(
        __import__("torchrl_bv.data", fromlist=["x"]).load_dataset(datasets[env])
    )


@pytest.mark.parametrize(
    "method,target,fingerprint",
    [
        ("idmo_mo", "torch.optim.Adam", "torch.optim.adam.Adam"),
        ("mean", "torch.optim.Rprop", "torch.optim.rprop.Rprop"),  # not element-wise: fixed alpha
    ],
)
def test_optimizer_swapped_from_the_command_line(
    cli, tmp_path, datasets, method, target, fingerprint
):
    import torch

    from torchrl_bv.trainers import CHECKPOINT_NAME

    run_dir = tmp_path / "run"
    args = (
        "train",
        f"recipe=lunar_lander/{method}",
        "profile=smoke",
        f"dataset.path={datasets['lunar_lander']}",
    )
    status, _, err = cli(*args, f"optimizer._target_={target}", f"hydra.run.dir={run_dir}")
    assert status == 0, err
    assert OmegaConf.load(run_dir / "config.yaml").optimizer._target_ == target
    results = json.loads((run_dir / "results.json").read_text())
    assert all(math.isfinite(results["test"][k]) for k in TEST_KEYS)
    checkpoint = torch.load(run_dir / "checkpoints" / CHECKPOINT_NAME, weights_only=True)
    assert checkpoint["fingerprint"]["optimizer"] == fingerprint
    # The same run with the default t-Adam trains another model.
    status, _, err = cli(*args, f"hydra.run.dir={tmp_path / 'tadam'}")
    assert status == 0, err
    tadam = json.loads((tmp_path / "tadam" / "results.json").read_text())
    assert tadam["test"]["nll_mean"] != results["test"]["nll_mean"]


def test_per_agent_k_samples_and_rounds_through_the_cli(cli, tmp_path, datasets):
    run_dir = tmp_path / "run"
    status, _, err = cli(
        "train",
        "recipe=predator_prey/spmo_mo",
        "profile=smoke",
        f"dataset.path={datasets['predator_prey']}",
        "meta.per_agent=true",
        "meta.num_samples=2",
        "meta.meta_every=2",
        f"hydra.run.dir={run_dir}",
    )
    assert status == 0, err
    scalars = _scalars(run_dir)
    for name in ("alpha_adversary_0", "alpha_adversary_2", "alpha_agent_0"):
        assert sorted(scalars[f"{name}_mean"]) == [0, 1], name
    assert all(v > 1 for v in scalars["meta_rounds"].values())
    # with 4 agents and several rounds, the share of decisions won by a sample is a fraction
    assert all(0.0 <= v <= 1.0 for v in scalars["winner_sample"].values())
    status, _, err = cli(
        "train",
        "recipe=predator_prey/spmo_mo",
        "profile=smoke",
        f"dataset.path={datasets['predator_prey']}",
        "meta.num_samples=0",
        f"hydra.run.dir={tmp_path / 'bad'}",
    )
    assert status == 2 and "num_samples" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "env,method,names,extra",
    [
        ("lunar_lander", "cvar", None, ()),
        ("lunar_lander", "cvar_mo", ["q"], ()),
        ("predator_prey", "cvar_mo", ["q"], ()),
        ("lunar_lander", "cvar_idmo_mo", ["alpha", "q"], ()),
        # without meta.policy.ranges the policy takes the loss's own coefficient
        ("lunar_lander", "cvar_mo", ["q"], ("~meta.policy.ranges",)),
        # per agent: one q per agent, replacing the recipe's single q
        ("predator_prey", "cvar_mo", ["q_adversary_0", "q_agent_0"], ("meta.per_agent=true",)),
    ],
)
def test_cvar_recipes_train_with_a_fixed_or_meta_optimised_level(
    cli, tmp_path, datasets, env, method, names, extra
):
    run_dir = tmp_path / "run"
    status, _, err = cli(
        "train",
        f"recipe={env}/{method}",
        "profile=smoke",
        f"dataset.path={datasets[env]}",
        f"hydra.run.dir={run_dir}",
        *extra,
    )
    assert status == 0, err
    scalars = _scalars(run_dir)
    if names is None:  # fixed level: logged as the loss's coefficient, never sampled
        assert list(scalars["q_mean"].values()) == pytest.approx([0.1, 0.1])
        assert "q_sample" not in scalars
    else:
        for name in names:
            assert sorted(scalars[f"{name}_sample"]) == [0, 1], name
            assert all(0.0 < v < 1.0 for v in scalars[f"{name}_sample"].values()), name
        assert ("alpha_sample" in scalars) == ("alpha" in names)
        assert ("q_sample" in scalars) == ("q" in names)  # per agent replaces the single q
    results = json.loads((run_dir / "results.json").read_text())
    assert all(math.isfinite(results["test"][k]) for k in TEST_KEYS)
