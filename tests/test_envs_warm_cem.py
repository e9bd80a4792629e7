"""The shift-warm-started CEM planner (envs/warm_cem.py) on a hand-set linear system."""

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.modules import CEMPlanner

from torchrl_bv.envs import (
    LunarLanderReward,
    LunarLanderTermination,
    ModelEnv,
    MPCPolicy,
    ResetPlannerOnInit,
    WarmCEMPlanner,
    check_planner_options,
    make_planner,
)
from torchrl_bv.modules import GaussianWorldModel

GOAL = torch.tensor([0.5, -0.3])


class _Keys:
    observation = "observation"
    action = "action"


class Integrator(nn.Module):
    """A hand-set world model: s' = s + a exactly (2-D state, 2-D action)."""

    observation_dim, action_dim = 2, 2

    def __init__(self):
        super().__init__()
        self.tensor_keys = _Keys()
        self.register_buffer("unused", torch.zeros(1))

    def submodels(self):
        return [self]

    def predict(self, observation, action):
        loc = observation + action
        return loc, torch.full_like(loc, 1e-3)


def _reward(transition):  # quadratic: -|s' - goal|^2, best reached in one step from 0
    return -(transition["next", "observation"] - GOAL).square().sum(-1, keepdim=True)


def _env():
    return ModelEnv(Integrator(), _reward, action_bounds=(-1.0, 1.0))


def _start(env, state=(0.0, 0.0)):
    return env.reset(TensorDict(observation=torch.tensor(state), batch_size=[]))


def test_finds_the_optimum_of_the_linear_quadratic_problem():
    env = _env()
    torch.manual_seed(0)
    planner = WarmCEMPlanner(env, 3, 10, 300, 30)
    action = planner.planning(_start(env))
    # the return -sum_t |s_t - goal|^2 is largest when the first step lands on the goal
    torch.testing.assert_close(action, GOAL, atol=0.03, rtol=0.0)
    # in closed loop (s <- s + a) the state stays at the goal
    state = torch.zeros(2)
    for _ in range(4):
        state = state + planner.planning(_start(env, state.tolist()))
    torch.testing.assert_close(state, GOAL, atol=0.03, rtol=0.0)


def test_iterations_0_returns_the_shifted_previous_plan():
    env = _env()
    torch.manual_seed(1)
    planner = WarmCEMPlanner(env, 5, 3, 64, 8)
    planner.planning(_start(env))
    previous = planner.plan.clone()  # the final mean of the call, shifted, last step repeated
    torch.testing.assert_close(previous[..., -1, :], previous[..., -2, :])
    planner.optim_steps = 0
    action = planner.planning(_start(env, (0.2, 0.1)))
    assert torch.equal(action, previous[0, 0])
    expected = torch.cat([previous[..., 1:, :], previous[..., -1:, :]], dim=-2)
    assert torch.equal(planner.plan, expected)


def test_one_iteration_samples_around_the_shifted_plan():
    """With iterations=1 the candidates are the warm mean plus init_std * eps."""
    env = _env()
    torch.manual_seed(2)
    planner = WarmCEMPlanner(env, 3, 2, 16, 16, init_std=0.5)  # top_k = all candidates
    planner.planning(_start(env))
    warm = planner.plan.clone()
    planner.optim_steps = 1
    torch.manual_seed(3)
    planner.planning(_start(env))
    torch.manual_seed(3)
    eps = torch.randn(16, 3, 2)
    candidates = (warm + 0.5 * eps).clamp(-1.0, 1.0)
    # all candidates are elites: the refit mean is their mean, shifted into the plan
    torch.testing.assert_close(planner.plan[0, :-1], candidates.mean(0)[1:])


def test_zero_fill_and_kept_std():
    env = _env()
    torch.manual_seed(4)
    planner = WarmCEMPlanner(env, 4, 2, 32, 4, fill="zero", reset_std=False, init_std=0.7)
    planner.planning(_start(env))
    assert torch.equal(planner.plan[..., -1, :], torch.zeros(1, 2))
    assert torch.equal(planner.plan_std[..., -1, :], torch.full((1, 2), 0.7))
    assert bool((planner.plan_std[..., :-1, :] < 0.7).all())  # the refined std, shifted


def test_deterministic_under_a_seed_and_reset_clears_the_plan():
    def actions(planner, reset_after=None):
        torch.manual_seed(5)
        out = []
        for step, state in enumerate([(0.0, 0.0), (0.3, -0.1), (0.4, -0.2), (0.0, 0.0)]):
            if step == reset_after:
                planner.reset()
                assert planner.plan is None and planner.plan_std is None
            out.append(planner.planning(_start(planner.env, state)))
        return torch.stack(out)

    a = actions(WarmCEMPlanner(_env(), 4, 2, 32, 4))
    b = actions(WarmCEMPlanner(_env(), 4, 2, 32, 4))
    assert torch.equal(a, b)
    # a reset before the 4th call makes it a cold start: what a fresh planner plans
    # with the same draws
    c = actions(WarmCEMPlanner(_env(), 4, 2, 32, 4), reset_after=3)
    assert torch.equal(c[:3], a[:3]) and not torch.equal(c[3], a[3])
    fresh = WarmCEMPlanner(_env(), 4, 2, 32, 4)
    torch.manual_seed(6)
    cold = fresh.planning(_start(fresh.env))
    again = WarmCEMPlanner(_env(), 4, 2, 32, 4)
    again.planning(_start(again.env))
    again.reset()
    torch.manual_seed(6)
    assert torch.equal(again.planning(_start(again.env)), cold)


def test_a_cold_start_is_torchrl_cem_bitwise():
    torch.manual_seed(0)
    model = GaussianWorldModel(8, 2, hidden_sizes=(16,))
    env = ModelEnv(model, LunarLanderReward(), LunarLanderTermination(), action_bounds=(-1, 1))
    start = env.reset(TensorDict(observation=torch.randn(8) * 0.1, batch_size=[]))
    reward_key = ("next", "reward")
    torch.manual_seed(7)
    theirs = CEMPlanner(env, 6, 3, 32, 4, reward_key=reward_key).planning(start)
    torch.manual_seed(7)
    ours = WarmCEMPlanner(env, 6, 3, 32, 4, reward_key=reward_key).planning(start)
    assert torch.equal(ours, theirs)


def test_action_repeat_holds_each_perturbation_for_its_block():
    planner = WarmCEMPlanner(_env(), 5, 1, 8, 2, action_repeat=2)
    eps = planner._noise((8, 5, 2), torch.zeros(1))
    assert eps.shape == (8, 5, 2)
    assert torch.equal(eps[:, 0], eps[:, 1]) and torch.equal(eps[:, 2], eps[:, 3])
    assert not torch.equal(eps[:, 1], eps[:, 2]) and not torch.equal(eps[:, 3], eps[:, 4])


def test_reset_on_init_forgets_only_the_starting_entries():
    env = _env()
    planner = WarmCEMPlanner(env, 3, 1, 8, 2)
    states = env.reset(TensorDict(observation=torch.zeros(2, 2), batch_size=[2]))
    torch.manual_seed(8)
    planner.planning(states)
    before = planner.plan.clone()
    reset = ResetPlannerOnInit(planner)
    reset(TensorDict(is_init=torch.tensor([[False], [True]]), batch_size=[2]))
    assert torch.equal(planner.plan[0], before[0])
    assert torch.equal(planner.plan[1], torch.zeros_like(before[1]))
    reset(TensorDict(is_init=torch.tensor([[False], [False]]), batch_size=[2]))
    assert planner.plan is not None
    reset(TensorDict(is_init=torch.tensor([[True], [True]]), batch_size=[2]))
    assert planner.plan is None


def test_make_planner_builds_it_and_mpc_policy_flies_it():
    from torchrl_bv.envs.episodes import make_lunar_lander, run_episode

    model = GaussianWorldModel(8, 2, hidden_sizes=(8,))
    dream = ModelEnv(model, LunarLanderReward(), LunarLanderTermination(), action_bounds=(-1, 1))
    planner = make_planner(dream, "cem_warm", horizon=4, population=8, elites=2, action_repeat=2)
    assert isinstance(planner, WarmCEMPlanner) and planner.action_repeat == 2
    real = make_lunar_lander()
    episode = run_episode(real, MPCPolicy(planner), seed=0, max_steps=3)
    real.close()
    assert episode["action"].shape == (3, 2) and planner.plan is not None


@pytest.mark.parametrize(
    "options, message",
    [
        ({"name": "cem", "action_repeat": 2}, "action_repeat: only the cem_warm planner"),
        ({"name": "cem_warm", "action_repeat": 0}, "action_repeat: expected an integer >= 1"),
        ({"name": "cem_warm", "fill": "last"}, "fill: expected one of repeat, zero"),
        ({"name": "cem_warm", "init_std": 0.0}, "init_std: expected a finite number > 0"),
        ({"name": "cem_warm", "population": 4, "elites": 8}, "elites: expected at most"),
    ],
)
def test_its_options_are_checked(options, message):
    with pytest.raises(ValueError, match=message):
        check_planner_options(**options)
    name = options.pop("name")
    with pytest.raises(ValueError, match=message):
        make_planner(_env(), name, **options)
