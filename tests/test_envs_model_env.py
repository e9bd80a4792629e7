"""The world model as a torchrl environment: batched steps equal calling the model by hand."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_bv.envs import (
    LunarLanderReward,
    LunarLanderTermination,
    ModelEnv,
    MPCPolicy,
    PursuitReward,
    make_planner,
)
from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel


def _lander_model(dtype=torch.float32):
    torch.manual_seed(0)
    model = GaussianWorldModel(8, 2, hidden_sizes=(16, 16)).to(dtype)
    data = TensorDict(observation=torch.randn(64, 8, dtype=dtype), batch_size=[64])
    data["action"] = torch.rand(64, 2, dtype=dtype) * 2 - 1
    data["next", "observation"] = data["observation"] + 0.05 * torch.randn(64, 8, dtype=dtype)
    return model.fit_normalizer(data)


def _fixed_actions(actions):
    """A policy that plays ``actions[:, t]`` at step ``t`` (a batch of action sequences)."""
    step = [0]

    def play(observation):
        action = actions[:, step[0]]
        step[0] += 1
        return action

    return TensorDictModule(play, in_keys=["observation"], out_keys=["action"])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("sample", [False, True])
def test_batched_rollout_equals_the_model_called_by_hand(dtype, sample):
    model = _lander_model(dtype)
    reward, termination = LunarLanderReward(), LunarLanderTermination(rest_speed=0.0)
    env = ModelEnv(model, reward, termination, sample=sample, action_bounds=(-1.0, 1.0))
    assert env.observation_spec["observation"].dtype == dtype
    assert env.action_spec.dtype == dtype and env.device == torch.device("cpu")
    batch, steps = 5, 4
    start = 0.1 * torch.randn(batch, 8, dtype=dtype)
    start[:, 1] += 1.0  # high above the pad, no legs down: no episode ends
    start[:, 6:] = 0.0
    actions = torch.rand(batch, steps, 2, dtype=dtype) * 2 - 1
    torch.manual_seed(7)
    rollout = env.rollout(
        steps,
        _fixed_actions(actions),
        tensordict=env.reset(TensorDict(observation=start, batch_size=[batch])),
        auto_reset=False,
        break_when_any_done=False,
    )
    assert rollout.batch_size == (batch, steps)
    torch.manual_seed(7)
    obs = start
    for t in range(steps):
        loc, scale = model.predict(obs, actions[:, t])
        nxt = loc + scale * torch.randn_like(loc) if sample else loc
        transition = TensorDict(observation=obs, action=actions[:, t], batch_size=[batch])
        transition["next", "observation"] = nxt
        torch.testing.assert_close(rollout["next", "observation"][:, t], nxt)
        assert rollout["next", "observation"].dtype == dtype
        torch.testing.assert_close(rollout["next", "reward"][:, t], reward(transition))
        ended = termination(transition.clone())
        assert torch.equal(rollout["next", "terminated"][:, t], ended)
        assert torch.equal(rollout["next", "done"][:, t], ended)
        assert not ended.any()  # else torchrl's rollout would reset those entries
        obs = nxt
    assert env.model_calls == steps and env.model_samples == steps * batch


def test_discrete_group_plays_the_argmax_of_flat_scores():
    torch.manual_seed(0)
    group = GaussianWorldModel(
        16, 5, group="adversary", n_agents=3, discrete_actions=True, hidden_sizes=(8,)
    )
    env = ModelEnv(group, PursuitReward())
    assert env.action_spec.shape == (15,)  # torchrl's planners need a 1-D action
    obs = torch.randn(4, 3, 16)
    scores = torch.randn(4, 15)
    td = env.reset(TensorDict({("adversary", "observation"): obs}, batch_size=[4]))
    td["action"] = scores
    out = env.step(td)["next"]
    moves = scores.reshape(4, 3, 5).argmax(-1)
    expected = group.predict(obs, moves)[0]
    torch.testing.assert_close(out["adversary", "observation"], expected)
    transition = TensorDict({("adversary", "observation"): obs}, batch_size=[4])
    transition["next", "adversary", "observation"] = expected
    torch.testing.assert_close(out["reward"], PursuitReward()(transition))


@pytest.mark.parametrize("particles", [1, 3])
def test_one_batched_model_call_per_imagined_step(particles):
    """CEM: iterations x horizon network calls per real step, each on the whole population
    (times the particles: population x particles trajectories in one call)."""
    model = _lander_model()
    env = ModelEnv(model, LunarLanderReward(), LunarLanderTermination(), action_bounds=(-1, 1))
    horizon, population, iterations = 6, 32, 3
    planner = make_planner(
        env,
        horizon=horizon,
        population=population,
        iterations=iterations,
        elites=4,
        particles=particles,
    )
    policy = MPCPolicy(planner)
    batches = []
    handle = model.net.register_forward_pre_hook(lambda m, args: batches.append(args[0].shape))
    try:
        out = policy(TensorDict(observation=torch.zeros(8) + 0.5, batch_size=[]))
    finally:
        handle.remove()
    assert out["action"].shape == (2,) and out["action"].abs().max() <= 1
    assert len(batches) == iterations * horizon
    batch = (population,) if particles == 1 else (population, particles)
    assert all(shape[:-1] == batch for shape in batches)
    assert policy.planning_calls == 1 and policy.planning_seconds > 0
    assert policy.env.model_calls == iterations * horizon
    assert policy.env.model_samples == iterations * horizon * population * particles


def test_refusals_and_resets():
    model = _lander_model()
    groups = MultiGroupWorldModel(
        {
            name: GaussianWorldModel(4, 5, group=name, n_agents=n, discrete_actions=True)
            for name, n in (("adversary", 2), ("agent", 1))
        }
    )
    with pytest.raises(ValueError, match="one agent group"):
        ModelEnv(groups, PursuitReward())
    with pytest.raises(ValueError, match="low < high"):
        ModelEnv(model, LunarLanderReward(), action_bounds=(1.0, -1.0))
    with pytest.raises(ValueError, match="start observation"):
        ModelEnv(model, LunarLanderReward()).reset()
    # torchrl's rollout resets ended trajectories; without start states, to zeros
    ends = ModelEnv(model, LunarLanderReward(), lambda t: torch.ones(t.shape + (1,), dtype=bool))
    start = TensorDict(observation=torch.ones(2, 8), batch_size=[2])
    rollout = ends.rollout(2, tensordict=ends.reset(start), break_when_any_done=False)
    assert rollout["next", "done"].all() and not rollout["observation"][:, 1].any()
    starts = TensorDict(observation=torch.arange(24.0).reshape(3, 8), batch_size=[3])
    env = ModelEnv(model, LunarLanderReward(), start_states=starts, batch_size=[4])
    first = env.reset()["observation"]
    assert first.shape == (4, 8)
    assert all(any(torch.equal(row, s) for s in starts["observation"]) for row in first)
