"""LunarLander's reward and termination from the state against gymnasium's on recorded steps."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import RandomPolicy

from torchrl_bv.data import load_dataset
from torchrl_bv.envs import (
    LunarLanderReward,
    LunarLanderTermination,
    lunar_lander_fuel,
    lunar_lander_outcome,
    lunar_lander_shaping,
)
from torchrl_bv.envs.closed_loop import HeuristicPilot, make_lunar_lander, run_episode
from torchrl_bv.envs.lunar_lander import WOKEN_KEY

PAD = 0.2


@pytest.fixture(scope="module")
def recorded(datasets):
    """The pilot's dataset plus random (crashes, out of bounds) and heuristic episodes."""
    env = make_lunar_lander()
    keys = ["observation", "action", ("next", "observation"), ("next", "reward")]
    keys += [("next", "terminated"), "episode", "step"]
    random = RandomPolicy(env.action_spec)
    episodes = [
        run_episode(env, random, seed=s, max_steps=1000, episode=1000 + s) for s in range(8)
    ]
    episodes += [
        run_episode(env, HeuristicPilot(), seed=s, max_steps=1000, episode=2000 + s)
        for s in range(2)
    ]
    env.close()
    pilot = load_dataset(datasets["lunar_lander"], env_name="lunar_lander").data
    return torch.cat([pilot.select(*keys), *[e.select(*keys) for e in episodes]])


def _gym_reward(s, a, s2):
    """gymnasium 1.x LunarLander.step's reward of a non-terminal step, in float64 NumPy style."""
    import numpy as np

    def shaping(x):
        return (
            -100 * np.sqrt(x[0] ** 2 + x[1] ** 2)
            - 100 * np.sqrt(x[2] ** 2 + x[3] ** 2)
            - 100 * abs(x[4])
            + 10 * x[6]
            + 10 * x[7]
        )

    a = np.clip(a, -1, 1)
    m_power = (np.clip(a[0], 0.0, 1.0) + 1.0) * 0.5 if a[0] > 0 else 0.0
    s_power = np.clip(abs(a[1]), 0.5, 1.0) if abs(a[1]) > 0.5 else 0.0
    return shaping(s2) - shaping(s) - 0.3 * m_power - 0.03 * s_power


def test_reward_of_non_terminal_steps_equals_gymnasium(recorded):
    terminated = recorded["next", "terminated"].squeeze(-1)
    steps = recorded[~terminated]
    ours = LunarLanderReward()(steps).squeeze(-1)
    # only the outcome rules may differ, and they do not fire on these steps but for
    # states at rest or below the pad's height beside it (approximations, module doc)
    outcome = lunar_lander_outcome(steps["next", "observation"])
    normal = ~(outcome["at_rest"] | outcome["crashed"])
    assert normal.float().mean() > 0.9
    torch.testing.assert_close(
        ours[normal], steps["next", "reward"].squeeze(-1)[normal], atol=1e-4, rtol=0
    )
    # the slow reference, one step at a time, agrees with both
    obs, action, next_obs = (
        steps[k].double().numpy() for k in ("observation", "action", ("next", "observation"))
    )
    for i in torch.nonzero(normal).flatten()[:: max(1, int(normal.sum()) // 50)].tolist():
        assert abs(_gym_reward(obs[i], action[i], next_obs[i]) - float(ours[i])) < 1e-4


def test_terminal_steps_are_found_where_the_state_defines_them(recorded):
    terminated = recorded["next", "terminated"].squeeze(-1)
    reward = recorded["next", "reward"].squeeze(-1)
    end = recorded[terminated]
    next_obs = end["next", "observation"]
    ours = LunarLanderTermination()(end.clone()).squeeze(-1)
    ours_reward = LunarLanderReward()(end).squeeze(-1)
    x = next_obs[:, 0]
    oob = x.abs() >= 1.0
    asleep = (reward[terminated] == 100) & (next_obs[:, 6:8].amax(-1) > 0.5)
    crash_over_pad = (reward[terminated] == -100) & (x.abs() <= PAD)
    for kind in (oob, asleep, crash_over_pad):
        assert kind.any(), "the recorded episodes should hold every kind of ending"
        assert ours[kind].all()
        torch.testing.assert_close(ours_reward[kind], reward[terminated][kind])
    # Over the pad the hull rule finds the contact when it appears; gymnasium ends the
    # episode one or two steps later (Box2D begins contacts at the start of the next step)
    outcome = lunar_lander_outcome(recorded["next", "observation"])
    over_pad = recorded["next", "observation"][:, 0].abs() <= PAD
    early = torch.nonzero(outcome["crashed"] & over_pad & ~outcome["at_rest"] & ~terminated)
    episode, step = recorded["episode"], recorded["step"]
    for i in early.flatten().tolist():
        end = torch.nonzero((episode == episode[i]) & terminated).flatten()
        assert reward[end].item() == -100 and 0 < step[end].item() - step[i].item() <= 2


def test_hand_computed_terms():
    s = torch.tensor([0.3, 0.4, 0.0, -0.5, 0.1, 0.0, 1.0, 0.0])
    assert lunar_lander_shaping(s).item() == pytest.approx(-100 * 0.5 - 100 * 0.5 - 10 + 10)
    fuel = lunar_lander_fuel(torch.tensor([[0.5, 0.6], [2.0, -3.0], [0.0, 0.5]]))
    torch.testing.assert_close(fuel, torch.tensor([0.3 * 0.75 + 0.03 * 0.6, 0.33, 0.0]))
    # a crash and rest on the same step: rest wins (+100), as in gymnasium
    landed_low = torch.tensor([[0.5, -0.2, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0]])
    t = TensorDict(observation=torch.zeros(1, 8), action=torch.zeros(1, 2), batch_size=[1])
    t["next", "observation"] = landed_low
    outcome = lunar_lander_outcome(landed_low)
    assert outcome["crashed"].item() and outcome["at_rest"].item()
    assert LunarLanderReward()(t).item() == 100.0
    # the reward pays the outcome the termination wrote (here: none, though crashed)
    t["next", "out_of_bounds"] = t["next", "crashed"] = t["next", "at_rest"] = torch.tensor([False])
    assert LunarLanderReward()(t).item() == pytest.approx(
        (lunar_lander_shaping(landed_low) - lunar_lander_shaping(torch.zeros(8))).item()
    )


def test_options_are_checked():
    with pytest.raises(ValueError, match="rest_speed"):
        LunarLanderTermination(rest_speed=-1.0)
    with pytest.raises(ValueError, match="^end_when_woken must be a bool"):
        LunarLanderTermination(end_when_woken=1)
    with pytest.raises(ValueError, match="terminal_reward"):
        LunarLanderReward(terminal_reward=float("inf"))


def test_a_lander_firing_an_engine_is_not_at_rest():
    """gymnasium never puts a lander that fires to sleep: no +100, however still it stands.

    A planner whose imagined episode ended "at rest" while it kept firing the side engines
    stood still in the real environment until the episode timed out (issue #19).
    """
    import numpy as np
    from gymnasium.envs.box2d.lunar_lander import heuristic

    env = make_lunar_lander()
    gym_env = env._env.unwrapped
    s, _ = gym_env.reset(seed=0)
    while not lunar_lander_outcome(torch.from_numpy(s))["at_rest"]:
        s, _, terminated, _, _ = gym_env.step(heuristic(gym_env, s))
        assert not terminated
    steps = []
    for k in range(100):  # weak side-engine pulses, alternating: the lander stays put
        a = np.array([0.0, 0.51 if k % 2 else -0.51], dtype=np.float32)
        s2, r, terminated, _, _ = gym_env.step(a)
        assert not terminated and r < 100
        steps.append((torch.from_numpy(s), torch.from_numpy(a), torch.from_numpy(s2)))
        s = s2
    obs, action, next_obs = (torch.stack(x) for x in zip(*steps))
    t = TensorDict(observation=obs, action=action, batch_size=[100])
    t["next", "observation"] = next_obs
    assert lunar_lander_outcome(next_obs)["at_rest"].all()  # still, by the state alone
    assert not lunar_lander_outcome(next_obs, action)["at_rest"].any()
    # no +100: the imagined episode ends there, woken (a firing from a still lander)
    judged = t.clone()
    assert LunarLanderTermination()(judged).all() and judged["next", WOKEN_KEY].all()
    assert not judged["next", "at_rest"].any()
    assert (LunarLanderReward()(judged) < 100).all()
    assert not LunarLanderTermination(end_when_woken=False)(t.clone()).any()
    # with the engines off it falls asleep within Box2D's half second, and is at rest
    for _ in range(40):
        s2, r, terminated, _, _ = gym_env.step(np.zeros(2))
        if terminated:
            break
    assert terminated and r == 100
    rest = TensorDict(observation=torch.from_numpy(s), action=torch.zeros(2), batch_size=[])
    rest["next", "observation"] = torch.from_numpy(s2)
    assert LunarLanderTermination()(rest).item() and not rest["next", WOKEN_KEY].item()
    assert LunarLanderReward()(rest).item() == 100.0
    env.close()
