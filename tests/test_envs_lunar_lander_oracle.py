"""The LunarLander oracle (gymnasium's simulation as a planning model) against the real env."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_bv.envs import LunarLanderReward, LunarLanderTermination, ModelEnv
from torchrl_bv.envs.lunar_lander_oracle import (
    LunarLanderOracle,
    OracleReward,
    OracleTermination,
    _MeanDispersion,
    observe,
)


def _real(seed):
    import gymnasium as gym

    env = gym.make("LunarLander-v3", continuous=True).unwrapped
    obs, _ = env.reset(seed=seed)
    return env, obs


def _heuristic_noisy(env, s, rng):
    from gymnasium.envs.box2d.lunar_lander import heuristic

    return np.clip(heuristic(env, s) + rng.normal(0.0, 0.3, 2), -1.0, 1.0)


def _random(env, s, rng):
    return rng.uniform(-1.0, 1.0, 2)


def _one_step_gaps(seed, policy):
    """Per recorded step: |prediction - next obs| of three oracles, rewards, flags."""
    env, s = _real(seed)
    rng = np.random.default_rng(seed)
    exact = LunarLanderOracle(seed, source=env, dispersion=True)
    mean = LunarLanderOracle(seed, source=env)
    blind = LunarLanderOracle(seed, dispersion=True)  # the observation alone
    rows = []
    for t in range(1000):
        a = policy(env, s, rng)
        exact.copy_generator(env)
        blind.copy_generator(env)
        obs, act = torch.from_numpy(s), torch.from_numpy(a.astype(np.float32))
        predictions = []
        for oracle in (exact, mean, blind):
            predictions.append(oracle.predict(obs, act)[0].numpy())
            oracle._last[:] = np.nan  # every step from the recorded state, not continued
        s2, r, terminated, _, _ = env.step(a)
        rows.append(
            {
                "gaps": [float(np.abs(p - s2).max()) for p in predictions],
                "reward_gap": abs(float(exact.last_reward) - r),
                "terminated": (bool(exact.last_terminated), terminated),
                "asleep": not env.lander.awake,
                "contact": bool(s[6] or s[7] or s2[6] or s2[7]),
                "t": t,
            }
        )
        s = s2
        if terminated:
            break
    env.close()
    return rows


@pytest.fixture(scope="module")
def gaps():
    """Two noisy heuristic landings and two random flights (crashes, out of bounds)."""
    return [
        row
        for seed in (1000, 1001)
        for policy in (_heuristic_noisy, _random)
        for row in _one_step_gaps(seed, policy)
    ]


def test_the_real_state_and_draws_reproduce_the_next_observation(gaps):
    # the full state of the real bodies and the real engine draws: float32 rounding,
    # gymnasium's reward and termination, on every step but the one the real lander
    # falls asleep on (Box2D's sleep timer is not copied: the copy stays awake)
    awake = [row for row in gaps if not row["asleep"]]
    assert len(awake) > 500 and len(gaps) - len(awake) >= 1
    assert max(row["gaps"][0] for row in awake) < 1e-6
    assert max(row["reward_gap"] for row in awake) < 1e-4
    assert all(ours == theirs for row in awake for ours, theirs in [row["terminated"]])
    ends = [row["terminated"][1] for row in awake]
    assert sum(ends) >= 2  # crashes or out of bounds among them
    for row in gaps:
        if row["asleep"]:
            assert row["terminated"] == (False, True)


def test_the_mean_dispersion_is_the_engines_noise_only(gaps):
    # the engines' random dispersion (up to +-50% of the main engine's impulse) is what
    # the deterministic oracle leaves out; without thrust it does not matter
    awake = [row["gaps"][1] for row in gaps if not row["asleep"]]
    assert 1e-3 < max(awake) < 0.1
    assert np.median(awake) < 1e-2


def test_the_observation_alone_maps_a_flying_lander_exactly(gaps):
    # legs settled at their joint angles (after ~25 steps) and no contact on either side
    flying = [row["gaps"][2] for row in gaps if row["t"] >= 30 and not row["contact"]]
    assert len(flying) > 300
    assert max(flying) < 1e-4
    # before the legs settle the legs' hidden angle shows
    early = [row["gaps"][2] for row in gaps if row["t"] < 20]
    assert max(early) > 1e-4


def test_rows_continue_their_own_simulation_through_contact():
    """Continued predictions are the real simulation itself (both without dispersion)."""
    env, s = _real(7)
    env.np_random = _MeanDispersion()
    oracle = LunarLanderOracle(7, source=env)
    obs = torch.from_numpy(s)
    rng = np.random.default_rng(0)
    real_rewards, rewards = [], []
    for _ in range(150):  # falls, touches down or crashes
        a = rng.uniform(-1.0, 1.0, 2).astype(np.float32)
        a[0] = min(a[0], 0.3)
        obs, _ = oracle.predict(obs, torch.from_numpy(a))
        rewards.append(float(oracle.last_reward))
        s2, r, terminated, _, _ = env.step(a)
        real_rewards.append(r)
        assert np.array_equal(obs.numpy(), s2)
        if terminated:
            assert bool(oracle.last_terminated)
            break
    assert oracle.counts == {"continued": len(rewards) - 1, "source": 1, "observation": 0}
    assert any(s2[6:8]) or terminated
    np.testing.assert_allclose(rewards, real_rewards, atol=1e-9)
    env.close()


def test_a_batch_predicts_each_row_as_alone():
    env, s = _real(3)
    states = []
    for _ in range(40):
        s, *_ = env.step(np.array([0.2, 0.0]))
        states.append(s)
    env.close()
    obs = torch.from_numpy(np.stack(states[-3:]))
    actions = torch.tensor([[1.0, 0.0], [0.0, -1.0], [-1.0, 0.7]])
    batch, _ = LunarLanderOracle(3).predict(obs, actions)
    alone = [LunarLanderOracle(3).predict(o, a)[0] for o, a in zip(obs, actions)]
    torch.testing.assert_close(batch, torch.stack(alone), rtol=0, atol=0)


def test_the_oracles_reward_and_termination_in_a_model_env():
    env, s = _real(11)
    env.np_random = _MeanDispersion()
    oracle = LunarLanderOracle(11, source=env)
    dream = ModelEnv(
        oracle, OracleReward(oracle), OracleTermination(oracle), action_bounds=(-1.0, 1.0)
    )
    actions = torch.rand(60, 2) * 2 - 1
    start = dream.reset(TensorDict(observation=torch.from_numpy(s), batch_size=[]))
    rollout = dream.rollout(60, policy=_Replay(actions), tensordict=start, auto_reset=False)
    real = [env.step(a.numpy()) for a in actions[: rollout.shape[0]]]
    np.testing.assert_array_equal(rollout["next", "observation"].numpy(), [r[0] for r in real])
    np.testing.assert_allclose(
        rollout["next", "reward"].squeeze(-1).numpy(), [r[1] for r in real], atol=1e-4
    )
    assert rollout["next", "terminated"].squeeze(-1).tolist() == [r[2] for r in real]
    # the registry's reward from states runs on it too
    registry = ModelEnv(
        oracle, LunarLanderReward(), LunarLanderTermination(), action_bounds=(-1.0, 1.0)
    )
    assert registry.rollout(3, tensordict=start.clone(), auto_reset=False).shape == (3,)
    env.close()


class _Replay:
    def __init__(self, actions):
        self.actions, self.t = actions, 0

    def __call__(self, td):
        td.set("action", self.actions[self.t])
        self.t += 1
        return td


def test_observe_is_gymnasiums_observation():
    env, s = _real(5)
    for _ in range(30):
        assert np.array_equal(observe(env), s)
        s, *_ = env.step(np.array([0.6, -0.8]))
    env.close()


def test_refusals():
    env, _ = _real(5)
    oracle = LunarLanderOracle(6, source=env)
    with pytest.raises(ValueError, match="^source: its terrain is not that of seed 6"):
        oracle.predict(torch.from_numpy(observe(env)), torch.zeros(2))
    env.close()
    with pytest.raises(ValueError, match="^source: expected a LunarLander"):
        LunarLanderOracle(0, source=object())
    with pytest.raises(ValueError, match="^seed: expected an integer"):
        LunarLanderOracle(1.5)
    with pytest.raises(ValueError, match="^copy_generator: "):
        LunarLanderOracle(0).copy_generator(env)
    with pytest.raises(ValueError, match="expected observations"):
        LunarLanderOracle(0).predict(torch.zeros(7), torch.zeros(2))
