"""Real-environment episodes through the registry: every yardstick of every environment.

Each registered environment's real environment, yardsticks and scorer are used exactly as
``torchrl-bv evaluate`` uses them (issue #18: the predator-prey ``random`` yardstick ended in
a traceback), and the scorer's record holds the metrics the registry declares.
"""

import pytest
import torch

from torchrl_bv.environments import ENVIRONMENTS, YARDSTICKS
from torchrl_bv.envs.episodes import (
    HeuristicPilot,
    run_episode,
    scripted_controller,
    timed_out,
)

STEPS = 6
CASES = [(env, name) for env in ENVIRONMENTS.values() for name in env.yardstick_names]


def test_every_environment_has_every_yardstick_name():
    assert YARDSTICKS == ("heuristic", "random")
    assert all(env.yardstick_names == YARDSTICKS for env in ENVIRONMENTS.values())


@pytest.mark.parametrize(("env", "name"), CASES, ids=[f"{e.name}-{n}" for e, n in CASES])
def test_every_yardstick_runs_two_short_scored_episodes(env, name):
    real = env.make_real_env()
    try:
        policy = env.yardstick(name, real)
        episodes = [
            run_episode(real, policy, seed=100 + i, max_steps=STEPS, episode=i) for i in range(2)
        ]
        again = run_episode(real, policy, seed=100, max_steps=STEPS)
    finally:
        real.close()
    for i, episode in enumerate(episodes):
        assert episode.shape[0] <= STEPS
        assert episode["step"].tolist() == list(range(episode.shape[0]))
        assert episode["episode"].eq(i).all()
        record = env.score(episode)
        assert record["steps"] == episode.shape[0]
        assert {m.key for m in env.metrics} <= set(record), "the scorer misses a declared metric"
        for metric in env.metrics:
            value = record[metric.key]
            if metric.rate:
                assert isinstance(value, bool), metric.key
            else:
                assert value is None or isinstance(value, (int, float)), metric.key
        # a short episode that did not terminate ran to max_steps and timed out
        assert record["timeout"] == (not bool(episode["next", "terminated"][-1]))
        if episode.shape[0] < STEPS:
            assert not record["timeout"]
    # the same seed gives the same episode (the environment and torch are both seeded)
    for key in episodes[0].keys(include_nested=True, leaves_only=True):
        torch.testing.assert_close(again[key], episodes[0][key], rtol=0, atol=0)


def test_random_predators_keep_the_scripted_prey():
    env = ENVIRONMENTS["predator_prey"]
    real = env.make_real_env()
    try:
        episode = run_episode(real, env.yardstick("random", real), seed=3, max_steps=25)
    finally:
        real.close()
    # the prey's moves are the scripted controller's on the same observations ...
    replay = scripted_controller()(
        episode.select(("agent", "observation"), ("adversary", "observation")).clone()
    )
    torch.testing.assert_close(episode["agent", "action"], replay["agent", "action"])
    # ... the predators' are not (25 x 3 uniform draws from 5 moves)
    assert not torch.equal(episode["adversary", "action"], replay["adversary", "action"])
    assert set(episode["adversary", "action"].unique().tolist()) == {0, 1, 2, 3, 4}


def test_timeout_is_false_for_a_terminated_episode_and_true_at_the_step_limit():
    env = ENVIRONMENTS["lunar_lander"]
    real = env.make_real_env()
    try:
        landed = run_episode(real, HeuristicPilot(), seed=0, max_steps=1000)
        cut = run_episode(real, HeuristicPilot(), seed=0, max_steps=50)
    finally:
        real.close()
    assert landed.shape[0] < 1000 and not timed_out(landed)
    assert env.score(landed)["success"] and not env.score(landed)["timeout"]
    assert cut.shape[0] == 50 and timed_out(cut) and env.score(cut)["timeout"]
    outcomes = ("landed", "crashed", "out_of_bounds", "timeout")
    assert [env.score(cut)[k] for k in outcomes] == [False, False, False, True]


def _hand_made_lunar_lander_episode(final, legs_from=None, *, last_reward=-100.0, steps=5):
    """An episode in run_episode's layout with the states set by hand (issue #18)."""
    from tensordict import TensorDict

    nxt = torch.zeros(steps, 8)
    nxt[:, 1] = torch.linspace(1.0, 0.2, steps)  # descending
    nxt[-1] = torch.tensor(final)
    if legs_from is not None:
        nxt[legs_from:, 6] = 1.0  # the left leg down from this step (0-based) on
    reward = torch.full((steps, 1), -1.0)
    reward[-1] = last_reward
    terminated = torch.zeros(steps, 1, dtype=torch.bool)
    terminated[-1] = last_reward != 0.0
    return TensorDict(
        observation=torch.zeros(steps, 8),
        action=torch.zeros(steps, 2),
        next=TensorDict(
            observation=nxt, reward=reward, terminated=terminated, done=terminated.clone(),
            batch_size=[steps],
        ),
        batch_size=[steps],
    )  # fmt: skip


def test_lunar_lander_graded_metrics_by_hand():
    """Final distance to the pad, final speed and steps to leg contact on set states."""
    env = ENVIRONMENTS["lunar_lander"]
    # crash at x = 0.3, y = -0.4 with (vx, vy) = (0.06, -0.08); leg down after step 3 of 5
    crash = _hand_made_lunar_lander_episode(
        [0.3, -0.4, 0.06, -0.08, 0.5, 0.0, 0.0, 1.0], legs_from=2
    )
    record = env.score(crash)
    assert record["final_distance"] == pytest.approx(0.5)  # sqrt(0.3^2 + 0.4^2)
    assert record["final_speed"] == pytest.approx(0.1)  # sqrt(0.06^2 + 0.08^2)
    assert record["air_steps"] == 3 and record["touched_down"]
    assert record["crashed"] and not record["success"] and record["return"] == -104.0
    # a flight that never touched down and timed out: in the air for all its 7 steps
    hover = _hand_made_lunar_lander_episode(
        [-0.6, 0.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], last_reward=0.0, steps=7
    )
    record = env.score(hover)
    assert record["air_steps"] == 7 and not record["touched_down"] and record["timeout"]
    assert record["final_distance"] == pytest.approx(1.0) and record["final_speed"] == 0.0
    # at rest on the pad: distance and speed 0, the leg touched on the first step
    rest = _hand_made_lunar_lander_episode([0.0] * 6 + [1.0, 1.0], legs_from=0, last_reward=100.0)
    record = env.score(rest)
    assert record["success"] and record["air_steps"] == 1
    assert record["final_distance"] == 0.0 and record["final_speed"] == 0.0
    # every graded metric is declared in the registry (so evaluate and the report use it)
    declared = {m.key: m for m in env.metrics}
    for key in ("final_distance", "final_speed", "air_steps"):
        assert not declared[key].rate and declared[key].figure
