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
