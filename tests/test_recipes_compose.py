"""The recipes compose, build their components and read like the reference setup."""

import itertools

import pytest
import torch

from torchrl_bv.experiment.build import build
from torchrl_bv.recipes import RECIPES_DIR

ENVS = ("lunar_lander", "predator_prey")
METHODS = ("mean", "worst", "idmo", "spmo", "idmo_mo", "spmo_mo", "cvar", "cvar_mo", "cvar_idmo_mo")
LOSSES = {
    "cvar": "CVaRNLLLoss",
    "cvar_mo": "CVaRNLLLoss",
    "cvar_idmo_mo": "CVaRIDMOLoss",
    "mean": "MeanNLLLoss",
    "worst": "WorstNLLLoss",
    "idmo": "IDMOLoss",
    "spmo": "SPMOLoss",
    "idmo_mo": "IDMOLoss",
    "spmo_mo": "SPMOLoss",
}


def test_defaults_are_the_reference_setup(compose_train):
    cfg = compose_train()
    assert cfg.env == "lunar_lander" and cfg.method.label == "SPMO+MO" and cfg.method.meta
    assert cfg.train.epochs == 200 and cfg.train.batch_size == 64
    assert cfg.optimizer._target_ == "torchrl_bv.optim.TAdam" and cfg.optimizer.lr == 1e-4
    assert cfg.meta.optimizer._target_ == "torchrl_bv.optim.TAdam" and cfg.meta.optimizer.lr == 1e-4
    assert cfg.loss.beta == 1e-4
    assert list(cfg.model.hidden_sizes) == [100, 100, 100]
    assert cfg.model.activation_class.path == "torch.nn.ReLU"
    assert list(cfg.split.fractions) == [0.7, 0.21, 0.09] and cfg.split.by == "episode"
    assert cfg.dataset.size == 70394
    assert compose_train("recipe=predator_prey/mean").dataset.size == 30000


@pytest.mark.parametrize("env,method", list(itertools.product(ENVS, METHODS)))
def test_every_recipe_builds_its_components(compose_train, env, method):
    cfg = compose_train(f"recipe={env}/{method}", "profile=smoke")
    assert cfg.env == env
    assert cfg.method.meta == method.endswith("_mo")
    assert cfg.loss._target_.endswith(LOSSES[method])
    model = build("model", cfg.model)
    loss = build("loss", cfg.loss, model)
    subs = model.submodels()
    assert [m.net.hidden_sizes for m in subs] == [(100, 100, 100)] * len(subs)
    assert [m.n_agents for m in subs] == ([None] if env == "lunar_lander" else [3, 1])
    assert cfg.optimizer.lr == 1e-4 and loss.world_model is model
    assert cfg.train.epochs == 2
    if cfg.method.meta:
        policy = build("meta.policy", cfg.meta.policy)
        assert all(0.0 < float(m) < 1.0 for m in policy.mean().detach())
        assert set(policy.names) <= set(loss.coefficients)


def test_every_recipe_file_is_listed():
    found = sorted(
        str(p.relative_to(RECIPES_DIR / "recipe").with_suffix(""))
        for p in (RECIPES_DIR / "recipe").rglob("*.yaml")
    )
    assert found == sorted(f"{e}/{m}" for e in ENVS for m in METHODS)


def test_components_swap_from_the_command_line(compose_train):
    cfg = compose_train("model.hidden_sizes=[16,16]", "model.activation_class.path=torch.nn.Tanh")
    model = build("model", cfg.model)
    assert model.net.hidden_sizes == (16, 16)
    assert isinstance(model.net.activations[0], torch.nn.Tanh)
    cfg = compose_train(
        "recipe=lunar_lander/idmo",
        "loss._target_=torchrl_bv.objectives.SPMOLoss",
        "+loss.beta=0.01",
    )
    loss = build("loss", cfg.loss, build("model", cfg.model))
    assert type(loss).__name__ == "SPMOLoss" and float(loss.beta) == pytest.approx(0.01)


def test_meta_objective_group(compose_train):
    cfg = compose_train("meta_objective=open_loop", "meta_objective.horizon=10")
    mo = build("meta_objective", cfg.meta_objective)
    assert type(mo).__name__ == "OpenLoopNLL" and mo.horizon == 10
    assert mo.shift == "utopia"  # the paper's eq. 18 by default
    mo = build("meta_objective", compose_train("meta_objective.w=0.25").meta_objective)
    assert type(mo).__name__ == "WeightedMeanWorst" and mo.w == 0.25 and mo.shift == "utopia"
    for group in ("weighted", "open_loop"):
        cfg = compose_train(f"meta_objective={group}", "meta_objective.shift=none")
        assert build("meta_objective", cfg.meta_objective).shift == "none"


def test_open_loop_error_recipe_builds_as_meta_objective_and_tracked_objective(compose_train):
    cfg = compose_train("meta_objective=open_loop_error", "meta_objective.horizon=3")
    mo = build("meta_objective", cfg.meta_objective)
    assert repr(mo) == "OpenLoopError(horizon=3, num_sequences=256)"
    tracked = "+val_objectives.err={_target_:torchrl_bv.meta.OpenLoopError,horizon:2}"
    node = compose_train(tracked).val_objectives.err
    assert build("val_objectives.err", node).horizon == 2


def test_reference_study_grids(compose_train):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    params = compose_train(
        "study=lunar_lander_weighted", return_hydra_config=True
    ).hydra.sweeper.params
    parser = OverridesParser.create()
    grid = {k: list(parser.parse_override(f"{k}={v}").sweep_iterator()) for k, v in params.items()}
    assert [float(w) for w in grid["meta_objective.w"]] == pytest.approx(
        [0.05 * i for i in range(21)]
    )
    assert grid["seed"] == list(range(10))
    assert grid["recipe"] == ["lunar_lander/idmo_mo", "lunar_lander/spmo_mo"]
    params = compose_train(
        "study=predator_prey_open_loop", return_hydra_config=True
    ).hydra.sweeper.params
    grid = {k: list(parser.parse_override(f"{k}={v}").sweep_iterator()) for k, v in params.items()}
    assert grid["meta_objective.horizon"] == [1, 10] and len(grid["recipe"]) == 4


@pytest.mark.parametrize(
    "launcher,plugin,target",
    [
        ("local", "hydra_plugins.hydra_joblib_launcher", "JoblibLauncher"),
        ("ray_local", "hydra_plugins.hydra_ray_launcher", "RayLauncher"),
        ("slurm", "hydra_plugins.hydra_submitit_launcher", "SlurmLauncher"),
    ],
)
def test_launcher_configs_compose(compose_train, launcher, plugin, target):
    from torchrl_bv.cli import has_module

    if not has_module(plugin):
        pytest.skip(f"{plugin} is not installed")
    cfg = compose_train(f"hydra/launcher={launcher}", return_hydra_config=True).hydra.launcher
    assert cfg._target_.endswith(target)
    if launcher == "ray_local":
        assert cfg.ray.init._node_ip_address == "127.0.0.1"
        assert cfg.ray.remote.num_cpus == 1
    if launcher == "slurm":
        assert cfg.timeout_min == 120 and cfg.cpus_per_task == 1 and cfg.gpus_per_node == 0


def test_recipes_are_package_data():
    """A non-editable install must ship the YAML files (pyproject package-data)."""
    from pathlib import Path

    pyproject = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    section = pyproject.split("[tool.setuptools.package-data]", 1)[1].split("\n[", 1)[0]
    assert '"recipes/**/*.yaml"' in section
