import math
import random

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_bv.meta import (
    BetaMetaPolicy,
    FixedAlphaTrainer,
    MetaOptimizationError,
    TwinMetaOptimizer,
    WeightedMeanWorst,
)
from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import IDMOLoss, MeanNLLLoss
from torchrl_bv.trainers import CHECKPOINT_NAME, CheckpointError, fit, load_checkpoint, scalars_dir


def _data(n, seed):
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 2, generator=g), torch.randn(n, 1, generator=g)
    noise = 0.05 * torch.randn(n, 2, generator=g) / torch.rand(n, 1, generator=g).clamp_min(0.05)
    nxt = TensorDict(observation=0.8 * obs + 0.3 * act + noise, batch_size=[n])
    return TensorDict(observation=obs, action=act, next=nxt, batch_size=[n])


TRAIN, VAL = _data(96, 0), _data(32, 1)


def _twins(hidden=8, seed=0, **kwargs):
    torch.manual_seed(seed)
    model = GaussianWorldModel(2, 1, hidden_sizes=(hidden,)).fit_normalizer(TRAIN)
    return TwinMetaOptimizer(
        IDMOLoss(model),
        WeightedMeanWorst(0.8),
        policy=BetaMetaPolicy(),
        lr=1e-2,
        meta_lr=5e-2,
        batch_size=32,
        seed=seed,
        **kwargs,
    )


class _KilledError(Exception):
    pass


def _rng_probe(draws):
    def callback(epoch, stats):
        draws.append((epoch, float(torch.rand(())), float(np.random.rand()), random.random()))

    return callback


def _seed_everything(seed):
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def _read_scalars(log_dir):
    return {p.name: p.read_text() for p in sorted(scalars_dir(log_dir).glob("*.csv"))}


def test_resume_after_a_kill_equals_an_uninterrupted_run(tmp_path):
    _seed_everything(123)
    full_draws = []
    full = _twins()
    history = fit(
        full,
        TRAIN,
        VAL,
        epochs=5,
        log_dir=tmp_path / "full",
        checkpoint_dir=tmp_path / "full_ckpt",
        checkpoint_every=2,
        progress=False,
        callbacks=[_rng_probe(full_draws)],
    )

    _seed_everything(123)
    draws = []

    def kill(epoch, stats):
        if epoch == 2:  # epoch 2 is logged but its checkpoint (every 2) is not written
            raise _KilledError

    with pytest.raises(_KilledError):
        fit(
            _twins(),
            TRAIN,
            VAL,
            epochs=5,
            log_dir=tmp_path / "run",
            checkpoint_dir=tmp_path / "ckpt",
            checkpoint_every=2,
            progress=False,
            callbacks=[_rng_probe(draws), kill],
        )
    assert load_checkpoint(tmp_path / "ckpt" / CHECKPOINT_NAME)["epoch"] == 2
    _seed_everything(999)  # a fresh process would not share the global RNG states
    resumed = _twins()
    resumed_history = fit(
        resumed,
        TRAIN,
        VAL,
        epochs=5,
        log_dir=tmp_path / "run",
        checkpoint_dir=tmp_path / "ckpt",
        checkpoint_every=2,
        progress=False,
        callbacks=[_rng_probe(draws)],
    )
    assert resumed_history == history
    assert [d for d in draws if d[0] >= 2][1:] == full_draws[2:]  # RNG restored too
    for p, q in zip(full.world_model.parameters(), resumed.world_model.parameters()):
        torch.testing.assert_close(p, q, rtol=0, atol=0)
    for key, value in full.policy.state_dict().items():
        torch.testing.assert_close(resumed.policy.state_dict()[key], value, rtol=0, atol=0)
    assert _read_scalars(tmp_path / "run") == _read_scalars(tmp_path / "full")
    rows = (scalars_dir(tmp_path / "run") / "alpha_mean.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows] == [0, 1, 2, 3, 4]
    assert float(rows[-1].split(",")[1]) == pytest.approx(history[-1]["alpha_mean"])


def test_finished_run_resumes_to_nothing_and_extends(tmp_path):
    kwargs = dict(log_dir=tmp_path / "logs", checkpoint_dir=tmp_path / "ckpt", progress=False)
    first = fit(_twins(), TRAIN, VAL, epochs=2, **kwargs)
    again = fit(_twins(), TRAIN, VAL, epochs=2, **kwargs)
    assert again == first
    longer = fit(_twins(), TRAIN, VAL, epochs=3, **kwargs)
    assert longer[:2] == first and len(longer) == 3


def test_checkpoint_of_another_model_or_recipe_is_refused(tmp_path):
    kwargs = dict(logger=None, checkpoint_dir=tmp_path / "ckpt", progress=False)
    fit(_twins(), TRAIN, VAL, epochs=1, config={"recipe": "lunar_lander"}, **kwargs)
    with pytest.raises(CheckpointError, match="different run.*model"):
        fit(_twins(hidden=16), TRAIN, VAL, epochs=2, config={"recipe": "lunar_lander"}, **kwargs)
    with pytest.raises(CheckpointError, match="different run.*config"):
        fit(_twins(), TRAIN, VAL, epochs=2, config={"recipe": "predator_prey"}, **kwargs)
    fixed = FixedAlphaTrainer(MeanNLLLoss(_twins().world_model))
    with pytest.raises(CheckpointError, match="trainer"):
        fit(fixed, TRAIN, VAL, epochs=2, config={"recipe": "lunar_lander"}, **kwargs)
    adam = _twins(optimizer_class=torch.optim.Adam)
    with pytest.raises(CheckpointError, match="optimizer: 'torchrl_bv.optim.tadam.TAdam' != "):
        fit(adam, TRAIN, VAL, epochs=2, config={"recipe": "lunar_lander"}, **kwargs)
    # resume=False starts afresh and overwrites the checkpoint.
    fit(_twins(hidden=16), TRAIN, VAL, epochs=1, resume=False, **kwargs)


def test_corrupt_or_foreign_checkpoint_gives_one_clear_error(tmp_path):
    path = tmp_path / "ckpt" / CHECKPOINT_NAME
    path.parent.mkdir()
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        fit(_twins(), TRAIN, VAL, epochs=1, logger=None, checkpoint_dir=path.parent)
    torch.save({"some": "dict"}, path)
    with pytest.raises(CheckpointError, match="not a torchrl_bv checkpoint"):
        fit(_twins(), TRAIN, VAL, epochs=1, logger=None, checkpoint_dir=path.parent)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


def test_failure_keeps_the_last_good_checkpoint(tmp_path):
    twins = _twins()
    fit(twins, TRAIN, VAL, epochs=2, logger=None, checkpoint_dir=tmp_path, progress=False)
    before = (tmp_path / CHECKPOINT_NAME).read_bytes()
    twins.meta_objective = lambda model, data: math.nan
    with pytest.raises(MetaOptimizationError, match="epoch 2"):
        fit(twins, TRAIN, VAL, epochs=4, logger=None, checkpoint_dir=tmp_path, progress=False)
    assert (tmp_path / CHECKPOINT_NAME).read_bytes() == before
    assert not list(tmp_path.glob(".*tmp"))
    assert load_checkpoint(tmp_path / CHECKPOINT_NAME)["epoch"] == 2


def test_fixed_alpha_trainer_runs_through_fit_with_tensorboard(tmp_path):
    pytest.importorskip("tensorboard")
    torch.manual_seed(0)
    model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(TRAIN)
    trainer = FixedAlphaTrainer(IDMOLoss(model, alpha=0.25), WeightedMeanWorst(0.5), lr=1e-2)
    history = fit(
        trainer, TRAIN, VAL, epochs=2, logger="tensorboard", log_dir=tmp_path, progress=False
    )
    assert [h["alpha_mean"] for h in history] == [0.25, 0.25]
    assert list(tmp_path.rglob("events.out.tfevents*"))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"epochs": 0}, "epochs"),
        ({"checkpoint_every": 0}, "checkpoint_every"),
        ({"logger": "mlflow"}, "logger"),
        ({"resume": "yes"}, "resume"),
    ],
)
def test_invalid_fit_arguments(kwargs, field, tmp_path):
    options = {"epochs": 1, "log_dir": tmp_path, **kwargs}
    with pytest.raises(ValueError, match=field):
        fit(_twins(), TRAIN, VAL, **options)


def test_checkpoints_are_written_while_the_next_epoch_trains(tmp_path, monkeypatch):
    import os
    import threading

    import torchrl_bv.files.atomic as atomic

    real_fsync = os.fsync
    epochs = 3
    started = [threading.Event() for _ in range(epochs + 1)]  # started[k]: epoch k began
    waited = []

    def slow_fsync(fd):  # a disk that finishes epoch k's checkpoint once epoch k + 1 started
        k = len(waited)  # the checkpoints are written in epoch order, one fsync each
        waited.append(started[k + 1].wait(timeout=1 if k + 1 == epochs else 30))
        real_fsync(fd)

    monkeypatch.setattr(atomic.os, "fsync", slow_fsync)
    twins = _twins()
    real_epoch = twins.train_epoch
    calls = []

    def train_epoch(*args):
        calls.append(None)
        started[len(calls) - 1].set()
        return real_epoch(*args)

    twins.train_epoch = train_epoch
    ckpt = tmp_path / "ckpt"
    fit(twins, TRAIN, VAL, epochs=epochs, logger=None, checkpoint_dir=ckpt, progress=False)
    # epochs 0 and 1's checkpoints were finished while the epochs after them trained (with a
    # blocking write they would have waited in vain); the last one (no epoch after it) timed
    # out, and fit waited for it before returning
    assert waited == [True, True, False]
    assert load_checkpoint(ckpt / CHECKPOINT_NAME)["epoch"] == 3
    assert not list(ckpt.glob(".*tmp"))


def test_a_failed_background_write_is_raised_and_keeps_the_old_checkpoint(tmp_path, monkeypatch):
    import errno
    import os

    import torchrl_bv.files.atomic as atomic

    ckpt = tmp_path / "ckpt"
    fit(_twins(), TRAIN, VAL, epochs=1, logger=None, checkpoint_dir=ckpt, progress=False)
    before = (ckpt / CHECKPOINT_NAME).read_bytes()

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(atomic.os, "fsync", full)
    with pytest.raises(OSError, match="No space left on device"):
        fit(_twins(), TRAIN, VAL, epochs=3, logger=None, checkpoint_dir=ckpt, progress=False)
    assert (ckpt / CHECKPOINT_NAME).read_bytes() == before
    assert not list(ckpt.glob(".*tmp"))


def _tensorboard_scalars(folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder))
    events.Reload()
    return {tag: {e.step: e.value for e in events.Scalars(tag)} for tag in events.Tags()["scalars"]}


def test_extra_loggers_receive_every_scalar_beside_the_csv_logs(tmp_path):
    pytest.importorskip("tensorboard")
    from torchrl.record.loggers.tensorboard import TensorboardLogger

    from torchrl_bv.report import read_scalar_csv

    plain = fit(_twins(), TRAIN, VAL, epochs=2, log_dir=tmp_path / "plain", progress=False)
    board = TensorboardLogger(exp_name="train", log_dir=str(tmp_path / "tb"))
    both = fit(
        _twins(), TRAIN, VAL, epochs=2, log_dir=tmp_path / "both", progress=False,
        extra_loggers=[board],
    )  # fmt: skip
    assert both == plain  # another logger changes no number
    csv_dir, plain_dir = scalars_dir(tmp_path / "both"), scalars_dir(tmp_path / "plain")
    names = sorted(p.name for p in csv_dir.glob("*.csv"))
    assert names == sorted(p.name for p in plain_dir.glob("*.csv")) and "alpha_mean.csv" in names
    for name in names:
        assert (csv_dir / name).read_bytes() == (plain_dir / name).read_bytes(), name
    # flushed after every epoch: readable while the run would still be going
    scalars = _tensorboard_scalars(tmp_path / "tb" / "train")
    assert sorted(scalars) == sorted(n.removesuffix(".csv") for n in names)
    for tag, values in scalars.items():
        logged = read_scalar_csv(csv_dir / f"{tag}.csv")
        assert values == pytest.approx(logged, nan_ok=True, rel=1e-6), tag  # float32 events


def test_csv_logs_have_no_header_and_read_back_with_header_none(tmp_path):
    """The layout docs/usage.md documents: ``<epoch>,<value>`` lines, no header line."""
    history = fit(_twins(), TRAIN, VAL, epochs=3, log_dir=tmp_path, progress=False)
    lines = (scalars_dir(tmp_path) / "alpha_mean.csv").read_text().splitlines()
    assert lines == [f"{epoch},{h['alpha_mean']!r}" for epoch, h in enumerate(history)]


def test_a_logger_of_a_missing_package_is_one_clear_error(tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a)
    )
    with pytest.raises(ImportError, match=r"^logger='wandb' needs the wandb package, which is not"):
        fit(_twins(), TRAIN, VAL, epochs=1, log_dir=tmp_path, extra_loggers=["wandb"])
    assert not list(tmp_path.rglob("*.csv"))  # refused before the first epoch
