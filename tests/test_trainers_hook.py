import pytest
import torch
from tensordict import TensorDict
from torchrl.record.loggers.csv import CSVLogger
from torchrl.trainers import Trainer

from torchrl_bv.meta import FixedAlphaTrainer, TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import IDMOLoss, WorstNLLLoss
from torchrl_bv.trainers import OfflineEpochs, TwinMetaHook


def _data(n, seed):
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 2, generator=g), torch.randn(n, 1, generator=g)
    nxt = TensorDict(observation=0.5 * obs + act, batch_size=[n])
    return TensorDict(observation=obs, action=act, next=nxt, batch_size=[n])


def _read(path):
    rows = [line.split(",") for line in path.read_text().splitlines()]
    return [(int(step), float(value)) for step, value in rows]


def _run_trainer(meta_trainer, train, val, epochs, logger):
    hook = TwinMetaHook(meta_trainer, val)
    trainer = Trainer(
        collector=OfflineEpochs(train, epochs=epochs),
        total_frames=epochs * train.numel(),
        frame_skip=1,
        optim_steps_per_batch=1,
        loss_module=meta_trainer.loss_module,
        optimization_stepper=hook,
        logger=logger,
        log_interval=1,
        progress_bar=False,
    )
    history = []

    def record():
        # what the loss module holds right after each epoch, next to what was logged
        alpha = getattr(meta_trainer.loss_module, "alpha", None)
        history.append({**hook.last_stats, "loss_alpha": None if alpha is None else float(alpha)})

    trainer.register_op("post_steps", record)
    trainer.train()
    return trainer, hook, history


def test_twin_hook_inside_a_real_torchrl_trainer_logs_alpha_and_losses(tmp_path):
    train, val = _data(128, 0), _data(32, 1)
    torch.manual_seed(0)
    model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(train)
    twins = TwinMetaOptimizer(IDMOLoss(model), WeightedMeanWorst(0.5), lr=1e-2, meta_lr=1e-2)
    logger = CSVLogger(exp_name="trainer", log_dir=str(tmp_path))
    trainer, hook, history = _run_trainer(twins, train, val, 3, logger)

    assert twins.epoch == 3 and len(history) == 3
    assert trainer.optimization_stepper is hook
    scalars = tmp_path / "trainer" / "scalars"
    for name in ("alpha_mean", "alpha_sample", "meta_delta", "train_nll_mean", "val_meta"):
        logged = _read(scalars / f"{name}.csv")
        assert [step for step, _ in logged] == [128, 256, 384]  # step = collected frames
        assert [v for _, v in logged] == pytest.approx([h[name] for h in history])
    # The stats are the real ones: the logged alpha_mean is the policy mean of that epoch.
    assert history[0]["alpha_mean"] == pytest.approx(0.5)
    # alpha in one place: the loss module holds the logged alpha-bar after every epoch
    assert [h["loss_alpha"] for h in history] == pytest.approx([h["alpha_mean"] for h in history])
    # and it moved (t-Adam damps the first policy step to ~0: epochs 0 and 1 log 0.5)
    assert len({h["alpha_mean"] for h in history[1:]}) == 2
    # The hook checkpoints the meta-trainer's whole state.
    assert hook.state_dict()["epoch"] == 3
    assert set(hook.state_dict()) >= {"twin_params", "optimizer", "policy", "meta_optimizer"}


def test_hook_load_state_dict_and_fixed_alpha_trainer(tmp_path):
    train, val = _data(64, 0), _data(16, 1)
    torch.manual_seed(0)
    model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(train)
    fixed = FixedAlphaTrainer(WorstNLLLoss(model), WeightedMeanWorst(1.0), lr=1e-2)
    _, hook, history = _run_trainer(fixed, train, val, 2, None)
    assert [h["alpha_mean"] for h in history] == [1.0, 1.0]
    state = hook.state_dict()
    other = FixedAlphaTrainer(WorstNLLLoss(GaussianWorldModel(2, 1, hidden_sizes=(8,))))
    TwinMetaHook(other, val).load_state_dict(state)
    for p, q in zip(model.parameters(), other.world_model.parameters()):
        torch.testing.assert_close(p, q)
    assert other.epoch == 2


def test_hook_and_offline_epochs_validate_arguments():
    with pytest.raises(ValueError, match="train_epoch"):
        TwinMetaHook(object(), None)
    with pytest.raises(ValueError, match="epochs"):
        OfflineEpochs(_data(4, 0), epochs=0)
