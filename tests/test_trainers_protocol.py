"""The one trainer contract (trainers/protocol.py): fit, the hook, fingerprints, loading."""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch
from tensordict import TensorDict
from torchrl.trainers import Trainer

import torchrl_bv.meta
import torchrl_bv.meta._base
from torchrl_bv.meta import (
    BetaMetaPolicy,
    MetaOptimizationError,
    TwinMetaOptimizer,
    WeightedMeanWorst,
)
from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel
from torchrl_bv.names import LOG_KEYS
from torchrl_bv.objectives import CVaRNLLLoss, IDMOLoss, MeanNLLLoss, SPMOLoss
from torchrl_bv.trainers import (
    CHECKPOINT_NAME,
    WORLD_MODEL_STATE,
    CheckpointError,
    EpochTrainer,
    EpochTrainerBase,
    FixedAlphaTrainer,
    OfflineEpochs,
    TrainingError,
    TwinMetaHook,
    fit,
    load_checkpoint,
    load_world_model,
    run_fingerprint,
)


def _data(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 2, generator=g), torch.randn(n, 1, generator=g)
    nxt = TensorDict(observation=0.8 * obs + 0.1 * act, batch_size=[n])
    return TensorDict(observation=obs, action=act, next=nxt, batch_size=[n])


TRAIN, VAL = _data(96), _data(32, seed=1)


def _model(hidden: int = 8) -> GaussianWorldModel:
    torch.manual_seed(0)
    return GaussianWorldModel(2, 1, hidden_sizes=(hidden,)).fit_normalizer(TRAIN)


def _multi() -> MultiGroupWorldModel:
    torch.manual_seed(0)
    return MultiGroupWorldModel(
        {
            "a": GaussianWorldModel(2, 3, group="a", n_agents=2, discrete_actions=True,
                                    hidden_sizes=(4,)),
            "b": GaussianWorldModel(2, 3, group="b", n_agents=1, discrete_actions=True,
                                    hidden_sizes=(4,)),
        }
    )  # fmt: skip


class CountingTrainer:
    """A user's own trainer: only the members of EpochTrainer, none of the base class."""

    def __init__(self, world_model: torch.nn.Module) -> None:
        self.world_model = world_model
        self.epochs = 0

    @property
    def hyperparameter_names(self) -> list[str]:
        return ["gamma"]

    def train_epoch(self, train_data, val_data=None) -> dict[str, float]:
        with torch.no_grad():
            next(self.world_model.parameters()).add_(1.0)  # a visible "training" step
        self.epochs += 1
        return {LOG_KEYS.epoch: float(self.epochs - 1), LOG_KEYS.mean("gamma"): 0.5}

    def fingerprint(self) -> dict[str, str]:
        return {"trainer": "CountingTrainer"}

    def state_dict(self) -> dict[str, Any]:
        return {"epochs": self.epochs, WORLD_MODEL_STATE: self.world_model.state_dict()}

    def load_state_dict(self, state_dict) -> None:
        self.epochs = int(state_dict["epochs"])
        self.world_model.load_state_dict(state_dict[WORLD_MODEL_STATE])


def test_both_trainers_and_a_users_own_satisfy_the_protocol():
    twins = TwinMetaOptimizer(IDMOLoss(_model()), WeightedMeanWorst(0.5))
    fixed = FixedAlphaTrainer(MeanNLLLoss(_model()))
    for trainer in (twins, fixed, CountingTrainer(_model())):
        assert isinstance(trainer, EpochTrainer)
    assert isinstance(twins, EpochTrainerBase) and isinstance(fixed, EpochTrainerBase)
    assert not isinstance(object(), EpochTrainer)


def test_hyperparameter_names_are_the_statistics_train_epoch_reports():
    per_agent = TwinMetaOptimizer(IDMOLoss(_multi()), WeightedMeanWorst(0.5), per_agent=True)
    assert per_agent.hyperparameter_names == ["alpha_a_0", "alpha_a_1", "alpha_b_0"]
    cases = [
        (TwinMetaOptimizer(CVaRNLLLoss(_model()), WeightedMeanWorst(0.5)), ["q"]),
        (FixedAlphaTrainer(CVaRNLLLoss(_model())), ["q"]),
        (FixedAlphaTrainer(SPMOLoss(_model())), ["alpha", "beta"]),
        (FixedAlphaTrainer(MeanNLLLoss(_model())), ["alpha"]),  # Mean reports alpha = 0
    ]
    for trainer, names in cases:
        assert trainer.hyperparameter_names == names
        stats = trainer.train_epoch(TRAIN, VAL)
        assert all(math.isfinite(stats[LOG_KEYS.mean(n)]) for n in names)


def test_fingerprints_are_those_of_earlier_checkpoints():
    # Values written by the code before the contract existed (run_fingerprint duck-typing
    # .policy, .vectorize and .optimizer): old checkpoints still resume.
    twins = TwinMetaOptimizer(IDMOLoss(_multi()), WeightedMeanWorst(0.5), per_agent=True)
    assert run_fingerprint(twins, {"seed": 0}) == {
        "trainer": "TwinMetaOptimizer/BatchedTwins",
        "optimizer": "torchrl_bv.optim.tadam.TAdam",
        "loss": "IDMOLoss",
        "model": "MultiGroupWorldModel:12f98f20eab732d3",
        "policy": "8e25ff66bf80dbb3",
        "config": "de7d7744ccd7722e",
    }
    vmap = TwinMetaOptimizer(IDMOLoss(_multi()), WeightedMeanWorst(0.5), vectorize="vmap")
    assert run_fingerprint(vmap)["trainer"] == "TwinMetaOptimizer/VmapTwins"
    assert run_fingerprint(vmap)["policy"] == "f5c9b4005bc7a584"
    torch.manual_seed(0)
    model = GaussianWorldModel(2, 1, hidden_sizes=(4,))
    fixed = FixedAlphaTrainer(MeanNLLLoss(model), optimizer_class=torch.optim.Adam)
    assert run_fingerprint(fixed) == {
        "trainer": "FixedAlphaTrainer/single",
        "optimizer": "torch.optim.adam.Adam",
        "loss": "MeanNLLLoss",
        "model": "GaussianWorldModel:bed48d138dd285d4",
        "policy": "140bedbf9c3f6d56",
        "config": "44136fa355b3678a",
    }


def test_a_users_trainer_runs_through_fit_resume_and_the_hook(tmp_path):
    trainer = CountingTrainer(_model())
    fit(trainer, TRAIN, VAL, epochs=2, logger=None, checkpoint_dir=tmp_path, progress=False)
    resumed = CountingTrainer(_model())
    history = fit(
        resumed, TRAIN, VAL, epochs=3, logger=None, checkpoint_dir=tmp_path, progress=False
    )
    assert resumed.epochs == 3 and [h["epoch"] for h in history] == [0.0, 1.0, 2.0]
    first = next(resumed.world_model.parameters())
    torch.testing.assert_close(first, next(_model().parameters()) + 3.0)
    hook = TwinMetaHook(CountingTrainer(_model()), VAL)
    Trainer(
        collector=OfflineEpochs(TRAIN, epochs=2),
        total_frames=2 * TRAIN.numel(),
        frame_skip=1,
        optim_steps_per_batch=1,
        loss_module=MeanNLLLoss(hook.meta_trainer.world_model),
        optimization_stepper=hook,
        progress_bar=False,
    ).train()
    assert hook.meta_trainer.epochs == 2 and hook.last_stats["gamma_mean"] == 0.5


def test_fit_and_the_hook_refuse_an_incomplete_trainer_in_one_line():
    incomplete = type("Incomplete", (), {"train_epoch": lambda self, *a: {}})()
    for call in (
        lambda: fit(incomplete, TRAIN, VAL, epochs=1, logger=None, progress=False),
        lambda: TwinMetaHook(incomplete, VAL),
        lambda: run_fingerprint(incomplete),
    ):
        with pytest.raises(ValueError, match="must be an EpochTrainer .*Incomplete lacks") as err:
            call()
        assert "\n" not in str(err.value)


def test_load_world_model_from_a_run_a_checkpoint_directory_or_a_file(tmp_path):
    model = _model()
    trainer = TwinMetaOptimizer(IDMOLoss(model), WeightedMeanWorst(0.5), lr=1e-2)
    run = tmp_path / "run"
    fit(trainer, TRAIN, VAL, epochs=2, logger=None, checkpoint_dir=run / "checkpoints",
        progress=False)  # fmt: skip
    file = run / "checkpoints" / CHECKPOINT_NAME
    saved = load_checkpoint(file)["trainer"][WORLD_MODEL_STATE]
    for where in (run, run / "checkpoints", file):
        loaded = load_world_model(where, GaussianWorldModel(2, 1, hidden_sizes=(8,)))
        for name, value in loaded.state_dict().items():  # normalisers included
            assert torch.equal(value, saved[name]), name
            assert torch.equal(value, model.state_dict()[name]), name  # the kept model
    with pytest.raises(CheckpointError, match="does not fit the given GaussianWorldModel"):
        load_world_model(run, GaussianWorldModel(2, 1, hidden_sizes=(16,)))
    with pytest.raises(CheckpointError, match="no such checkpoint file"):
        load_world_model(tmp_path / "empty", GaussianWorldModel(2, 1, hidden_sizes=(8,)))


def test_errors_and_aliases():
    assert issubclass(MetaOptimizationError, TrainingError)
    assert MetaOptimizationError.exit_status == TrainingError.exit_status == 3
    assert torchrl_bv.meta.FixedAlphaTrainer is FixedAlphaTrainer
    assert torchrl_bv.meta._base.EpochTrainerBase is EpochTrainerBase
    bad = TRAIN.clone()
    bad["next", "observation"][3, 0] = math.nan
    with pytest.raises(TrainingError, match="epoch 0: the training loss became NaN/inf"):
        FixedAlphaTrainer(MeanNLLLoss(_model())).train_epoch(bad)


def test_the_default_policy_is_derived_once_by_for_loss():
    multi = _multi()
    assert BetaMetaPolicy.default_ranges(IDMOLoss(multi)) == {"alpha": (0.0, 1.0)}
    assert BetaMetaPolicy.default_ranges(CVaRNLLLoss(multi)) == {"q": (0.0, 1.0)}
    per_agent = BetaMetaPolicy.for_loss(CVaRNLLLoss(multi), per_agent=True)
    assert per_agent.names == ["q_a_0", "q_a_1", "q_b_0"] and per_agent.independent
    shared = BetaMetaPolicy.for_loss(IDMOLoss(multi), init_mean=0.3)
    assert shared.names == ["alpha"] and not shared.independent
    assert float(shared.mean().detach()) == pytest.approx(0.3)
    twins = TwinMetaOptimizer(CVaRNLLLoss(multi), WeightedMeanWorst(0.5), per_agent=True)
    assert twins.policy.names == per_agent.names and twins.policy.independent
