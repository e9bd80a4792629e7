"""Planning with particles (PETS): equal to a slow per-particle loop on a hand-set linear system."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_bv.envs import ModelEnv, MPCPolicy, make_planner
from torchrl_bv.envs.model_env import lower_tail_weights
from torchrl_bv.objectives import functional as F

A = torch.tensor([[1.0, 0.1], [0.0, 0.9]])
B = torch.tensor([[0.0], [0.2]])
SIGMA = torch.tensor([0.05, 0.3])
CEILING = 1.0  # a particle whose second coordinate reaches it ends (terminates)


class _Keys:
    observation = "observation"
    action = "action"


class LinearGaussian(nn.Module):
    """A hand-written world model: s' ~ N(A s + B a, diag(SIGMA^2)), known loc and scale."""

    observation_dim, action_dim = 2, 1

    def __init__(self):
        super().__init__()
        self.tensor_keys = _Keys()
        self.register_buffer("a", A.clone())

    def submodels(self):
        return [self]

    def predict(self, observation, action):
        loc = observation @ A.T + action @ B.T
        return loc, SIGMA.expand_as(loc)


def _reward(transition):
    nxt = transition["next", "observation"]
    return -(nxt[..., :1] - 1.0).square() - 0.1 * transition["action"].square()


def _termination(transition):
    return transition["next", "observation"][..., 1:] >= CEILING


def _env(**kwargs):
    return ModelEnv(LinearGaussian(), _reward, _termination, action_bounds=(-1.0, 1.0), **kwargs)


def _lower_cvar(values, q):
    """The mean of the worst q-fraction of a list of floats, by hand (t = max(q n, 1))."""
    t = max(q * len(values), 1.0)
    return sum(min(max(t - j, 0.0), 1.0) * v for j, v in enumerate(sorted(values))) / t


def _slow_returns(start, actions, particles, noise):
    """Per-particle returns, one particle at a time, with the given draws ``noise[t][k, p]``."""
    returns = torch.zeros(len(start), particles)
    ended = torch.zeros(len(start), particles, dtype=torch.bool)
    for k in range(len(start)):
        for p in range(particles):
            s, total, done = start[k].clone(), 0.0, False
            for t in range(actions.shape[1]):
                a = actions[k, t]
                nxt = A @ s + B @ a + SIGMA * noise[t][k, p]
                if not done:
                    total += float(-((nxt[0] - 1.0) ** 2) - 0.1 * a[0] ** 2)
                    done = bool(nxt[1] >= CEILING)
                s = nxt
            returns[k, p], ended[k, p] = total, done
    return returns, ended


def _fixed_actions(actions):
    step = [0]

    def play(observation):
        step[0] += 1
        return actions[:, step[0] - 1]

    return TensorDictModule(play, in_keys=["observation"], out_keys=["action"])


@pytest.mark.parametrize("particles", [3, 8])
@pytest.mark.parametrize("risk_q", [1.0, 0.5, 0.3, 0.01])
def test_particle_rollout_scores_equal_a_per_particle_loop(particles, risk_q):
    k, steps = 4, 5
    g = torch.Generator().manual_seed(1)
    start = torch.randn(k, 2, generator=g) * 0.3
    start[:, 1] += 0.6  # some particles reach the ceiling within the horizon, some not
    actions = torch.rand(k, steps, 1, generator=g) * 2 - 1
    env = _env(particles=particles, risk_q=risk_q)
    torch.manual_seed(3)
    noise = [torch.randn(k, particles, 2) for _ in range(steps)]  # the env's draws, in order
    torch.manual_seed(3)
    rollout = env.rollout(
        steps,
        _fixed_actions(actions),
        tensordict=TensorDict(observation=start, batch_size=[k]),
        auto_reset=False,
        break_when_any_done=False,
    )
    returns, ended = _slow_returns(start, actions, particles, noise)
    assert 0 < int(ended.sum()) < ended.numel()  # the per-particle ends are exercised
    expected = torch.tensor([_lower_cvar(returns[i].tolist(), risk_q) for i in range(k)])
    assert rollout.batch_size == (k, steps) and rollout.names[-1] == "time"
    torch.testing.assert_close(rollout["next", "reward"].sum((1, 2)), expected)
    # the same by the library's CVaR of losses (worst = highest), on the negated returns
    cvar = torch.stack([-F.column_cvar(-returns[i].unsqueeze(-1), q=risk_q)[0] for i in range(k)])
    torch.testing.assert_close(expected, cvar)
    # a candidate is done once all its particles are; the particles keep their own flags
    torch.testing.assert_close(rollout["next", "done"][:, -1, 0], ended.all(-1))
    assert rollout["particles"].batch_size == (k, steps, particles)
    assert torch.equal(
        rollout["particles", "action"], actions.unsqueeze(2).expand(k, steps, particles, 1)
    )
    assert torch.equal(rollout["action"], actions)
    # one model call per step on all candidates x particles
    assert env.model_calls == steps and env.model_samples == steps * k * particles


def test_first_step_of_each_particle_is_its_own_gaussian_draw():
    env = _env(particles=6)
    start = torch.tensor([[0.2, 0.1], [-0.3, 0.0]])
    action = torch.tensor([[0.5], [-1.0]])
    torch.manual_seed(11)
    eps = torch.randn(2, 6, 2)
    torch.manual_seed(11)
    rollout = env.rollout(
        1,
        _fixed_actions(action.unsqueeze(1)),
        tensordict=TensorDict(observation=start, batch_size=[2]),
        auto_reset=False,
    )
    loc = start @ A.T + action @ B.T
    expected = loc.unsqueeze(1) + SIGMA * eps  # [K, P, D]
    torch.testing.assert_close(rollout["particles", "next", "observation"][:, 0], expected)


def _slow_env_class(particles, risk_q):
    """A ModelEnv whose rollout is the per-particle loop: the planners' reference."""

    class Slow(ModelEnv):
        def rollout(self, max_steps, policy=None, callback=None, **kwargs):
            td = kwargs["tensordict"].clone()
            k = td.shape[0]
            actions = []
            for _ in range(max_steps):
                td = policy(td)
                actions.append(td["action"].clone())
            actions = torch.stack(actions, 1)
            noise = [torch.randn(k, particles, 2) for _ in range(max_steps)]
            returns, _ = _slow_returns(td["observation"], actions, particles, noise)
            score = torch.tensor([_lower_cvar(returns[i].tolist(), risk_q) for i in range(k)])
            reward = torch.zeros(k, max_steps, 1)
            reward[:, -1, 0] = score  # the planners only sum the rewards
            out = TensorDict(
                {
                    "action": actions,
                    ("next", "reward"): reward,
                    ("next", "done"): torch.zeros(k, max_steps, 1, dtype=torch.bool),
                    ("next", "terminated"): torch.zeros(k, max_steps, 1, dtype=torch.bool),
                },
                batch_size=[k, max_steps],
            )
            return out.refine_names(..., "time")

    return Slow(LinearGaussian(), _reward, _termination, action_bounds=(-1.0, 1.0))


@pytest.mark.parametrize("name", ["cem", "mppi"])
@pytest.mark.parametrize("particles,risk_q", [(4, 1.0), (5, 0.4)])
def test_planners_on_particles_equal_the_planners_on_the_slow_reference(name, particles, risk_q):
    options = dict(horizon=3, population=12, iterations=2, elites=3, temperature=2.0)
    obs = TensorDict(observation=torch.tensor([0.1, 0.5]), batch_size=[])
    fast = make_planner(_env(), name, particles=particles, risk_q=risk_q, **options)
    slow = make_planner(_slow_env_class(particles, risk_q), name, **options)
    torch.manual_seed(5)
    planned = fast.planning(obs.clone())
    torch.manual_seed(5)
    reference = slow.planning(obs.clone())
    torch.testing.assert_close(planned, reference)
    torch.manual_seed(5)
    assert torch.equal(fast.planning(obs.clone()), planned)  # seeded: deterministic
    torch.manual_seed(6)
    assert not torch.equal(fast.planning(obs.clone()), planned)


@pytest.mark.parametrize("sample", [False, True])
def test_one_particle_is_bitwise_todays_environment(sample):
    obs = TensorDict(observation=torch.tensor([0.1, 0.5]), batch_size=[])
    options = dict(horizon=4, population=16, iterations=2, elites=4)
    plans = []
    for extra in ({}, {"particles": 1}, {"particles": 1, "risk_q": 0.3}):
        policy = MPCPolicy(make_planner(_env(sample=sample), **options, **extra))
        torch.manual_seed(2)
        plans.append(torch.stack([policy(obs.clone())["action"] for _ in range(3)]))
        assert policy.env.particles == 1 and policy.env.samples == sample
    assert torch.equal(plans[0], plans[1]) and torch.equal(plans[0], plans[2])
    env = _env(sample=sample, particles=1, risk_q=0.5)
    start = TensorDict(observation=torch.tensor([[0.1, 0.5], [0.0, 0.0]]), batch_size=[2])
    actions = torch.rand(2, 3, 1)
    torch.manual_seed(4)
    one = env.rollout(3, _fixed_actions(actions), tensordict=start.clone(), auto_reset=False)
    torch.manual_seed(4)
    plain = _env(sample=sample).rollout(
        3, _fixed_actions(actions), tensordict=start.clone(), auto_reset=False
    )
    assert "particles" not in one
    assert (one == plain).all()


def test_particles_sample_and_with_particles_keeps_the_rest():
    env = _env(start_states=TensorDict(observation=torch.zeros(3, 2), batch_size=[3]))
    env.set_keys(reward="score")
    pets = env.with_particles(4, 0.25)
    assert (pets.particles, pets.risk_q, pets.samples) == (4, 0.25, True)
    assert (env.particles, env.risk_q, env.samples) == (1, 1.0, False)
    assert pets.tensor_keys.reward == "score" and pets.start_states is env.start_states
    assert pets.action_spec == env.action_spec
    planner = make_planner(pets, horizon=2, population=4, elites=2, particles=4)
    assert planner.env is pets  # same settings: no copy
    out = pets.rollout(2, tensordict=pets.reset(), break_when_any_done=False)
    assert out["next", "score"].shape == (2, 1) and out["particles"].batch_size == (2, 4)


def test_lower_tail_weights_match_the_cvar_of_the_losses():
    g = torch.Generator().manual_seed(0)
    returns = torch.randn(6, 7, generator=g)
    for q in (1.0, 0.7, 0.5, 0.2, 0.1):
        weights = lower_tail_weights(returns, q)
        torch.testing.assert_close(weights.sum(-1), torch.ones(6))
        expected = -F.column_cvar(-returns.T, q=q)  # CVaR of losses = highest; per row
        torch.testing.assert_close((weights * returns).sum(-1), expected)
    with_nan = torch.tensor([1.0, float("nan"), 3.0, 4.0])
    assert math.isnan(float((lower_tail_weights(with_nan, 0.25) * with_nan).sum()))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"particles": 0}, "particles: expected an integer >= 1, got 0"),
        ({"particles": -2}, "particles: expected an integer >= 1"),
        ({"particles": 2.0}, "particles: expected an integer >= 1"),
        ({"particles": True}, "particles: expected an integer >= 1"),
        ({"risk_q": 0.0}, r"risk_q: expected a number in \(0, 1\], got 0.0"),
        ({"risk_q": 1.5}, r"risk_q: expected a number in \(0, 1\]"),
        ({"risk_q": -0.1}, r"risk_q: expected a number in \(0, 1\]"),
        ({"risk_q": float("nan")}, r"risk_q: expected a number in \(0, 1\]"),
        ({"risk_q": True}, r"risk_q: expected a number in \(0, 1\]"),
    ],
)
def test_bad_particles_and_risk_q_are_refused_in_one_line(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _env(**kwargs)
    with pytest.raises(ValueError, match=match):
        make_planner(_env(), **kwargs)
    with pytest.raises(ValueError, match=match):
        _env().with_particles(**{"particles": 2, **kwargs})


@pytest.mark.parametrize(
    "override,needle",
    [
        ("planner.particles=0", "planner.particles: expected an integer >= 1, got 0."),
        ("planner.particles=-3", "planner.particles: expected an integer >= 1"),
        ("planner.risk_q=0", "planner.risk_q: expected a number in (0, 1], got 0.0."),
        ("planner.risk_q=1.5", "planner.risk_q: expected a number in (0, 1], got 1.5."),
        ("planner.risk_q=nan", "planner.risk_q: expected a number in (0, 1]"),
        ("planner.particles=many", "planner.particles"),
    ],
)
def test_evaluate_refuses_bad_particles_and_risk_q_in_one_line(cli, tmp_path, override, needle):
    status, _, err = cli("evaluate", tmp_path, override)
    assert status == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert needle in err, err
