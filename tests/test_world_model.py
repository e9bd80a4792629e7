import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torch.distributions import Normal

from torchrl_bv.modules import AgentMLP, GaussianWorldModel, MultiGroupWorldModel, Normalizer


def single_td(n=32, obs_dim=4, act_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, obs_dim, generator=g) * 3 + 1,
            "action": torch.randn(n, act_dim, generator=g),
            ("next", "observation"): torch.randn(n, obs_dim, generator=g) * 2 - 1,
        },
        batch_size=[n],
    )


def group_td(group="adversary", n=32, n_agents=3, obs_dim=5, n_actions=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            (group, "observation"): torch.randn(n, n_agents, obs_dim, generator=g),
            (group, "action"): torch.randint(n_actions, (n, n_agents), generator=g),
            ("next", group, "observation"): torch.randn(n, n_agents, obs_dim, generator=g),
        },
        batch_size=[n],
    )


def randomize_normalizers(model, seed=1):
    g = torch.Generator().manual_seed(seed)
    for norm in (model.input_normalizer, model.target_normalizer):
        shape = norm.loc.shape
        norm.set_statistics(torch.randn(shape, generator=g), torch.rand(shape, generator=g) + 0.5)


def reference_dist(model, obs, action_features):
    """Hand-built raw-space Normal from the model's parameters (slow reference)."""
    x = torch.cat([obs, action_features], -1)
    h = (x - model.input_normalizer.loc) / model.input_normalizer.scale
    n_layers = len(model.net.weights)
    for k in range(n_layers):
        h = h @ model.net.weights[k] + model.net.biases[k]
        if k < n_layers - 1:
            h = torch.relu(h)
    mean, raw = h[..., : model.observation_dim], h[..., model.observation_dim :]
    hi, lo = model.max_log_std, model.min_log_std
    log_std = hi - torch.log1p(torch.exp(hi - raw))
    log_std = lo + torch.log1p(torch.exp(log_std - lo))
    t_loc, t_scale = model.target_normalizer.loc, model.target_normalizer.scale
    loc = mean * t_scale + t_loc
    if model.predict_delta:
        loc = loc + obs
    return Normal(loc, torch.exp(log_std) * t_scale)


@pytest.mark.parametrize("predict_delta", [True, False])
def test_log_prob_matches_hand_built_normal(predict_delta):
    torch.manual_seed(0)
    model = GaussianWorldModel(4, 2, hidden_sizes=(16, 16), predict_delta=predict_delta)
    randomize_normalizers(model)
    td = single_td()
    ref = reference_dist(model, td["observation"], td["action"])
    expected = ref.log_prob(td["next", "observation"]).sum(-1)
    torch.testing.assert_close(model.agent_log_prob(td), expected.unsqueeze(-1))
    torch.testing.assert_close(model.get_dist(td).log_prob(td["next", "observation"]), expected)
    out = model(td.clone())
    torch.testing.assert_close(out["next", "observation_loc"], ref.loc)
    torch.testing.assert_close(out["next", "observation_scale"], ref.scale)


def test_raw_space_log_prob_is_invariant_to_units():
    # Rescaling the data and refitting the normaliser gives the same normalised problem,
    # so the raw-space NLL must shift by exactly the log-Jacobian sum(log c).
    torch.manual_seed(0)
    model = GaussianWorldModel(4, 2, hidden_sizes=(16,))
    td = single_td()
    lp = model.fit_normalizer(td).agent_log_prob(td)
    c = torch.tensor([1.0, 10.0, 0.1, 3.0])
    scaled = td.clone()
    scaled["observation"] = td["observation"] * c
    scaled["next", "observation"] = td["next", "observation"] * c
    lp_scaled = model.fit_normalizer(scaled).agent_log_prob(scaled)
    torch.testing.assert_close(lp_scaled, lp - c.log().sum(), rtol=1e-5, atol=1e-4)


def test_fit_normalizer_statistics_and_constant_dims():
    td = single_td(n=100)
    td["observation"][:, 2] = 7.0  # constant feature
    model = GaussianWorldModel(4, 2, hidden_sizes=(8,), predict_delta=True).fit_normalizer(td)
    x = torch.cat([td["observation"], td["action"]], -1)
    torch.testing.assert_close(model.input_normalizer.loc, x.mean(0))
    expected_scale = x.std(0, unbiased=False)
    expected_scale[2] = 1.0
    torch.testing.assert_close(model.input_normalizer.scale, expected_scale)
    target = td["next", "observation"] - td["observation"]
    torch.testing.assert_close(model.target_normalizer.loc, target.mean(0))
    assert torch.isfinite(model.agent_log_prob(td)).all()


def test_fit_normalizer_ignores_masked_samples():
    td = group_td(n=40)
    mask = torch.rand(40, 3, generator=torch.Generator().manual_seed(3)) > 0.3
    td["adversary", "mask"] = mask
    td["adversary", "observation"][~mask] = 1e6  # garbage in padded slots
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    model.fit_normalizer(td)
    obs = td["adversary", "observation"]
    for a in range(3):
        valid = obs[mask[:, a], a]
        torch.testing.assert_close(model.input_normalizer.loc[a, :5], valid.mean(0))


def test_fit_normalizer_rejects_nan_and_bad_indices():
    td = single_td()
    td["next", "observation"][3, 1] = float("nan")
    with pytest.raises(ValueError, match="next.*NaN"):
        GaussianWorldModel(4, 2).fit_normalizer(td)
    gtd = group_td(n_actions=4)
    with pytest.raises(ValueError, match=r"indices in \[0, 3\)"):
        GaussianWorldModel(
            5, 3, group="adversary", n_agents=3, discrete_actions=True
        ).fit_normalizer(gtd)


def test_soft_bounded_log_std_near_deterministic_dims():
    # A LunarLander-like leg-contact dim that never changes: the model must not collapse.
    torch.manual_seed(0)
    td = single_td(n=256)
    td["observation"][:, 3] = 1.0
    td["next", "observation"][:, 3] = 1.0
    model = GaussianWorldModel(4, 2, hidden_sizes=(32,)).fit_normalizer(td)
    with torch.no_grad():  # extreme raw outputs on the log-std head
        model.net.biases[-1][4:] = torch.tensor([1e4, -1e4, 50.0, -1e4])
    _, scale = model.predict(td["observation"], td["action"])
    log_std = (scale / model.target_normalizer.scale).log()
    assert torch.isfinite(scale).all()
    # Soft bounds: within softplus(max - min - ...) ~ 2.5e-3 of the limits.
    bound = dict(atol=3e-3, rtol=0)
    torch.testing.assert_close(log_std[:, 0], torch.full((256,), model.max_log_std), **bound)
    torch.testing.assert_close(log_std[:, 1], torch.full((256,), model.min_log_std), **bound)
    lp = model.agent_log_prob(td)
    lp.sum().backward()
    assert torch.isfinite(lp).all()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())
    # The bound is soft: the gradient through the log-std head is non-zero inside it.
    assert model.net.biases[-1].grad[4 + 2].abs() > 0


def test_discrete_indices_equal_one_hot():
    torch.manual_seed(0)
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    td = group_td()
    lp = model.agent_log_prob(td)
    one_hot = td.clone()
    one_hot["adversary", "action"] = torch.nn.functional.one_hot(
        td["adversary", "action"], 4
    ).float()
    torch.testing.assert_close(model.agent_log_prob(one_hot), lp)
    trailing = td.clone()
    trailing["adversary", "action"] = td["adversary", "action"].unsqueeze(-1)
    torch.testing.assert_close(model.agent_log_prob(trailing), lp)


def copy_agent(model, a):
    """A plain single-agent model holding agent ``a``'s parameters and statistics."""
    single = GaussianWorldModel(
        model.observation_dim,
        model.action_dim,
        discrete_actions=model.discrete_actions,
        hidden_sizes=model.net.hidden_sizes,
    )
    with torch.no_grad():
        for k in range(len(model.net.weights)):
            single.net.weights[k].copy_(model.net.weights[k][a])
            single.net.biases[k].copy_(model.net.biases[k][a, 0])
        for name in ("input_normalizer", "target_normalizer"):
            norm = getattr(model, name)
            getattr(single, name).set_statistics(norm.loc[a], norm.scale[a])
    return single


def test_multi_agent_equals_loop_of_plain_models():
    torch.manual_seed(0)
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    td = group_td()
    model.fit_normalizer(td)
    lp = model.agent_log_prob(td)
    assert lp.shape == (32, 3)
    for a in range(3):
        single = copy_agent(model, a)
        sub = TensorDict(
            {
                "observation": td["adversary", "observation"][:, a],
                "action": td["adversary", "action"][:, a],
                ("next", "observation"): td["next", "adversary", "observation"][:, a],
            },
            batch_size=[32],
        )
        torch.testing.assert_close(lp[:, a : a + 1], single.agent_log_prob(sub))
    # Parameters are drawn independently per agent.
    w = model.net.weights[0]
    assert not torch.allclose(w[0], w[1]) and not torch.allclose(w[1], w[2])


def test_multi_agent_gradient_depends_only_on_own_data():
    torch.manual_seed(0)
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    td = group_td()
    model.agent_log_prob(td)[:, 1].sum().backward()
    for p in model.net.parameters():
        assert p.grad[1].abs().sum() > 0
        assert p.grad[0].abs().sum() == 0 and p.grad[2].abs().sum() == 0
    # Changing agent 0's and 2's data leaves agent 1's column untouched.
    other = td.clone()
    other["adversary", "observation"][:, [0, 2]] += 5.0
    other["next", "adversary", "observation"][:, [0, 2]] -= 3.0
    torch.testing.assert_close(model.agent_log_prob(other)[:, 1], model.agent_log_prob(td)[:, 1])


@pytest.mark.parametrize("multi", [False, True])
def test_vmap_over_stacked_parameters(multi):
    torch.manual_seed(0)
    if multi:
        model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
        td = group_td()
    else:
        model = GaussianWorldModel(4, 2, hidden_sizes=(16, 16))
        td = single_td()
    model.fit_normalizer(td)
    params = TensorDict.from_module(model)
    other = params.apply(lambda x: x + 0.05 * torch.randn_like(x))
    stacked = torch.stack([params, other])

    def call(p, data):
        with p.to_module(model):
            return model.agent_log_prob(data)

    out = torch.vmap(call, (0, None))(stacked, td)
    for i, p in enumerate((params, other)):
        with p.to_module(model):
            torch.testing.assert_close(out[i], model.agent_log_prob(td))
    assert not torch.allclose(out[0], out[1])


def test_multi_group_concatenates_columns_and_masks():
    torch.manual_seed(0)
    adv = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    prey = GaussianWorldModel(6, 4, group="agent", n_agents=1, discrete_actions=True)
    model = MultiGroupWorldModel({"adversary": adv, "agent": prey})
    td = group_td().update(group_td("agent", n_agents=1, obs_dim=6, seed=1))
    model.fit_normalizer(td)
    expected = torch.cat([adv.agent_log_prob(td), prey.agent_log_prob(td)], -1)
    torch.testing.assert_close(model.agent_log_prob(td), expected)
    assert model.agent_mask(td) is None and model.num_columns == 4
    td["adversary", "mask"] = torch.zeros(32, 3, dtype=torch.bool)
    mask = model.agent_mask(td)
    assert mask.shape == (32, 4) and not mask[:, :3].any() and mask[:, 3].all()
    assert model.submodels() == [adv, prey] and adv.submodels() == [adv]
    dists = model.get_dist(td)
    torch.testing.assert_close(
        dists["agent"].log_prob(td["next", "agent", "observation"]), expected[:, 3:]
    )
    out = model(td)
    assert out["next", "adversary", "observation_loc"].shape == (32, 3, 5)


def test_set_keys_custom_unknown_and_reset():
    torch.manual_seed(0)
    model = GaussianWorldModel(4, 2, hidden_sizes=(8,))
    td = single_td()
    lp = model.agent_log_prob(td)
    renamed = TensorDict(
        {"obs": td["observation"], "act": td["action"], "target": td["next", "observation"]},
        batch_size=[32],
    )
    model.set_keys(observation="obs", action="act", next_observation="target", loc="mu")
    assert model.in_keys == ["obs", "act"] and model.out_keys[0] == "mu"
    torch.testing.assert_close(model.agent_log_prob(renamed), lp)
    assert "mu" in model(renamed.clone())
    with pytest.raises(ValueError, match="not accepted"):
        model.set_keys(obsevation="x")
    model.set_keys(observation=None)
    assert model.tensor_keys.observation == "observation"
    group = GaussianWorldModel(4, 2, group="adversary", n_agents=2)
    assert group.tensor_keys.next_observation == ("next", "adversary", "observation")
    assert group.tensor_keys.mask == ("adversary", "mask")


def test_state_dict_round_trip():
    td = single_td()
    model = GaussianWorldModel(4, 2, hidden_sizes=(8,)).fit_normalizer(td)
    clone = GaussianWorldModel(4, 2, hidden_sizes=(8,))
    clone.load_state_dict(model.state_dict())
    torch.testing.assert_close(clone.agent_log_prob(td), model.agent_log_prob(td))


def test_observation_shape_is_checked():
    model = GaussianWorldModel(4, 2, group="adversary", n_agents=3)
    with pytest.raises(ValueError, match=r"\[\*B, A, D\] with D=4, A=3"):
        model.predict(torch.zeros(7, 2, 4), torch.zeros(7, 2, 2))
    with pytest.raises(ValueError, match="action.*last dim 2"):
        model.predict(torch.zeros(7, 3, 4), torch.zeros(7, 3, 5))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"observation_dim": 0}, "observation_dim"),
        ({"action_dim": 1.5}, "action_dim"),
        ({"group": "adversary"}, "n_agents"),
        ({"n_agents": 0}, "n_agents"),
        ({"hidden_sizes": (10, -1)}, "hidden_sizes"),
        ({"activation_class": torch.relu}, "activation_class"),
        ({"predict_delta": 1}, "predict_delta"),
        ({"min_log_std": 2.0, "max_log_std": 1.0}, "min_log_std"),
        ({"max_log_std": math.inf}, "max_log_std"),
        ({"normalizer_eps": 0.0}, "eps"),
    ],
)
def test_constructor_validation(kwargs, match):
    full = {"observation_dim": 4, "action_dim": 2, **kwargs}
    with pytest.raises(ValueError, match=match):
        GaussianWorldModel(**full)


def test_agent_mlp_single_matches_sequential():
    torch.manual_seed(0)
    net = AgentMLP(3, 2, hidden_sizes=(5, 6), activation_class=nn.Tanh)
    seq = nn.Sequential(nn.Linear(3, 5), nn.Tanh(), nn.Linear(5, 6), nn.Tanh(), nn.Linear(6, 2))
    with torch.no_grad():
        for k, layer in enumerate(seq[::2]):
            layer.weight.copy_(net.weights[k].T)
            layer.bias.copy_(net.biases[k])
    x = torch.randn(4, 7, 3)
    torch.testing.assert_close(net(x), seq(x))


def test_normalizer_inverse():
    norm = Normalizer((3,))
    x = torch.randn(50, 3) * 4 + 2
    norm.fit(x)
    torch.testing.assert_close(norm.inverse(norm(x)), x)
    torch.testing.assert_close(norm(x).mean(0), torch.zeros(3), atol=1e-5, rtol=0)


def test_transition_module_drives_a_model_based_env():
    from tensordict.nn import TensorDictModule
    from torchrl.data import Composite, Unbounded
    from torchrl.envs.model_based import ModelBasedEnvBase
    from torchrl.modules import WorldModelWrapper

    from torchrl_bv.modules import GaussianTransition, transition_module

    torch.manual_seed(0)
    model = GaussianWorldModel(4, 2, hidden_sizes=(16,)).fit_normalizer(single_td())

    class DreamEnv(ModelBasedEnvBase):
        def __init__(self, world_model):
            super().__init__(world_model)
            self.observation_spec = Composite(observation=Unbounded((4,)))
            self.action_spec = Unbounded((2,))
            self.reward_spec = Unbounded((1,))

        def _reset(self, tensordict=None, **kwargs):
            return TensorDict(observation=torch.ones(4))

    reward = TensorDictModule(
        lambda o: o.sum(-1, keepdim=True), in_keys=["observation"], out_keys=["reward"]
    )
    env = DreamEnv(WorldModelWrapper(transition_module(model), reward))
    rollout = env.rollout(5)
    with torch.no_grad():
        loc, _ = model.predict(rollout["observation"], rollout["action"])
    torch.testing.assert_close(rollout["next", "observation"], loc)
    torch.testing.assert_close(rollout["observation"][1:], loc[:-1])
    torch.testing.assert_close(rollout["next", "reward"], loc.sum(-1, keepdim=True))
    # Sampling mode: loc + scale * eps with the generator's next normal draws.
    obs, action = torch.randn(6, 4), torch.randn(6, 2)
    torch.manual_seed(3)
    sampled = GaussianTransition(model, sample=True)(obs, action)
    torch.manual_seed(3)
    loc, scale = model.predict(obs, action)
    torch.testing.assert_close(sampled, loc + scale * torch.randn_like(loc))


def test_default_keys_match_the_dataset_layout():
    from torchrl_bv.data.keys import KEYS, PREDATOR_PREY

    for group, n_agents in ((None, None), (PREDATOR_PREY.adversary, 3)):
        keys = GaussianWorldModel(4, 2, group=group, n_agents=n_agents).tensor_keys
        assert keys.observation == KEYS.group(group, KEYS.observation)
        assert keys.action == KEYS.group(group, KEYS.action)
        assert keys.next_observation == KEYS.next_group(group, KEYS.observation)


@pytest.mark.parametrize("group", [None, "adversary"])
def test_padded_slots_may_hold_nan(group):
    # Masked (padded) entries never reach the statistics, the loss or the gradients, even
    # when they are NaN: without zeroing them, 0 * nan would poison the parameter gradients.
    from torchrl_bv.objectives import SPMOLoss

    torch.manual_seed(0)
    if group is None:
        model = GaussianWorldModel(4, 2, hidden_sizes=(16,))
        td, mask = single_td(n=20), torch.arange(20) < 14
        td["mask"] = mask
        garbage = td.clone()
        garbage["observation"][14:] = float("nan")
        garbage["next", "observation"][14:] = float("inf")
        valid = td[:14].exclude("mask")
    else:
        model = GaussianWorldModel(5, 4, group=group, n_agents=3, discrete_actions=True)
        td = group_td(n=20)
        mask = torch.ones(20, 3, dtype=torch.bool)
        mask[12:, 1] = False
        td[group, "mask"] = mask
        garbage = td.clone()
        garbage[group, "observation"][12:, 1] = float("nan")
        garbage["next", group, "observation"][12:, 1] = float("nan")
        garbage[group, "action"][12:, 1] = 3
        valid = None
    model.fit_normalizer(garbage)
    stats = [b.clone() for b in model.buffers()]
    model.fit_normalizer(td if valid is None else valid)
    for before, after in zip(stats, model.buffers()):
        torch.testing.assert_close(before, after)
    loss = SPMOLoss(model, alpha=0.5, beta=0.1)
    out = loss(garbage)
    out["loss_nll"].backward()
    grads = [p.grad.clone() for p in model.parameters()]
    assert all(torch.isfinite(g).all() for g in grads)
    model.zero_grad()
    reference = loss(td)
    reference["loss_nll"].backward()
    torch.testing.assert_close(out["loss_nll"], reference["loss_nll"])
    for g, p in zip(grads, model.parameters()):
        torch.testing.assert_close(g, p.grad)
    if valid is not None:  # and equal to the loss on the valid samples alone
        torch.testing.assert_close(out["loss_nll"], loss(valid)["loss_nll"])
