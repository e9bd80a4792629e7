"""The scripted operators: MPE rules on hand-made observations, the human-like pilot."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.box2d.lunar_lander import heuristic
from tensordict import TensorDict

from torchrl_bv.data import (
    LunarLanderPilot,
    LunarLanderPilotConfig,
    PredatorPreyConfig,
    PredatorPreyController,
)
from torchrl_bv.data.operators.lunar_lander import heuristic_command

LEFT, RIGHT, DOWN, UP = 1, 2, 3, 4


def _predator_obs(pos, prey_rel):
    obs = torch.zeros(16)
    obs[2:4] = torch.tensor(pos)
    obs[8:12] = torch.tensor([0.3, -0.2, -0.4, 0.6])  # the other predators: ignored
    obs[12:14] = torch.tensor(prey_rel)
    return obs


def _prey_obs(pos, predators_rel):
    obs = torch.zeros(14)
    obs[2:4] = torch.tensor(pos)
    obs[8:14] = torch.tensor(predators_rel).flatten()
    return obs


def _act(adv, prey):
    td = TensorDict(
        {("adversary", "observation"): adv, ("agent", "observation"): prey}, adv.shape[:-2]
    )
    out = PredatorPreyController()(td)
    return out["adversary", "action"].tolist(), out["agent", "action"].tolist()


@pytest.mark.parametrize(
    ("prey_rel", "expected"),
    [
        ((0.5, 0.2), RIGHT),  # farther on x, to the right
        ((-0.5, 0.2), LEFT),
        ((0.1, 0.4), UP),  # farther on y, above
        ((0.1, -0.4), DOWN),
        ((0.3, -0.3), RIGHT),  # tie: x axis
    ],
)
def test_predator_chases_along_the_farther_axis(prey_rel, expected):
    adv = torch.stack([_predator_obs((0.0, 0.0), prey_rel)] * 3).unsqueeze(0)
    prey = _prey_obs((0.0, 0.0), [[0.5, 0.5]] * 3).unsqueeze(0).unsqueeze(0)
    actions, _ = _act(adv, prey)
    assert actions == [[expected] * 3]


@pytest.mark.parametrize(
    ("predators", "expected"),
    [
        # nearest on x is 0.1 (predator 1, to the right) < nearest on y 0.3: flee left
        ([[0.5, 0.3], [0.1, 0.9], [-0.7, -0.8]], LEFT),
        # nearest on y is 0.05 (predator 2, below) < nearest on x 0.2: flee up
        ([[0.2, 0.6], [-0.9, 0.4], [0.8, -0.05]], UP),
        # nearest on x is -0.02 (predator 0, to the left): flee right
        ([[-0.02, 0.5], [0.4, 0.3], [0.6, -0.7]], RIGHT),
        # nearest on y is 0.1 (predator 1, above): flee down
        ([[0.5, 0.5], [0.3, 0.1], [-0.4, -0.6]], DOWN),
    ],
)
def test_prey_flees_its_nearest_predator_per_axis(predators, expected):
    adv = torch.stack([_predator_obs((0.0, 0.0), (0.5, 0.1))] * 3).unsqueeze(0)
    prey = _prey_obs((0.0, 0.0), predators).reshape(1, 1, 14)
    _, actions = _act(adv, prey)
    assert actions == [[expected]]


@pytest.mark.parametrize(
    ("pos", "expected"),
    [
        ((0.95, 0.0), LEFT),
        ((-0.92, 0.5), RIGHT),
        ((0.2, 0.91), DOWN),
        ((-0.3, -0.99), UP),
        ((0.95, -0.97), UP),  # corner: the larger excess (y) is corrected first
        ((0.89, 0.89), None),  # inside: the chase/flee rule applies
    ],
)
def test_edge_rule_overrides_both_roles(pos, expected):
    # rule alone would say: predator RIGHT (prey far right), prey LEFT (predator close right)
    adv = _predator_obs(pos, (0.8, 0.1)).expand(1, 3, 16)
    prey = _prey_obs(pos, [[0.05, 0.5], [0.6, 0.7], [0.9, 0.9]]).reshape(1, 1, 14)
    adv_actions, prey_actions = _act(adv, prey)
    if expected is None:
        assert adv_actions == [[RIGHT] * 3] and prey_actions == [[LEFT]]
    else:
        assert adv_actions == [[expected] * 3] and prey_actions == [[expected]]


def _reference_actions(adv, prey, limit=0.9):
    """Slow per-agent loop transcribing the rules (docs/method.md, section 4)."""

    def move(axis, positive):
        return (RIGHT if positive else LEFT) if axis == 0 else (UP if positive else DOWN)

    def edge(pos):
        excess = [abs(pos[0]) - limit, abs(pos[1]) - limit]
        if max(excess) > 0:
            axis = 0 if excess[0] >= excess[1] else 1
            return move(axis, pos[axis] < 0)
        return None

    out_adv = []
    for o in adv.tolist():
        dx, dy = o[12], o[13]
        rule = move(0, dx >= 0) if abs(dx) >= abs(dy) else move(1, dy >= 0)
        out_adv.append(edge(o[2:4]) or rule)
    o = prey.tolist()[0]
    rel = [o[8:10], o[10:12], o[12:14]]
    near_x = min(rel, key=lambda r: abs(r[0]))
    near_y = min(rel, key=lambda r: abs(r[1]))
    flee_x = abs(near_x[0]) <= abs(near_y[1])
    rule = move(0, near_x[0] < 0) if flee_x else move(1, near_y[1] < 0)
    return out_adv, [edge(o[2:4]) or rule]


def test_vectorised_rules_match_a_per_agent_loop():
    gen = torch.Generator().manual_seed(0)
    adv = torch.rand(200, 3, 16, generator=gen) * 2.4 - 1.2
    prey = torch.rand(200, 1, 14, generator=gen) * 2.4 - 1.2
    adv_actions, prey_actions = _act(adv, prey)
    for b in range(200):
        ref_adv, ref_prey = _reference_actions(adv[b], prey[b])
        assert adv_actions[b] == ref_adv and prey_actions[b] == ref_prey, b


def test_controller_config_is_validated():
    with pytest.raises(ValueError, match="PredatorPreyConfig.edge_fraction: expected in"):
        PredatorPreyConfig(edge_fraction=1.5)
    with pytest.raises(ValueError, match="config: expected a PredatorPreyConfig, got dict"):
        PredatorPreyController({"edge_fraction": 0.9})
    # a tighter edge changes the decision
    adv = _predator_obs((0.85, 0.0), (0.8, 0.1)).expand(1, 3, 16)
    prey = _prey_obs((0.0, 0.0), [[0.5, 0.5]] * 3).reshape(1, 1, 14)
    td = TensorDict({("adversary", "observation"): adv, ("agent", "observation"): prey}, [1])
    out = PredatorPreyController(PredatorPreyConfig(edge_fraction=0.8))(td)
    assert out["adversary", "action"].tolist() == [[LEFT] * 3]


# ---------------------------------------------------------------- LunarLander pilot


def test_heuristic_command_is_gymnasiums_heuristic():
    env = gym.make("LunarLander-v3", continuous=True)
    states = []
    obs, _ = env.reset(seed=0)
    for _ in range(300):
        states.append(obs)
        obs, _, term, trunc, _ = env.step(heuristic(env.unwrapped, obs))
        if term or trunc:
            obs, _ = env.reset()
    states = np.stack(states)
    base, corr = heuristic_command(torch.as_tensor(states))
    expected = np.stack([heuristic(env.unwrapped, s) for s in states])
    np.testing.assert_allclose((base + corr).clamp(-1, 1).numpy(), expected, atol=1e-5)


def _fly(pilot, observations):
    """Feed a sequence [T, B, 8], carrying the pilot's state like torchrl's step_mdp."""
    state = {}
    actions = []
    for t, obs in enumerate(observations):
        td = TensorDict(
            {"observation": obs, "is_init": torch.full((obs.shape[0], 1), t == 0), **state},
            [obs.shape[0]],
        )
        td = pilot(td)
        actions.append(td["action"])
        state = {k[1:]: td.get(k) for k in td.keys(True, True) if k[0] == "next"}
    return torch.stack(actions)


def _perfect(**kw):
    base = dict(noise_std=0.0, tremor_std=0.0, input_gain=1.0, overcorrection_prob=0.0)
    return LunarLanderPilotConfig(**{**base, **kw})


def test_reaction_delay():
    obs = torch.randn(12, 4, 8, generator=torch.Generator().manual_seed(1)) * 0.3
    actions = _fly(LunarLanderPilot(_perfect(reaction_delay=3)), obs)
    base, corr = heuristic_command(obs)
    ideal = (base + corr).clamp(-1, 1)
    # acts on the state of 3 steps ago; before that, on the first state it saw
    torch.testing.assert_close(actions[3:], ideal[:-3])
    torch.testing.assert_close(actions[:3], ideal[:1].expand(3, 4, 2))
    no_delay = _fly(LunarLanderPilot(_perfect(reaction_delay=0)), obs)
    torch.testing.assert_close(no_delay, ideal)


def test_saturation_and_overcorrection_by_hand():
    obs = torch.randn(1, 50, 8, generator=torch.Generator().manual_seed(2)) * 0.1
    base, corr = heuristic_command(obs[0])
    for gain, oc_gain in [(1.0, 1.0), (2.0, 1.0), (1.5, 3.0)]:
        cfg = _perfect(input_gain=gain, overcorrection_prob=1.0, overcorrection_gain=oc_gain)
        actions = _fly(LunarLanderPilot(cfg), obs)[0]
        torch.testing.assert_close(actions, (gain * (base + oc_gain * corr)).clamp(-1, 1))
    calm = _fly(LunarLanderPilot(_perfect()), obs)[0].abs()
    heavy = _fly(LunarLanderPilot(_perfect(input_gain=4.0)), obs)[0].abs()
    assert (heavy == 1).float().mean() > (calm == 1).float().mean()


def test_noise_is_seeded_and_bounded():
    obs = torch.randn(30, 8, 8, generator=torch.Generator().manual_seed(3)) * 0.3
    cfg = LunarLanderPilotConfig()
    a = _fly(LunarLanderPilot(cfg, seed=0), obs)
    b = _fly(LunarLanderPilot(cfg, seed=0), obs)
    c = _fly(LunarLanderPilot(cfg, seed=1), obs)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert a.abs().max() <= 1
    ideal = _fly(LunarLanderPilot(_perfect(reaction_delay=cfg.reaction_delay)), obs)
    assert (a - ideal).abs().mean() > 0.01  # imperfect


def test_drift_has_the_configured_statistics():
    cfg = _perfect(noise_std=0.2, noise_correlation=0.9, input_gain=1.0)
    pilot = LunarLanderPilot(cfg, seed=0)
    # at the origin at rest the lateral command is 0, so the lateral input is the noise alone
    obs = torch.zeros(400, 256, 8)
    noisy = _fly(pilot, obs)[100:]
    clean = _fly(LunarLanderPilot(_perfect(), seed=0), obs)[100:]
    err = (noisy - clean)[..., 1]  # lateral input: heuristic command 0 here
    assert abs(err.std().item() - 0.2) < 0.02
    lag1 = torch.corrcoef(torch.stack([err[:-1].flatten(), err[1:].flatten()]))[0, 1]
    assert abs(lag1.item() - 0.9) < 0.03


def test_pilot_config_is_validated():
    with pytest.raises(
        ValueError, match="LunarLanderPilotConfig.reaction_delay: expected an integer >= 0, got -1"
    ):
        LunarLanderPilotConfig(reaction_delay=-1)
    with pytest.raises(ValueError, match="LunarLanderPilotConfig.noise_correlation: expected in"):
        LunarLanderPilotConfig(noise_correlation=1.0)
    with pytest.raises(ValueError, match="config: expected a LunarLanderPilotConfig, got dict"):
        LunarLanderPilot({"reaction_delay": 2})


def test_default_pilot_lands_most_episodes(tmp_path):
    from torchrl_bv.data import collect_lunar_lander, load_dataset

    data = load_dataset(
        collect_lunar_lander(tmp_path / "ll", size=4000, seed=0, num_envs=8, progress=False)
    ).data
    last = data["next", "done"].squeeze(-1)
    final_reward = data["next", "reward"].squeeze(-1)[last]
    landed = (final_reward >= 99).float().mean()  # +100: came to rest; -100: crashed
    assert landed > 0.6
    returns = torch.zeros(int(data["episode"].max()) + 1).index_add_(
        0, data["episode"], data["next", "reward"].squeeze(-1)
    )
    assert returns.mean() > 150
