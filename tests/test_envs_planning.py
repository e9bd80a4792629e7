"""MPC with torchrl's planners on a known linear system, and the pursuit reward on recorded data."""

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_bv.data import load_dataset
from torchrl_bv.envs import (
    ModelEnv,
    MPCPolicy,
    PlannedReturn,
    PursuitReward,
    check_planner_options,
    make_planner,
)
from torchrl_bv.modules import GaussianWorldModel

GOAL = torch.tensor([0.8, -0.5])


def _linear_system():
    """A GaussianWorldModel that *is* s' = s + 0.1 a (one linear layer, set by hand).

    The normalisers are left unfitted (the identity); the layer maps [s, a] to the mean
    delta (outputs 0:2) and to a raw log-std (outputs 2:4) far below its soft lower bound.
    """
    model = GaussianWorldModel(2, 2, hidden_sizes=(), min_log_std=-8.0)
    weight, bias = model.net.weights[0], model.net.biases[0]  # [in 4, out 4], [out 4]
    with torch.no_grad():
        weight.zero_()
        weight[2:4, 0:2] = 0.1 * torch.eye(2)
        bias.zero_()
        bias[2:4] = -20.0
    return model


def _goal_reward(transition):
    return -(transition["next", "observation"] - GOAL).norm(dim=-1, keepdim=True)


def test_the_hand_set_model_is_the_linear_system():
    model = _linear_system()
    obs, action = torch.randn(6, 2), torch.rand(6, 2) * 2 - 1
    loc, scale = model.predict(obs, action)
    torch.testing.assert_close(loc, obs + 0.1 * action)
    assert scale.max() < 1e-2


@pytest.mark.parametrize("name", ["cem", "mppi"])
def test_tiny_mpc_run_reaches_the_goal(name):
    torch.manual_seed(0)
    model = _linear_system()
    dream = ModelEnv(model, _goal_reward, action_bounds=(-1.0, 1.0))
    planner = make_planner(
        dream, name, horizon=4, population=48, iterations=3, elites=6, temperature=10.0
    )
    real = ModelEnv(model, _goal_reward, action_bounds=(-1.0, 1.0))  # the system itself
    start = real.reset(TensorDict(observation=torch.zeros(2), batch_size=[]))
    rollout = real.rollout(20, MPCPolicy(planner), tensordict=start, auto_reset=False)
    distance = (rollout["next", "observation"][-1] - GOAL).norm()
    # the goal is 9.4 steps of full thrust away; 20 steps leave time to settle on it
    assert distance < 0.05, distance
    # a random policy does not get there
    torch.manual_seed(0)
    wander = real.rollout(20, tensordict=start.clone(), auto_reset=False)
    assert (wander["next", "observation"][-1] - GOAL).norm() > 0.3


def test_planned_return_keeps_the_ranking_without_overflow():
    reward = torch.tensor([[200.0, 100.0], [150.0, 140.0], [-50.0, 0.0]]).unsqueeze(-1)
    td = TensorDict({("next", "reward"): reward}, batch_size=[3, 2])
    advantage = PlannedReturn()(td)["advantage"][:, 0, 0]
    torch.testing.assert_close(advantage, torch.tensor([0.0, -10.0, -350.0]))  # 300, 290, -50
    weights = torch.exp(advantage)  # exp(300) would overflow float32
    assert torch.isfinite(weights).all() and math.isclose(weights.max().item(), 1.0)


def test_make_planner_checks_its_options():
    dream = ModelEnv(_linear_system(), _goal_reward)
    with pytest.raises(ValueError, match="elites"):
        make_planner(dream, population=4, elites=8)
    with pytest.raises(ValueError, match="name"):
        make_planner(dream, "ilqr")
    with pytest.raises(ValueError, match="horizon"):
        make_planner(dream, horizon=0)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"name": "ilqr"}, "name: expected one of cem, mppi, cem_warm, got 'ilqr'."),
        ({"horizon": 0}, "horizon: expected an integer >= 1, got 0."),
        ({"population": 2.5}, "population: expected an integer >= 1, got 2.5."),
        ({"iterations": True}, "iterations: expected an integer >= 1, got True."),
        ({"population": 4, "elites": 8}, "elites: expected at most population (4), got 8."),
        ({"temperature": 0.0}, "temperature: expected a finite number > 0, got 0.0."),
        ({"name": "mppi", "temperature": math.inf}, "expected a finite number > 0, got inf."),
    ],
)
def test_the_factory_and_its_check_refuse_alike(options, message):
    """check_planner_options is make_planner's own check (the CLI's source of truth)."""
    dream = ModelEnv(_linear_system(), _goal_reward)
    with pytest.raises(ValueError) as direct:
        check_planner_options(**options)
    with pytest.raises(ValueError) as built:
        make_planner(dream, **options)
    assert str(direct.value).endswith(message) and str(built.value) == str(direct.value)


def test_pursuit_reward_equals_the_recorded_predator_reward(datasets):
    data = load_dataset(datasets["predator_prey"], env_name="predator_prey").data
    recorded = data["next", "adversary", "reward"]  # [N, 3, 1], the same for every predator
    ours = PursuitReward(distance_weight=0.0)(data)
    assert recorded.max() >= 10, "the recorded episodes should hold captures"
    torch.testing.assert_close(ours, recorded[:, 0], atol=0, rtol=0)
    shaped = PursuitReward()(data)
    distances = data["next", "adversary", "observation"][..., 12:14].norm(dim=-1).sum(-1)
    torch.testing.assert_close(shaped, ours - 0.1 * distances.unsqueeze(-1))
