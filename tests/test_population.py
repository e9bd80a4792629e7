"""PopulationTrainer: every member is the separate FixedAlphaTrainer run of its coefficients.

Tolerance: a population of one is bitwise a single run (the stacked copy of one learner
runs the same kernels on the same layouts). With several members the batched matmuls'
backward (the last layer's bias gradient is summed over a strided batch, the input
gradient comes from a transposed layout) rounds differently from one ``addmm``: measured
at most 2e-7 relative over these 3 epochs (and over the CLI's smoke runs); the tests
allow ``rtol=1e-5``.
"""

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_bv.meta import OpenLoopError, OpenLoopNLL, WeightedMeanWorst
from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel
from torchrl_bv.objectives import CVaRNLLLoss, IDMOLoss, MeanNLLLoss, SPMOLoss
from torchrl_bv.trainers import (
    EpochTrainer,
    FixedAlphaTrainer,
    PopulationTrainer,
    TrainingError,
    fit,
    scalars_dir,
)
from torchrl_bv.trainers.population import population_members

RTOL = 1e-5
EPOCHS = 3


def transitions(n, seed):
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 4, generator=g), torch.randn(n, 2, generator=g)
    nxt = obs * 0.9 + 0.1 * act.sum(-1, keepdim=True) + 0.05 * torch.randn(n, 4, generator=g)
    return TensorDict(
        observation=obs,
        action=act,
        next=TensorDict(observation=nxt, batch_size=[n]),
        batch_size=[n],
    )


TRAIN, VAL = transitions(600, 0), transitions(200, 1)


def model():
    torch.manual_seed(3)  # every run starts from the same weights, as runs of one seed do
    return GaussianWorldModel(4, 2, hidden_sizes=(32, 32)).fit_normalizer(TRAIN)


def separate(loss_class, values, epochs=EPOCHS):
    trainer = FixedAlphaTrainer(
        loss_class(model(), **values), WeightedMeanWorst(0.5), lr=1e-3, seed=5
    )
    return [trainer.train_epoch(TRAIN, VAL) for _ in range(epochs)]


def population(loss_class, coefficients, **kwargs):
    return PopulationTrainer(
        loss_class(model()), coefficients, WeightedMeanWorst(0.5), lr=1e-3, seed=5, **kwargs
    )


def member_histories(trainer, epochs=EPOCHS):
    stats = [trainer.split_stats(trainer.train_epoch(TRAIN, VAL)) for _ in range(epochs)]
    return {name: [s[name] for s in stats if name in s] for name in trainer.member_names}


@pytest.mark.parametrize(
    ("loss_class", "name", "values"),
    [
        (SPMOLoss, "alpha", [0.0, 0.3, 1.0]),
        (CVaRNLLLoss, "q", [0.05, 0.5]),
        (IDMOLoss, "alpha", [0.2, 0.9]),
    ],
)
def test_every_member_equals_its_separate_run(loss_class, name, values):
    histories = member_histories(population(loss_class, {name: values}))
    assert list(histories) == [f"{name}={v:g}" for v in values]
    for value, history in zip(values, histories.values()):
        reference = separate(loss_class, {name: value})
        for got, want in zip(history, reference):
            assert set(got) == set(want)  # the same statistics (train_mean_branch for SPMO)
            for key in want:
                assert got[key] == pytest.approx(want[key], rel=RTOL, abs=RTOL, nan_ok=True), key
            assert got[f"{name}_mean"] == want[f"{name}_mean"]  # the coefficient bit for bit


def test_population_of_one_is_bitwise_a_single_run():
    # The default (batched) stack of one learner: a one-agent copy of the model, whose
    # baddbmm runs the kernels of the single model's addmm on the same layouts.
    trainer = population(SPMOLoss, {"alpha": [0.3]})
    assert trainer.vectorize == "BatchedTwins"
    (history,) = member_histories(trainer).values()
    assert history == separate(SPMOLoss, {"alpha": 0.3})


def test_a_vmapped_population_equals_its_separate_runs():
    # torch.vmap batches every op, so it rounds like the batched stack of several.
    histories = member_histories(population(SPMOLoss, {"alpha": [0.3, 1.0]}, vectorize="vmap"))
    for value, history in zip((0.3, 1.0), histories.values()):
        for got, want in zip(history, separate(SPMOLoss, {"alpha": value})):
            assert set(got) == set(want)
            for key in want:
                assert got[key] == pytest.approx(want[key], rel=RTOL, abs=RTOL, nan_ok=True), key


def episodes(td, length=50):
    """``td`` with ``episode``/``step`` keys: consecutive rows as episodes (for windows)."""
    n = td.shape[0]
    td = td.clone()
    td["episode"], td["step"] = torch.arange(n) // length, torch.arange(n) % length
    return td


def tracked_objectives(plain=True):
    objectives = {
        "w0": WeightedMeanWorst(0.0),
        "w1": WeightedMeanWorst(1.0, batch_size=64),  # another chunking: its own pass
        "h3": OpenLoopNLL(3, num_sequences=40, seed=2),
        "e2": OpenLoopError(2, batch_size=16),
    }
    if plain:  # not stackable: scored member by member
        objectives["plain"] = lambda m, d: float(-m.agent_log_prob(d).mean())
    return objectives


def test_tracked_objectives_of_every_member_equal_its_separate_run(monkeypatch):
    # val_meta, the validation statistics and the package's objectives are scored on the
    # stacked model in one pass for all members; a plain function member by member.
    val = episodes(VAL)
    trainer = population(SPMOLoss, {"alpha": [0.0, 0.4, 1.0]}, val_objectives=tracked_objectives())
    loads = []
    original = trainer.learners.load_into_model
    monkeypatch.setattr(
        trainer.learners, "load_into_model", lambda i: (loads.append(i), original(i))
    )
    stats = [trainer.split_stats(trainer.train_epoch(TRAIN, val)) for _ in range(2)]
    assert loads == [0, 1, 2, 0] * 2  # the plain function's members, then member 0 kept
    for alpha in (0.0, 0.4, 1.0):
        reference = FixedAlphaTrainer(
            SPMOLoss(model(), alpha=alpha),
            WeightedMeanWorst(0.5),
            lr=1e-3,
            seed=5,
            val_objectives=tracked_objectives(),
        )
        for epoch in range(2):
            want = reference.train_epoch(TRAIN, val)
            got = stats[epoch][f"alpha={alpha:g}"]
            assert list(got) == list(want)  # the same statistics, in the same order
            for key in want:
                assert got[key] == pytest.approx(want[key], rel=RTOL, abs=RTOL), key
    only_stacked = population(
        SPMOLoss, {"alpha": [0.0, 1.0]}, val_objectives=tracked_objectives(False)
    )
    loads.clear()
    original = only_stacked.learners.load_into_model
    monkeypatch.setattr(
        only_stacked.learners, "load_into_model", lambda i: (loads.append(i), original(i))
    )
    only_stacked.train_epoch(TRAIN, val)
    assert loads == [0]  # no member loaded to be scored: only the kept first one


def test_members_start_equal_and_end_with_their_own_weights():
    trainer = population(SPMOLoss, {"alpha": [0.0, 1.0]})
    reference = FixedAlphaTrainer(SPMOLoss(model(), alpha=1.0), lr=1e-3, seed=5)
    for _ in range(EPOCHS):
        trainer.train_epoch(TRAIN, VAL)
        reference.train_epoch(TRAIN, VAL)
    first = [p.clone() for p in trainer.load_member(0).parameters()]
    last = list(trainer.load_member(1).parameters())
    assert not all(torch.equal(a, b) for a, b in zip(first, last))
    for got, want in zip(last, reference.world_model.parameters()):
        torch.testing.assert_close(got, want, rtol=RTOL, atol=RTOL)


def test_a_multi_group_population_equals_its_separate_runs():
    def groups():
        torch.manual_seed(4)
        return MultiGroupWorldModel(
            {
                "a": GaussianWorldModel(2, 1, group="a", n_agents=2, hidden_sizes=(8,)),
                "b": GaussianWorldModel(2, 1, group="b", n_agents=1, hidden_sizes=(8,)),
            }
        )

    g = torch.Generator().manual_seed(0)
    n = 256

    def group(agents, name):
        obs = torch.randn(n, *agents, 2, generator=g)
        return {
            (name, "observation"): obs,
            (name, "action"): torch.randn(n, *agents, 1, generator=g),
            ("next", name, "observation"): obs * 0.5,
        }

    data = TensorDict({**group((2,), "a"), **group((1,), "b")}, batch_size=[n])
    data["a", "mask"] = torch.rand(n, 2, generator=g) > 0.2  # padded agents of group a
    for name, agents in (("a", 2), ("b", 1)):  # groups batched over their agents, as torchrl's
        data[name].batch_size = data["next", name].batch_size = [n, agents]
    data = episodes(data, 32)
    trainer = PopulationTrainer(
        IDMOLoss(groups().fit_normalizer(data)),
        {"alpha": [0.0, 1.0]},
        WeightedMeanWorst(0.5),
        lr=1e-3,
        val_objectives=tracked_objectives(False),
    )
    stats = [trainer.split_stats(trainer.train_epoch(data, data)) for _ in range(2)]
    for alpha in (0.0, 1.0):
        single = FixedAlphaTrainer(
            IDMOLoss(groups().fit_normalizer(data), alpha=alpha),
            WeightedMeanWorst(0.5),
            lr=1e-3,
            val_objectives=tracked_objectives(False),
        )
        for epoch in range(2):
            want = single.train_epoch(data, data)
            got = stats[epoch][f"alpha={alpha:g}"]
            for key in want:
                assert got[key] == pytest.approx(want[key], rel=RTOL, abs=RTOL, nan_ok=True), key


def test_state_dict_resumes_exactly_and_fit_writes_one_folder_per_member(tmp_path):
    unbroken = population(SPMOLoss, {"alpha": [0.0, 0.5]})
    assert isinstance(unbroken, EpochTrainer)
    fit(unbroken, TRAIN, VAL, epochs=3, log_dir=tmp_path / "a", progress=False)
    resumed = population(SPMOLoss, {"alpha": [0.0, 0.5]})
    fit(
        resumed,
        TRAIN,
        VAL,
        epochs=2,
        log_dir=tmp_path / "b",
        checkpoint_dir=tmp_path / "ck",
        progress=False,
    )
    # a stale row of an epoch the checkpoint does not hold is dropped on resume
    stale = scalars_dir(tmp_path / "b") / "alpha=0.5" / "val_meta.csv"
    stale.write_text(stale.read_text() + "2,123.0\n")
    again = population(SPMOLoss, {"alpha": [0.0, 0.5]})
    fit(
        again,
        TRAIN,
        VAL,
        epochs=3,
        log_dir=tmp_path / "b",
        checkpoint_dir=tmp_path / "ck",
        progress=False,
    )
    a, b = scalars_dir(tmp_path / "a"), scalars_dir(tmp_path / "b")
    files = sorted(p.relative_to(a).as_posix() for p in a.rglob("*.csv"))
    assert "alpha=0.5/train_mean_branch.csv" in files and "val_meta.csv" in files
    assert files == sorted(p.relative_to(b).as_posix() for p in b.rglob("*.csv"))
    for name in files:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    for p, q in zip(unbroken.learners.parameters(), again.learners.parameters()):
        assert torch.equal(p, q)


def test_a_member_whose_loss_turns_nan_stops_and_the_others_go_on():
    coefficients = {"alpha": [0.5, 1e38]}  # 1e38 * worst overflows float32: inf, then NaN
    trainer = PopulationTrainer(
        IDMOLoss(model(), allow_alpha_above_one=True), coefficients, lr=1e-3, seed=5
    )
    before = [p.clone() for p in model().parameters()]
    histories = member_histories(trainer)
    assert trainer.failed == {"alpha=1e+38": 0}
    assert histories["alpha=1e+38"] == []  # failed in epoch 0: never reported
    reference = FixedAlphaTrainer(IDMOLoss(model(), alpha=0.5), lr=1e-3, seed=5)
    for got in histories["alpha=0.5"]:
        want = reference.train_epoch(TRAIN, VAL)
        assert got["train_nll_mean"] == pytest.approx(want["train_nll_mean"], rel=RTOL)
        assert math.isfinite(got["val_nll_mean"])
    # the failed member keeps the weights it started its failing epoch with
    for got, want in zip(trainer.load_member(1).parameters(), before):
        assert torch.equal(got, want)
    # restored from a state dict, it stays failed
    copy = PopulationTrainer(IDMOLoss(model(), allow_alpha_above_one=True), coefficients, lr=1e-3)
    copy.load_state_dict(trainer.state_dict())
    assert copy.failed == trainer.failed


def test_every_member_failing_stops_training():
    trainer = PopulationTrainer(
        IDMOLoss(model(), allow_alpha_above_one=True), {"alpha": [1e38, 2e38]}, lr=1e-3
    )
    with pytest.raises(TrainingError, match="every member"):
        trainer.train_epoch(TRAIN, VAL)


@pytest.mark.parametrize(
    ("loss", "coefficients", "message"),
    [
        (SPMOLoss, {}, "expected a mapping"),
        (SPMOLoss, {"alpha": []}, "population.alpha: expected at least one value"),
        (SPMOLoss, {"q": [0.1]}, "SPMOLoss declares no coefficient 'q'"),
        (MeanNLLLoss, {"alpha": [0.1]}, "its coefficients: none"),
        (SPMOLoss, {"alpha": [0.1, 0.1]}, "alpha=0.1 is given twice"),
        (SPMOLoss, {"alpha": [2.0]}, r"population.alpha: alpha must be in \[0, 1\]"),
        (SPMOLoss, {"alpha": 0.5}, "expected a list of values"),
    ],
)
def test_bad_populations_are_refused_in_one_line(loss, coefficients, message):
    with pytest.raises(ValueError, match=message) as info:
        population_members(loss(model()), coefficients)
    assert "\n" not in str(info.value)


def test_members_are_every_combination_in_order():
    members = population_members(SPMOLoss(model()), {"alpha": [0, 1], "beta": [1e-4, 1e-3]})
    assert members == [
        {"alpha": 0.0, "beta": 1e-4},
        {"alpha": 0.0, "beta": 1e-3},
        {"alpha": 1.0, "beta": 1e-4},
        {"alpha": 1.0, "beta": 1e-3},
    ]
