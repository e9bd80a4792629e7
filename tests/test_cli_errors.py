"""Every user error through the CLI: one line on stderr, status 2, nothing left behind."""

import pytest

from torchrl_bv.cli import main


def _one_line_error(status, err, *needles):
    assert status == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize(
    "args,needles",
    [
        (
            ["recipe=lunar_lander/fancy"],
            ["unknown recipe 'lunar_lander/fancy'", "lunar_lander/spmo_mo"],
        ),
        (["recipe=mars/mean"], ["unknown recipe 'mars/mean'"]),
        (
            ["meta_objective=median"],
            ["unknown meta_objective 'median'", "open_loop, open_loop_error, weighted"],
        ),
        (
            ["train.epoch=3"],
            ["Could not override 'train.epoch'", "Key 'epoch' not in 'TrainConfig'"],
        ),
        (["nonsense=3"], ["Could not override 'nonsense'"]),
        (["train.epochs=ten"], ["train.epochs", "'ten'", "could not be converted to Integer"]),
        (["seed=1.5"], ["seed", "could not be converted to Integer"]),
        (["meta_objective.w=1.5"], ["meta_objective.w: expected a number in [0, 1], got 1.5."]),
        (["meta_objective.w=-0.1"], ["meta_objective.w: expected a number in [0, 1], got -0.1."]),
        (
            ["meta_objective.w=heavy"],
            ["meta_objective.w: expected a number in [0, 1], got 'heavy'."],
        ),
        (
            ["meta_objective=open_loop", "meta_objective.horizon=-1"],
            ["meta_objective.horizon: expected an integer >= 1"],
        ),
        (
            ["meta_objective=open_loop", "meta_objective.horizon=0"],
            ["meta_objective.horizon: expected an integer >= 1, got 0."],
        ),
        (
            ["meta_objective.shift=min"],
            ["meta_objective.shift: expected one of utopia, none, got 'min'."],
        ),
        (["eval.horizons=[0,10]"], ["eval.horizons: expected integers >= 1, got [0, 10]."]),
        (["train.batch_size=0"], ["train.batch_size: expected an integer >= 1, got 0."]),
        (["split.by=day"], ["split.by: expected one of episode, transition, got 'day'."]),
        (["meta.num_samples=0"], ["meta.num_samples: expected an integer >= 1, got 0."]),
        (["meta.meta_every=-1"], ["meta.meta_every: expected an integer >= 1, got -1."]),
        (["meta.per_agent=maybe"], ["meta.per_agent", "not a valid bool"]),
    ],
)
def test_config_errors(cli, tmp_path, args, needles):
    run_dir = tmp_path / "run"
    status, _, err = cli("train", *args, f"hydra.run.dir={run_dir}")
    _one_line_error(status, err, *needles)
    assert not run_dir.exists()  # nothing half-written


def test_tracked_horizon_longer_than_every_validation_episode(cli, tmp_path, datasets):
    run_dir = tmp_path / "run"
    status, _, err = cli(
        "train",
        "recipe=predator_prey/spmo",
        "profile=smoke",
        f"dataset.path={datasets['predator_prey']}",
        "+val_objectives.h40._target_=torchrl_bv.meta.OpenLoopNLL",
        "+val_objectives.h40.horizon=40",
        f"hydra.run.dir={run_dir}",
    )
    _one_line_error(
        status, err, "val_objectives.h40.horizon=40 is longer than every validation episode"
    )
    assert not run_dir.exists()


def test_horizon_longer_than_every_validation_episode(cli, tmp_path, datasets):
    run_dir = tmp_path / "run"
    status, _, err = cli(
        "train",
        "recipe=predator_prey/spmo_mo",
        "profile=smoke",
        f"dataset.path={datasets['predator_prey']}",
        "meta_objective=open_loop",
        "meta_objective.horizon=40",
        f"hydra.run.dir={run_dir}",
    )
    _one_line_error(
        status, err, "meta_objective.horizon=40 is longer than every validation episode", "needs 40"
    )
    assert not run_dir.exists()


def test_dataset_of_the_wrong_environment(cli, tmp_path, datasets):
    run_dir = tmp_path / "run"
    status, _, err = cli(
        "train",
        "recipe=lunar_lander/mean",
        "profile=smoke",
        f"dataset.path={datasets['predator_prey']}",
        f"hydra.run.dir={run_dir}",
    )
    line = _one_line_error(
        status, err, str(datasets["predator_prey"]), "predator_prey", "lunar_lander"
    )
    assert "requested" in line
    assert not run_dir.exists()


def test_bad_component_is_named(cli, tmp_path, datasets):
    run_dir = tmp_path / "run"
    status, _, err = cli(
        "train",
        "recipe=lunar_lander/mean",
        "profile=smoke",
        f"dataset.path={datasets['lunar_lander']}",
        "model.hidden_sizes=[0]",
        f"hydra.run.dir={run_dir}",
    )
    _one_line_error(
        status, err, "model: cannot build 'torchrl_bv.modules.GaussianWorldModel'", "hidden_sizes"
    )
    assert not run_dir.exists()


def test_command_and_collect_errors(cli, tmp_path, datasets):
    status, _, err = cli("fly")
    _one_line_error(status, err, "unknown command 'fly'")
    status, _, err = cli("collect", "mars")
    _one_line_error(status, err, "unknown environment 'mars'")
    status, _, err = cli("collect", "lunar_lander", f"out={datasets['lunar_lander']}")
    _one_line_error(status, err, "already exists")
    status, _, err = cli("collect", "predator_prey", "operator=keyboard", f"out={tmp_path / 'x'}")
    _one_line_error(
        status, err, "operator: expected one of scripted for predator_prey", "'keyboard'"
    )
    status, _, err = cli("collect", "lunar_lander", "size=many")
    _one_line_error(status, err, "size", "could not be converted to Integer")
    status, _, err = cli("train", str(tmp_path / "no_run_here"))
    _one_line_error(status, err, "not a torchrl-bv run directory")
    assert not (tmp_path / "x").exists()


def test_help_and_version(capsys):
    assert main([]) == 2
    assert "usage: torchrl-bv" in capsys.readouterr().out
    assert main(["--help"]) == 0
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip().endswith("torchrl-bv 0.1.0")


def test_unknown_launcher(cli):
    status, _, err = cli("sweep", "hydra/launcher=cloud9", "seed=0,1")
    _one_line_error(status, err, "unknown launcher 'cloud9'", "ray_local", "slurm")


def test_missing_dataset_path_is_refused_not_collected(cli, tmp_path):
    missing = tmp_path / "typo" / "ll"
    status, _, err = cli(
        "train", "recipe=lunar_lander/mean", f"dataset.path={missing}", "hydra.run.dir=runs/x"
    )
    _one_line_error(status, err, f"dataset.path={missing}: no such dataset", "torchrl-bv collect")
    assert not missing.parent.exists()
    assert not (tmp_path / "runs").exists()  # not even the empty runs/ Hydra created


def test_corrupt_dataset_and_nan(cli, tmp_path, datasets):
    import shutil

    import numpy as np

    bad = tmp_path / "bad"
    shutil.copytree(datasets["predator_prey"], bad)
    obs = np.memmap(bad / "tensors" / "agent" / "observation.memmap", dtype=np.float32, mode="r+")
    obs[20] = np.nan
    obs.flush()
    args = ("train", "recipe=predator_prey/mean", "profile=smoke", f"dataset.path={bad}")
    status, _, err = cli(*args, "hydra.run.dir=run")
    _one_line_error(status, err, str(bad), "NaN")
    (bad / "tensors" / "agent" / "observation.memmap").unlink()
    status, _, err = cli(*args, "hydra.run.dir=run")
    _one_line_error(status, err, str(bad), "missing")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "args,needles",
    [
        (
            ["optimizer._target_=torch.nn.Linear"],
            ["optimizer._target_: expected a torch.optim.Optimizer class, got 'torch.nn.Linear'"],
        ),
        (["optimizer._target_=no.such.Optim"], ["optimizer._target_: cannot import"]),
        (  # the twins need an element-wise optimiser
            ["optimizer._target_=torch.optim.LBFGS"],
            ["optimizer._target_: the twins", "torch.optim.Adam", "got 'torch.optim.LBFGS'"],
        ),
        (
            ["recipe=lunar_lander/mean", "optimizer._target_=torch.optim.LBFGS"],
            ["optimizer._target_=torch.optim.LBFGS: optimizer_class must step without a closure"],
        ),
        (
            ["optimizer._target_=torch.optim.Adam", "+optimizer.k_dof=inf"],
            ["optimizer.k_dof: torch.optim.Adam has no option 'k_dof'", "~optimizer.k_dof"],
        ),
        (["optimizer.lr=-1"], ["optimizer: invalid options of torchrl_bv.optim.TAdam", "lr"]),
        (["meta.optimizer._target_=torch.optim.Adam"], ["meta.optimizer: the meta-policy"]),
    ],
)
def test_optimizer_refused_before_collecting(cli, tmp_path, args, needles):
    status, _, err = cli("train", *args, "hydra.run.dir=run")
    _one_line_error(status, err, *needles)
    assert not (tmp_path / "cache").exists() and not (tmp_path / "run").exists()


def test_unknown_option_and_unwritable_paths(cli, tmp_path):
    status, _, err = cli("train", "--epochs=3")
    _one_line_error(status, err, "unknown option '--epochs=3'", "key=value")
    (tmp_path / "afile").write_text("")
    status, _, err = cli("collect", "predator_prey", "--out", "afile/ds", "--size", "5")
    _one_line_error(status, err, "out=afile/ds: cannot create afile")
    status, _, err = cli("sweep", "seed=0,1", "hydra/launcher=slurm")
    if not __import__("shutil").which("sbatch"):
        _one_line_error(status, err, "hydra/launcher=slurm: no SLURM on this machine")


def test_report_errors(cli, tmp_path, fake_run_factory):
    run = fake_run_factory(tmp_path / "run", scalars={"alpha_mean": [0.5, 0.6]})
    (tmp_path / "afile").write_text("")
    status, _, err = cli("report", run, "--out", tmp_path / "afile")
    _one_line_error(status, err, "afile: cannot create the report directory")
    status, _, err = cli("report", run, "--last-epochs", "0")
    _one_line_error(status, err, "--last-epochs: expected an integer >= 1, got '0'")
    status, _, err = cli("report")
    _one_line_error(status, err, "required: directory")
    status, _, err = cli("report", tmp_path / "nowhere")
    _one_line_error(status, err, "nowhere: no such directory")
    assert not (run / "report").exists()


def test_failed_run_of_a_sweep_is_one_line_naming_it(cli, tmp_path, datasets):
    status, _, err = cli(
        "sweep",
        "recipe=predator_prey/mean",
        "meta_objective.w=2",
        "profile=smoke",
        f"dataset.path={datasets['predator_prey']}",
        "hydra.sweep.dir=sweep",
        "hydra/launcher=basic",
    )
    _one_line_error(status, err, "run recipe=predator_prey/mean meta_objective.w=2", "[0, 1]")


def test_dataset_collected_with_other_observation_options(cli, tmp_path, datasets):
    run_dir = tmp_path / "run"
    status, _, err = cli(
        "train",
        "recipe=predator_prey/spmo_mo",
        "profile=smoke",
        f"dataset.path={datasets['predator_prey']}",
        "dataset.env_kwargs.num_landmark_neighbors=1",
        f"hydra.run.dir={run_dir}",
    )
    _one_line_error(
        status,
        err,
        str(datasets["predator_prey"]),
        "collected with num_landmark_neighbors=None, but num_landmark_neighbors=1 was requested",
    )
    assert not run_dir.exists()


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["dataset.env_kwargs.radius=0.3"], ["env_kwargs.radius=0.3", "need every other agent"]),
        (["dataset.env_kwargs.knn_mode=sparse"], ["env_kwargs.knn_mode: expected one of"]),
        (["dataset.env_kwargs.num_agent_neighbors=-1"], ["env_kwargs.num_agent_neighbors"]),
    ],
)
def test_observation_options_the_controllers_cannot_use(cli, tmp_path, args, needles):
    out = tmp_path / "po"
    status, _, err = cli("collect", "predator_prey", f"out={out}", "size=25", *args)
    _one_line_error(status, err, *needles)
    assert not out.exists()
    status, _, err = cli("collect", "lunar_lander", f"out={out}", "+dataset.env_kwargs.x=1")
    _one_line_error(status, err, "dataset.env_kwargs: unknown argument(s) ['x'] for lunar_lander")


def test_model_that_does_not_fit_a_compact_observation(cli, tmp_path):
    run_dir = tmp_path / "run"
    options = ["dataset.env_kwargs.num_landmark_neighbors=1", "dataset.env_kwargs.knn_mode=compact"]
    args = ["recipe=predator_prey/mean", "profile=smoke", "dataset.size=100", *options]
    status, _, err = cli("train", *args, f"hydra.run.dir={run_dir}")
    _one_line_error(status, err, "model: does not fit the dataset", "('agent', 'observation'): 12")
    status, _, err = cli(
        "train",
        *args,
        "model.groups.adversary.observation_dim=14",
        "model.groups.agent.observation_dim=12",
        f"hydra.run.dir={run_dir}",
    )
    assert status == 0, err
    assert (run_dir / "results.json").is_file()
