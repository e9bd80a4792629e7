"""The closed-loop meta-objective: seeded MPC episodes in the real environment, per round."""

import copy
import dataclasses

import pytest
import torch
from tensordict import TensorDict

from torchrl_bv import environments
from torchrl_bv.envs.episodes import lunar_lander_metrics, make_lunar_lander, run_episode
from torchrl_bv.meta import (
    ClosedLoopScore,
    FixedAlphaTrainer,
    TwinMetaOptimizer,
    WeightedMeanWorst,
)
from torchrl_bv.meta.closed_loop import check_closed_loop_options
from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import IDMOLoss, MeanNLLLoss
from torchrl_bv.report import read_scalar_csv

PLANNER = {"horizon": 3, "population": 8, "iterations": 1, "elites": 2}


def _lander(seed=0):
    torch.manual_seed(seed)
    return GaussianWorldModel(8, 2, hidden_sizes=(16,))


@pytest.fixture
def score():
    objective = ClosedLoopScore("lunar_lander", episodes=2, seed=50, max_steps=12, planner=PLANNER)
    yield objective
    objective.close()


def test_same_model_same_round_same_value_and_identical_twins_agree(score):
    model = _lander()
    score.begin_round(4)
    first = score(model, None)
    returns = [r["return"] for r in score.last_records]
    assert len(set(returns)) == 2  # two different episodes, not a constant
    assert score(model, None) == first  # deterministic under its seeds
    twin = copy.deepcopy(model)  # another object with the same parameters: the same episodes
    assert score(twin, None) == first
    assert [r["return"] for r in score.last_records] == returns
    with torch.no_grad():  # a different model flies differently in the same round
        next(twin.parameters()).add_(0.5)
    assert score(twin, None) != first


def test_value_is_the_negated_mean_return_of_the_seeded_episodes(score):
    model = _lander()
    score.begin_round(3)
    assert score.episode_seeds() == [50 + 3 * 2, 50 + 3 * 2 + 1]
    value = score(model, None)
    # the same episodes flown directly: the registry's planning policy, seeded episodes
    policy, _ = environments.get_environment("lunar_lander").mpc_policy(model, score.planner)
    env = make_lunar_lander()
    returns = [
        lunar_lander_metrics(run_episode(env, policy, seed=s, max_steps=12))["return"]
        for s in (56, 57)
    ]
    env.close()
    assert value == pytest.approx(-sum(returns) / 2, rel=1e-12, abs=1e-12)
    assert [r["return"] for r in score.last_records] == returns
    assert [r["seed"] for r in score.last_records] == [56, 57]
    assert score.env_steps == 24  # no episode of 12 steps ends earlier here
    assert all(r["steps"] == 12 for r in score.last_records)


def test_new_seeds_each_round_and_a_round_repeats(score):
    model = _lander()
    score.begin_round(0)
    round0 = score(model, None)
    score.begin_round(1)
    assert score.episode_seeds() == [52, 53]
    round1 = score(model, None)
    assert round1 != round0
    score.begin_round(0)  # e.g. a resumed run: the same round, the same episodes
    assert score(model, None) == round0


def test_leaves_torch_global_random_state_alone(score):
    model = _lander()
    torch.manual_seed(7)
    expected = torch.rand(3)
    torch.manual_seed(7)
    score(model, None)
    torch.testing.assert_close(torch.rand(3), expected)


def test_stats_report_the_cost_since_the_previous_call(score):
    model = _lander()
    assert score.stats() == {"meta_env_steps": 0.0, "meta_planning_seconds": 0.0}
    score(model, None)
    score(model, None)
    stats = score.stats()
    assert stats["meta_env_steps"] == 48.0 == score.env_steps
    assert stats["meta_planning_seconds"] > 0.0
    assert stats["meta_planning_seconds"] == score.planning_cpu_seconds
    assert score.stats() == {"meta_env_steps": 0.0, "meta_planning_seconds": 0.0}


def test_minimised_scores_are_not_negated():
    model = _lander()
    kwargs = {"episodes": 1, "seed": 3, "max_steps": 5, "planner": PLANNER}
    up = ClosedLoopScore("lunar_lander", score="final_distance", **kwargs)
    down = ClosedLoopScore("lunar_lander", score="final_distance", maximize=False, **kwargs)
    distance = down(model, None)
    assert distance == down.last_records[0]["final_distance"] > 0
    assert up(model, None) == -distance
    up.close()
    down.close()


@pytest.mark.parametrize(
    "options,message",
    [
        ({"episodes": 0}, "episodes: expected an integer >= 1, got 0."),
        ({"episodes": -2}, "episodes: expected an integer >= 1, got -2."),
        ({"episodes": True}, "episodes: expected an integer >= 1, got True."),
        ({"seed": -1}, "seed: expected an integer in [0, 2**64 - 1], got -1."),
        ({"max_steps": 0}, "max_steps: expected null or an integer >= 1, got 0."),
        ({"score": "captures"}, "score: expected a closed-loop metric of lunar_lander"),
        ({"maximize": "yes"}, "maximize: expected true or false, got 'yes'."),
        ({"planner": {"elites": 99}}, "planner.elites: expected at most population (50), got 99."),
        ({"planner": {"depth": 3}}, "planner.depth: not a planner option"),
        ({"env": "mars"}, "env: unknown environment 'mars'"),
    ],
)
def test_bad_options_are_refused_naming_the_option(options, message):
    options = {"env": "lunar_lander", **options}
    with pytest.raises(ValueError) as info:
        ClosedLoopScore(**options)
    assert str(info.value).startswith(message), str(info.value)


def test_other_world_options_are_refused():
    with pytest.raises(ValueError, match=r"^env_kwargs: .*'knn_mode': 'compact'"):
        check_closed_loop_options("predator_prey", env_kwargs={"knn_mode": "compact"})
    check_closed_loop_options("predator_prey", env_kwargs={"knn_mode": "masked", "radius": None})


@pytest.fixture
def no_planning_reward(monkeypatch):
    entry = environments.ENVIRONMENTS["predator_prey"]
    monkeypatch.setitem(
        environments.ENVIRONMENTS, "predator_prey", dataclasses.replace(entry, reward="")
    )


def test_an_environment_without_planning_reward_is_refused(no_planning_reward):
    with pytest.raises(ValueError, match="^env: predator_prey has no planning reward"):
        ClosedLoopScore("predator_prey")


# ------------------------------------------------------------------ the trainers' protocol
class _Recorder:
    """A meta-objective that records the rounds it is told of and when it is called."""

    def __init__(self):
        self.announced, self.calls, self.round = [], [], None

    def begin_round(self, index):
        self.announced.append(index)
        self.round = index

    def __call__(self, model, data):
        self.calls.append(self.round)
        return float(self.round)

    def stats(self):
        return {"meta_env_steps": len(self.calls)}


def _transitions(n):
    obs, act = torch.randn(n, 2), torch.randn(n, 1)
    nxt = TensorDict(observation=obs + 0.1 * act, batch_size=[n])
    return TensorDict(observation=obs, action=act, next=nxt, batch_size=[n])


def _twin_trainer(objective):
    torch.manual_seed(0)
    train = _transitions(256)  # 4 batches of 64, 2 rounds of 2 batches per epoch
    model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(train)
    trainer = TwinMetaOptimizer(
        IDMOLoss(model), objective, lr=1e-3, num_samples=2, meta_every=2, val_statistics=False
    )
    return trainer, train


def test_twin_trainer_announces_every_round_before_scoring_its_twins():
    objective = _Recorder()
    trainer, train = _twin_trainer(objective)
    val = _transitions(32)
    stats = trainer.train_epoch(train, val)
    assert objective.announced == [0, 1]
    assert objective.calls == [0, 0, 0, 1, 1, 1]  # three twins per round, after its announce
    assert stats["meta_env_steps"] == 6.0  # the objective's stats() merged into the epoch's
    assert stats["val_meta"] == 1.0
    trainer.train_epoch(train, val)
    assert objective.announced == [0, 1, 2, 3]
    # a resumed trainer continues the round count from its restored epoch
    resumed_objective = _Recorder()
    resumed, _ = _twin_trainer(resumed_objective)
    resumed.load_state_dict(trainer.state_dict())
    resumed.train_epoch(train, val)
    assert resumed_objective.announced == [4, 5]


def test_fixed_alpha_trainer_announces_one_round_per_epoch():
    objective = _Recorder()
    torch.manual_seed(0)
    train = _transitions(128)
    model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(train)
    trainer = FixedAlphaTrainer(MeanNLLLoss(model), objective, lr=1e-3, val_statistics=False)
    for epoch in range(2):
        stats = trainer.train_epoch(train, _transitions(16))
        assert stats["val_meta"] == float(epoch)
        assert stats["meta_env_steps"] == float(epoch + 1)
    assert objective.announced == objective.calls == [0, 1]


def test_objectives_without_the_protocol_log_no_cost():
    torch.manual_seed(0)
    train = _transitions(128)
    model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(train)
    stats = FixedAlphaTrainer(MeanNLLLoss(model), WeightedMeanWorst(0.5)).train_epoch(
        train, _transitions(16)
    )
    assert "meta_env_steps" not in stats and "meta_planning_seconds" not in stats


# ------------------------------------------------------------------ the command line
def _one_line_error(status, err, needle):
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert needle in lines[0], lines[0]


def test_train_with_the_closed_loop_meta_objective_logs_its_cost(cli, tmp_path, datasets):
    run_dir = tmp_path / "run"
    status, _, err = cli(
        "train",
        "recipe=predator_prey/spmo_mo",
        "meta_objective=closed_loop",
        "profile=smoke",
        f"dataset.path={datasets['predator_prey']}",
        "meta_objective.episodes=1",
        "meta_objective.planner.horizon=2",
        "meta_objective.planner.population=8",
        "meta_objective.planner.elites=2",
        "meta_objective.planner.iterations=1",
        f"hydra.run.dir={run_dir}",
    )
    assert status == 0, err
    scalars = {p.stem: read_scalar_csv(p) for p in (run_dir / "logs").rglob("scalars/*.csv")}
    # per epoch: 2 twins x 1 episode x 25 predator-prey steps
    assert scalars["meta_env_steps"] == {0: 50.0, 1: 50.0}
    assert all(v > 0 for v in scalars["meta_planning_seconds"].values())
    # the value is minus the mean return, which is 10 per capture (so a multiple of 10)
    assert all(v <= 0 and v % 10 == 0 for v in scalars["val_meta"].values())


def test_closed_loop_options_are_refused_before_anything_runs(cli, tmp_path):
    run_dir = tmp_path / "run"
    status, _, err = cli(
        "train",
        "meta_objective=closed_loop",
        "meta_objective.episodes=0",
        f"hydra.run.dir={run_dir}",
    )
    _one_line_error(status, err, "meta_objective.episodes: expected an integer >= 1, got 0.")
    status, _, err = cli(
        "train",
        "meta_objective=closed_loop",
        "meta_objective.planner.population=4",
        f"hydra.run.dir={run_dir}",
    )
    _one_line_error(status, err, "meta_objective.planner.elites: expected at most population (4)")
    status, _, err = cli(
        "train", "meta_objective=closed_loop", "+meta_objective.depth=3", f"hydra.run.dir={run_dir}"
    )
    _one_line_error(status, err, "meta_objective.depth: not an option of the closed-loop")
    assert not run_dir.exists()


def test_closed_loop_needs_a_planning_reward(cli, tmp_path, no_planning_reward):
    run_dir = tmp_path / "run"
    status, _, err = cli(
        "train",
        "recipe=predator_prey/spmo_mo",
        "meta_objective=closed_loop",
        f"hydra.run.dir={run_dir}",
    )
    _one_line_error(status, err, "meta_objective.env: predator_prey has no planning reward")
    assert not run_dir.exists()


@pytest.mark.parametrize("env,max_steps", [("lunar_lander", 200), ("predator_prey", 25)])
def test_recipe_takes_the_environment_and_partner_from_the_recipe(env, max_steps):
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from torchrl_bv.experiment.build import build
    from torchrl_bv.experiment.rundir import register_resolvers
    from torchrl_bv.experiment.schema import register_schemas

    register_schemas()
    register_resolvers()
    GlobalHydra.instance().clear()
    with initialize_config_module("torchrl_bv.recipes", version_base="1.3"):
        cfg = compose("train", [f"recipe={env}/spmo_mo", "meta_objective=closed_loop"])
    GlobalHydra.instance().clear()
    objective = build("meta_objective", cfg.meta_objective)
    assert isinstance(objective, ClosedLoopScore)
    assert (objective.env, objective.max_steps, objective.episodes) == (env, max_steps, 4)
    assert objective.operator == dict(cfg.dataset.operator)
    assert objective.planner["population"] == 50 and objective.planner["name"] == "cem"
