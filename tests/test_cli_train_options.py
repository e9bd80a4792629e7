"""The `device` and `logger` keys of `torchrl-bv train` (and `device` of `evaluate`)."""

import json
import re

import pytest
import torch

from torchrl_bv.data import load_dataset, split_by_episode
from torchrl_bv.experiment import train as train_module
from torchrl_bv.experiment.device import resolve_device
from torchrl_bv.experiment.errors import ConfigError
from torchrl_bv.experiment.rundir import RunDirectory
from torchrl_bv.modules.normalizer import Normalizer
from torchrl_bv.trainers import fit, load_checkpoint

ARGS = ("recipe=lunar_lander/spmo_mo", "profile=smoke")
NO_CUDA = "device: cuda requested but torch.cuda.is_available() is False"


@pytest.fixture
def no_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def _csv_files(run_dir):
    folder = run_dir / "logs" / "train" / "scalars"
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.csv"))}


def test_resolve_device(no_cuda, monkeypatch):
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cpu")  # no GPU: the CPU
    with pytest.raises(ConfigError, match="^" + re.escape(NO_CUDA)):
        resolve_device("cuda")
    with pytest.raises(ConfigError, match=r"^device: expected cpu, cuda, cuda:N, mps or auto"):
        resolve_device("gpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cuda:0") == torch.device("cuda", 0)
    with pytest.raises(ConfigError, match=r"device: cuda:1 requested but .*device_count\(\) is 1"):
        resolve_device("cuda:1")


def test_an_unavailable_device_is_refused_in_one_line(cli, tmp_path, datasets, no_cuda):
    data = f"dataset.path={datasets['lunar_lander']}"
    status, _, err = cli("train", *ARGS, data, "device=cuda", "hydra.run.dir=run")
    assert status == 2 and err.strip().splitlines() == [
        f"torchrl-bv train: error: {NO_CUDA}; use device=cpu (or device=auto)."
    ]
    assert not (tmp_path / "run").exists()  # refused before anything was written
    status, _, err = cli("evaluate", tmp_path, "device=cuda")
    assert status == 2 and NO_CUDA in err and len(err.strip().splitlines()) == 1


def test_the_device_path_changes_no_number(cli, tmp_path, datasets, monkeypatch):
    """The path that moves data, model and loss (here to ``cpu:0``) trains exactly alike."""
    data = f"dataset.path={datasets['lunar_lander']}"
    status, _, err = cli("train", *ARGS, data, "hydra.run.dir=plain")
    assert status == 0, err
    moved = []
    real_to_device = train_module._to_device

    def to_device(splits, device):
        moved.append(device)
        return real_to_device(splits, device)

    monkeypatch.setattr(train_module, "resolve_device", lambda value: torch.device("cpu", 0))
    monkeypatch.setattr(train_module, "_to_device", to_device)
    status, _, err = cli("train", *ARGS, data, "hydra.run.dir=moved")
    assert status == 0, err
    assert moved == [torch.device("cpu", 0)]
    assert _csv_files(tmp_path / "moved") == _csv_files(tmp_path / "plain")
    a, b = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("plain", "moved"))
    assert a["test"] == b["test"] and a["device"] == "cpu" and b["device"] == "cpu:0"

    from torchrl_bv.experiment.closed_loop import load_world_model

    _, model = load_world_model(RunDirectory(tmp_path / "plain"), device="meta")
    assert {p.device.type for p in [*model.parameters(), *model.buffers()]} == {"meta"}


@pytest.fixture
def meta_device(monkeypatch):
    """Tensors without values: where every tensor lives is checked, nothing is computed.

    The one value check on the way (a normaliser's ``scale > 0``) cannot run on them.
    """

    def set_statistics(self, loc, scale):
        self.loc.copy_(loc)
        self.scale.copy_(scale)
        self._refresh()
        return self

    monkeypatch.setattr(Normalizer, "set_statistics", set_statistics)
    return torch.device("meta")


def _devices(tensors):
    return {t.device.type for t in tensors}


@pytest.mark.parametrize(
    "recipe", ["lunar_lander/spmo_mo", "lunar_lander/spmo", "predator_prey/cvar_idmo_mo"]
)
def test_every_component_is_built_on_the_device(compose_train, datasets, meta_device, recipe):
    cfg = compose_train(f"recipe={recipe}", "profile=smoke")
    env = recipe.split("/")[0]
    splits = split_by_episode(load_dataset(datasets[env], env_name=env).data, seed=0)
    c = train_module._build_components(
        cfg, splits, train_module._optimizer_options(cfg), meta_device
    )
    model, loss, trainer = c["model"], c["loss"], c["trainer"]
    assert _devices([*model.parameters(), *model.buffers()]) == {"meta"}
    assert _devices(loss.buffers()) == {"meta"}  # alpha, beta, ... (and the model's)
    params = [p for group in trainer.optimizer.param_groups for p in group["params"]]
    assert _devices(params) == {"meta"}
    if cfg.method.meta:  # the twins and their normaliser copies; the policy stays on the CPU
        twins = trainer.twins
        assert _devices(twins.parameters()) == {"meta"}
        assert _devices(b for m in getattr(twins, "_copies", []) for b in m.buffers()) <= {"meta"}
        assert _devices(trainer.policy.parameters()) == {"cpu"}
    moved = train_module._to_device(splits, meta_device)
    assert {t.device.type for s in moved for t in s.values(True, True)} == {"meta"}
    assert train_module._to_device(splits, torch.device("cpu")) is splits  # CPU: untouched

    # One optimisation step of the hot path, and the validation statistics: a meta tensor
    # meeting a CPU one raises, as a CUDA one would ("... is not on the expected device").
    batch = trainer.epoch_batches(moved.train)[0]
    assert batch.device.type == "meta"
    if cfg.method.meta:
        hyper = torch.cat([trainer.policy.mean().detach()[None], trainer._draw()])
        objective, mean, _ = twins.step(batch, twins.prepare(hyper.to(meta_device)))
    else:
        nll = -model.agent_log_prob(batch)
        objective = loss.objective(nll, loss.valid_mask(batch))
    objective.backward()
    trainer.optimizer.step()
    state = [t for s in trainer.optimizer.state.values() for t in s.values()]
    assert _devices(t for t in state if isinstance(t, torch.Tensor) and t.dim() > 0) == {"meta"}
    assert c["meta_objective"].column_values(model, moved.validation).device.type == "meta"


@pytest.mark.parametrize("recipe", ["lunar_lander/spmo", "predator_prey/spmo"])
def test_a_population_is_built_and_steps_on_the_device(
    compose_train, datasets, meta_device, recipe
):
    # The population's step (eager: torch.compile does not run on meta tensors) and its
    # stacked validation pass keep every tensor on the model's device.
    from torchrl_bv.meta import OpenLoopNLL
    from torchrl_bv.meta.objectives import NLL_BATCH_SIZE, _column_statistics

    cfg = compose_train(f"recipe={recipe}", "profile=smoke")
    env = recipe.split("/")[0]
    splits = split_by_episode(load_dataset(datasets[env], env_name=env).data, seed=0)
    c = train_module._build_components(
        cfg, splits, train_module._optimizer_options(cfg), meta_device, {"alpha": [0.0, 1.0]}
    )
    trainer = c["trainer"]
    assert _devices(trainer.learners.parameters()) == {"meta"}
    assert _devices([trainer.hyperparameters, *trainer._column_values.values()]) == {"meta"}
    moved = train_module._to_device(splits, meta_device)
    trainer.learners.refresh_normalizers()
    mean, worst, branch = trainer._step(trainer.epoch_batches(moved.train)[0])
    assert _devices([mean, worst, branch]) == {"meta"} and mean.shape[0] == 2
    state = [t for s in trainer.optimizer.state.values() for t in s.values()]
    assert _devices(t for t in state if isinstance(t, torch.Tensor) and t.dim() > 0) == {"meta"}
    data = trainer._for_learners(moved.validation, cache="val")
    assert {t.device.type for t in data.values(True, True)} == {"meta"}
    statistics = _column_statistics(trainer.learners.twin, data, trainer._chunk(NLL_BATCH_SIZE))
    assert _devices(trainer._per_member(t) for t in statistics) == {"meta"}
    windows = OpenLoopNLL(3, num_sequences=16).windows(splits.validation).to(meta_device)
    windows = trainer._for_learners(windows, cache="h3")  # (windows are cut on the CPU here)
    assert {t.device.type for t in windows.values(True, True)} == {"meta"}


@pytest.mark.filterwarnings("ignore:for .* copying from a non-meta parameter:UserWarning")
def test_a_checkpoint_loads_into_a_run_on_another_device(
    compose_train, datasets, meta_device, tmp_path
):
    cfg = compose_train("recipe=lunar_lander/spmo_mo", "profile=smoke")
    splits = split_by_episode(load_dataset(datasets["lunar_lander"], env_name="lunar_lander").data)
    options = train_module._optimizer_options(cfg)
    cpu = train_module._build_components(cfg, splits, options)["trainer"]
    fit(cpu, splits.train, splits.validation, epochs=1, logger=None, checkpoint_dir=tmp_path,
        progress=False)  # fmt: skip
    state = load_checkpoint(tmp_path / "last.pt")  # onto the CPU, whatever wrote it
    assert _devices(t for t in state["trainer"]["twin_params"].values()) == {"cpu"}
    on_meta = train_module._build_components(cfg, splits, options, meta_device)["trainer"]
    on_meta.load_state_dict(state["trainer"])
    optimizer_state = [t for s in on_meta.optimizer.state.values() for t in s.values()]
    tensors = [t for t in optimizer_state if isinstance(t, torch.Tensor) and t.dim() > 0]
    assert tensors and _devices(tensors) == {"meta"}  # t-Adam's moments follow the twins
    assert _devices([*on_meta.world_model.parameters(), *on_meta.loss_module.buffers()]) == {"meta"}
    assert on_meta.epoch == 1


def test_logger_tensorboard_writes_beside_identical_csv_logs(cli, tmp_path, datasets):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    data = f"dataset.path={datasets['lunar_lander']}"
    for name, extra in (("csv", ()), ("tb", ("logger=tensorboard",))):
        status, _, err = cli("train", *ARGS, data, *extra, f"hydra.run.dir={name}")
        assert status == 0, err
    assert _csv_files(tmp_path / "tb") == _csv_files(tmp_path / "csv")
    events = EventAccumulator(str(tmp_path / "tb" / "logs" / "train"))
    events.Reload()
    assert [e.step for e in events.Scalars("alpha_mean")] == [0, 1]
    status, out, err = cli("report", tmp_path / "tb")  # the report reads the CSV logs
    assert status == 0, err


def test_logger_wandb_without_wandb_is_one_line(cli, tmp_path, datasets, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a)
    )
    data = f"dataset.path={datasets['lunar_lander']}"
    status, _, err = cli("train", *ARGS, data, "logger=wandb", "hydra.run.dir=run")
    assert status == 2 and err.strip().splitlines() == [
        "torchrl-bv train: error: logger: wandb needs the wandb package, which is not installed "
        "(pip install wandb), or use logger=csv (the CSV logs are always written)."
    ]
    assert not (tmp_path / "run").exists()
    status, _, err = cli("train", *ARGS, data, "logger=mlflow", "hydra.run.dir=run")
    assert status == 2 and "logger: expected one of csv, tensorboard, wandb" in err
