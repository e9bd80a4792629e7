import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import IDMOLoss, MeanNLLLoss, SPMOLoss, WorstNLLLoss
from torchrl_bv.objectives import functional as F
from torchrl_bv.optim import TAdam


class FixedNLL(nn.Module):
    """A 'world model' whose per-sample NLLs are a parameter: exact hand computations.

    It implements :class:`torchrl_bv.modules.ProbabilisticWorldModel` and nothing more.
    """

    in_keys = ["x"]
    group = None
    tensor_keys = GaussianWorldModel._AcceptedKeys(mask="mask")

    def __init__(self, nll):
        super().__init__()
        self.nll = nn.Parameter(torch.as_tensor(nll, dtype=torch.float32))

    @property
    def num_columns(self):
        return self.nll.shape[-1]

    def agent_log_prob(self, td):
        return -self.nll

    def agent_mask(self, td):
        return td.get("mask", None)

    def get_dist(self, td):
        raise NotImplementedError  # only the open-loop meta-objective rolls a model out

    def set_keys(self, **kwargs):
        raise NotImplementedError

    def submodels(self):
        return [self]


def empty_td(n):
    return TensorDict(x=torch.zeros(n), batch_size=[n])


# Known NLLs: u = 1, l = [0, 1, 3, 6]: L_mean = 2.5, L_worst = 6.
NLL = [[1.0], [2.0], [4.0], [7.0]]


@pytest.mark.parametrize(
    ("loss_cls", "kwargs", "expected"),
    [
        (MeanNLLLoss, {}, 2.5),
        (WorstNLLLoss, {}, 6.0),
        (IDMOLoss, {"alpha": 0.5}, 2.5 + 0.5 * 6.0),
        (SPMOLoss, {"alpha": 0.5, "beta": 0.1}, 3.0 + 0.1 * (2.5 + 3.0)),  # worst branch
        (SPMOLoss, {"alpha": 0.3, "beta": 0.1}, 2.5 + 0.1 * (2.5 + 1.8)),  # mean branch
        (MeanNLLLoss, {"utopia": -1.0}, 4.5),  # fixed utopia: l = nll + 1
        (IDMOLoss, {"alpha": 1.0, "utopia": 0.0}, 3.5 + 7.0),
    ],
)
def test_losses_equal_hand_computation(loss_cls, kwargs, expected):
    out = loss_cls(FixedNLL(NLL), **kwargs)(empty_td(4))
    torch.testing.assert_close(out["loss_nll"], torch.tensor(expected))
    torch.testing.assert_close(out["nll_mean"], torch.tensor(3.5))
    torch.testing.assert_close(out["nll_worst"], torch.tensor(7.0))
    utopia = kwargs.get("utopia", 1.0)
    torch.testing.assert_close(out["utopia"], torch.tensor(utopia))
    for key in ("nll_mean", "nll_worst", "utopia", "alpha", "beta"):
        assert not out[key].requires_grad
    # Only the losses with a switch report its branch.
    assert ("spmo_mean_branch" in out) == (loss_cls is SPMOLoss)


def test_metrics_alpha_beta_and_branch():
    model = FixedNLL(NLL)
    td = empty_td(4)
    spmo_worst = SPMOLoss(model, alpha=0.5, beta=0.1)(td)
    spmo_mean = SPMOLoss(model, alpha=0.3, beta=0.1)(td)
    assert (
        float(spmo_worst["spmo_mean_branch"]) == 0.0 and float(spmo_mean["spmo_mean_branch"]) == 1.0
    )
    torch.testing.assert_close(spmo_worst["alpha"], torch.tensor(0.5))
    torch.testing.assert_close(spmo_worst["beta"], torch.tensor(0.1))
    mean = MeanNLLLoss(model)(td)
    assert float(mean["alpha"]) == 0.0 and "spmo_mean_branch" not in mean
    assert float(WorstNLLLoss(model)(td)["alpha"]) == 1.0
    assert float(IDMOLoss(model, alpha=0.2)(td)["beta"]) == 0.0


def test_multi_column_masked_hand_computation():
    # Column 0: valid [1, 3, 5] -> u=1, l=[0,2,4]: mean 2, worst 4.
    # Column 1: valid [2, 10]   -> u=2, l=[0,8]:   mean 4, worst 8.
    nll = [[1.0, 2.0], [3.0, 100.0], [5.0, 10.0]]
    mask = torch.tensor([[True, True], [True, False], [True, True]])
    td = empty_td(3)
    td["mask"] = mask
    model = FixedNLL(nll)
    out = IDMOLoss(model, alpha=0.25)(td)
    torch.testing.assert_close(out["loss_nll"], torch.tensor((2 + 0.25 * 4) + (4 + 0.25 * 8)))
    torch.testing.assert_close(out["nll_mean"], torch.tensor(3.0 + 6.0))
    torch.testing.assert_close(out["nll_worst"], torch.tensor(5.0 + 10.0))
    torch.testing.assert_close(out["utopia"], torch.tensor(3.0))
    # SPMO, alpha 0.6: column 0 max(2, 2.4), column 1 max(4, 4.8): both worst branches.
    spmo = SPMOLoss(model, alpha=0.6, beta=0.01)(td)
    torch.testing.assert_close(spmo["loss_nll"], torch.tensor(2.4 + 0.01 * 4.4 + 4.8 + 0.01 * 8.8))
    assert float(spmo["spmo_mean_branch"]) == 0.0
    # Per sample (shaped like the batch, 0 where masked): n = 3 positions are valid, and
    # each column's l_i counts n / n_m times (3 / 3 and 3 / 2), so that the mean of the
    # three is the loss, 2 + 4, and "sum" is their sum.
    none = MeanNLLLoss(model, reduction="none")(td)["loss_nll"]
    torch.testing.assert_close(none, torch.tensor([0.0 + 0.0, 2.0 + 0.0, 4.0 + 1.5 * 8.0]))
    total = MeanNLLLoss(model, reduction="sum")(td)["loss_nll"]
    torch.testing.assert_close(total, torch.tensor(3 * (2.0 + 4.0)))
    # Worst: n times each column's maximum, on its arg-max sample (row 2 in both).
    none = WorstNLLLoss(model, reduction="none")(td)["loss_nll"]
    torch.testing.assert_close(none, torch.tensor([0.0, 0.0, 3 * (4.0 + 8.0)]))


def test_masked_samples_are_excluded():
    torch.manual_seed(0)
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    td = group_td(n=20)
    mask = torch.ones(20, 3, dtype=torch.bool)
    mask[5:, 2] = False
    td["adversary", "mask"] = mask
    garbage = td.clone()
    garbage["next", "adversary", "observation"][5:, 2] = 1e3
    loss = SPMOLoss(model, alpha=0.7, beta=0.1)
    out, out_garbage = loss(td), loss(garbage)
    torch.testing.assert_close(out_garbage["loss_nll"], out["loss_nll"])
    nll = -model.agent_log_prob(td).detach()
    l0 = nll[:, :2] - nll[:, :2].amin(0)
    l2 = nll[:5, 2] - nll[:5, 2].amin()
    means = torch.cat([l0.mean(0), l2.mean().reshape(1)])
    worsts = torch.cat([l0.amax(0), l2.amax().reshape(1)])
    expected = torch.maximum(means, 0.7 * worsts) + 0.1 * (means + 0.7 * worsts)
    torch.testing.assert_close(out["loss_nll"].detach(), expected.sum())


def single_td(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, 3, generator=g),
            "action": torch.randn(n, 2, generator=g),
            ("next", "observation"): torch.randn(n, 3, generator=g),
        },
        batch_size=[n],
    )


def group_td(n=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            ("adversary", "observation"): torch.randn(n, 3, 5, generator=g),
            ("adversary", "action"): torch.randint(4, (n, 3), generator=g),
            ("next", "adversary", "observation"): torch.randn(n, 3, 5, generator=g),
        },
        batch_size=[n],
    )


def test_idmo_alpha_zero_equals_mean():
    torch.manual_seed(0)
    model = GaussianWorldModel(3, 2, hidden_sizes=(16,))
    td = single_td()
    torch.testing.assert_close(
        IDMOLoss(model, alpha=0.0)(td)["loss_nll"], MeanNLLLoss(model)(td)["loss_nll"]
    )


@pytest.mark.parametrize("alpha", [1.0, 1.5])
def test_spmo_alpha_above_one_is_weighted_worst_plus_mean(alpha):
    torch.manual_seed(0)
    model = GaussianWorldModel(3, 2, hidden_sizes=(16,))
    td = single_td()
    beta = 0.01
    spmo = SPMOLoss(model, alpha=alpha, beta=beta, allow_alpha_above_one=True)(td)["loss_nll"]
    worst = WorstNLLLoss(model)(td)["loss_nll"]
    mean = MeanNLLLoss(model)(td)["loss_nll"]
    torch.testing.assert_close(spmo, alpha * (1 + beta) * worst + beta * mean)


def test_worst_gradient_reaches_only_argmax_sample():
    model = FixedNLL([[1.0], [5.0], [2.0], [3.0]])
    WorstNLLLoss(model)(empty_td(4))["loss_nll"].backward()
    torch.testing.assert_close(model.nll.grad, torch.tensor([[0.0], [1.0], [0.0], [0.0]]))
    # Through a real model: only sample argmax's inputs receive a gradient.
    torch.manual_seed(0)
    gwm = GaussianWorldModel(3, 2, hidden_sizes=(16,))
    td = single_td(n=16)
    td["observation"].requires_grad_(True)
    WorstNLLLoss(gwm)(td)["loss_nll"].backward()
    grad_norm = td["observation"].grad.abs().sum(-1)
    worst = (-gwm.agent_log_prob(td)).squeeze(-1).argmax()
    assert grad_norm[worst] > 0
    assert (grad_norm.nonzero().squeeze(-1) == worst).all()


@pytest.mark.parametrize(("alpha", "mean_branch"), [(0.3, True), (0.9, False)])
def test_spmo_gradient_follows_active_branch_plus_beta(alpha, mean_branch):
    model = FixedNLL(NLL)  # L_mean = 2.5, L_worst = 6 at sample 3
    beta = 0.1
    SPMOLoss(model, alpha=alpha, beta=beta)(empty_td(4))["loss_nll"].backward()
    n = 4
    argmax = torch.tensor([[0.0], [0.0], [0.0], [1.0]])
    beta_term = beta / n + beta * alpha * argmax
    branch = torch.full((4, 1), 1.0 / n) if mean_branch else alpha * argmax
    torch.testing.assert_close(model.nll.grad, branch + beta_term)


def test_multi_agent_mean_is_sum_of_per_agent_statistics():
    torch.manual_seed(0)
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    td = group_td()
    nll = -model.agent_log_prob(td).detach()
    shifted = nll - nll.amin(0)
    for loss, expected in [
        (MeanNLLLoss(model), shifted.mean(0).sum()),
        (WorstNLLLoss(model), shifted.amax(0).sum()),
        (IDMOLoss(model, alpha=0.4), (shifted.mean(0) + 0.4 * shifted.amax(0)).sum()),
    ]:
        torch.testing.assert_close(loss(td)["loss_nll"].detach(), expected)


def test_multi_agent_gradient_per_agent_uses_own_worst():
    torch.manual_seed(0)
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    td = group_td()
    WorstNLLLoss(model)(td)["loss_nll"].backward()
    grads = {k: p.grad.clone() for k, p in model.named_parameters()}
    # Each agent's gradient equals the gradient of its own column's worst alone.
    for a in range(3):
        model.zero_grad()
        nll = -model.agent_log_prob(td)[:, a]
        nll.max().backward()
        for k, p in model.named_parameters():
            torch.testing.assert_close(grads[k][a], p.grad[a])


def test_set_keys_forwards_to_world_model_and_input_not_mutated():
    torch.manual_seed(0)
    model = GaussianWorldModel(3, 2, hidden_sizes=(8,))
    td = single_td()
    reference = IDMOLoss(model, alpha=0.3)(td)["loss_nll"]
    renamed = TensorDict(
        {"obs": td["observation"], "act": td["action"], ("nxt", "obs"): td["next", "observation"]},
        batch_size=[64],
    )
    before = renamed.clone()
    loss = IDMOLoss(model, alpha=0.3)
    loss.set_keys(observation="obs", action="act", next_observation=("nxt", "obs"))
    assert model.tensor_keys.observation == "obs"
    masks = {"mask", ("collector", "mask"), "shifted_valid"}
    assert set(loss.in_keys) == {"obs", "act", ("nxt", "obs"), *masks}
    torch.testing.assert_close(loss(renamed)["loss_nll"], reference)
    assert set(renamed.keys(True, True)) == set(before.keys(True, True))
    torch.testing.assert_close(renamed, before)
    with pytest.raises(ValueError, match="not accepted"):
        loss.set_keys(observations="x")
    loss.set_keys(observation=None)
    assert loss.tensor_keys.observation == "observation"


def test_group_keys_are_the_default():
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    loss = MeanNLLLoss(model)
    assert loss.tensor_keys.observation == ("adversary", "observation")
    assert ("next", "adversary", "observation") in loss.in_keys


def test_alpha_beta_are_settable_and_validated():
    model = FixedNLL(NLL)
    td = empty_td(4)
    loss = SPMOLoss(model, alpha=0.5, beta=0.1)
    buffer = loss.alpha
    loss.alpha = 0.3
    assert loss.alpha is buffer  # updated in place
    torch.testing.assert_close(loss(td)["loss_nll"], torch.tensor(2.5 + 0.1 * 4.3))
    loss.alpha = torch.tensor(0.5)
    loss.beta = 0.2
    torch.testing.assert_close(loss(td)["loss_nll"], torch.tensor(3.0 + 0.2 * 5.5))
    for bad in (1.5, -0.1, float("nan"), "0.5", torch.ones(2)):
        with pytest.raises(ValueError, match="alpha"):
            loss.alpha = bad
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="beta"):
            loss.beta = bad
    torch.testing.assert_close(loss.alpha, torch.tensor(0.5))
    assert "alpha" in loss.state_dict() and "beta" in loss.state_dict()
    loose = IDMOLoss(model, alpha=2.0, allow_alpha_above_one=True)
    loose.alpha = 3.0
    assert float(loose.alpha) == 3.0


@pytest.mark.parametrize(
    ("cls", "kwargs", "match"),
    [
        (IDMOLoss, {"alpha": 1.2}, "alpha"),
        (IDMOLoss, {"allow_alpha_above_one": "yes"}, "allow_alpha_above_one"),
        (SPMOLoss, {"beta": 0.0}, "beta"),
        (MeanNLLLoss, {"reduction": "max"}, "reduction"),
        (WorstNLLLoss, {"utopia": "min"}, "utopia"),
    ],
)
def test_constructor_validation(cls, kwargs, match):
    with pytest.raises(ValueError, match=match):
        cls(FixedNLL(NLL), **kwargs)
    with pytest.raises(ValueError, match="world_model"):
        MeanNLLLoss(nn.Linear(2, 2))


def test_objective_vmaps_over_twins_with_per_twin_alpha():
    torch.manual_seed(0)
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    td = group_td()
    loss = SPMOLoss(model, alpha=0.5, beta=0.01)
    params = TensorDict.from_module(model)
    other = params.apply(lambda x: x + 0.1 * torch.randn_like(x))
    alphas = torch.tensor([0.2, 0.8])

    def twin(p, alpha, data):
        with p.to_module(model):
            return loss.objective(-model.agent_log_prob(data), model.agent_mask(data), alpha)

    out = torch.vmap(twin, (0, 0, None))(torch.stack([params, other]), alphas, td)
    for i, (p, a) in enumerate(((params, 0.2), (other, 0.8))):
        loss.alpha = a
        with p.to_module(model):
            torch.testing.assert_close(out[i], loss(td)["loss_nll"])
    torch.testing.assert_close(
        loss.loss_from_nll(-model.agent_log_prob(td), alpha=0.8), loss(td)["loss_nll"]
    )


def test_functional_matches_direct_formulas():
    g = torch.Generator().manual_seed(0)
    nll = torch.rand(7, 5, 2, generator=g) * 4
    shifted, u = F.utopia_shift(nll)
    flat = nll.reshape(-1, 2)
    torch.testing.assert_close(u, flat.amin(0))
    mean, worst = F.column_mean(shifted), F.column_worst(shifted)
    torch.testing.assert_close(mean, (flat - flat.amin(0)).mean(0))
    torch.testing.assert_close(worst, flat.amax(0) - flat.amin(0))
    alpha = torch.tensor(0.4)
    torch.testing.assert_close(F.idmo(mean, worst, alpha), mean + 0.4 * worst)
    # A column with no valid sample contributes nothing.
    mask = torch.ones(7, 5, 2, dtype=torch.bool)
    mask[..., 1] = False
    shifted, u = F.utopia_shift(nll, mask)
    assert float(F.column_worst(shifted, mask)[1]) == 0.0 and float(u[1]) == 0.0


def train(loss_cls, seed, steps=5, **kwargs):
    torch.manual_seed(seed)
    model = GaussianWorldModel(3, 2, hidden_sizes=(16, 16))
    td = single_td(n=256, seed=seed)
    model.fit_normalizer(td)
    loss = loss_cls(model, **kwargs)
    opt = TAdam(model.parameters(), lr=1e-2)
    values = []
    for step in range(steps):
        batch = td[step * 32 : (step + 1) * 32]
        out = loss(batch)
        opt.zero_grad()
        out["loss_nll"].backward()
        opt.step()
        values.append(out["loss_nll"].detach())
    return torch.stack(values), TensorDict.from_module(model)


@pytest.mark.parametrize(("loss_cls", "kwargs"), [(SPMOLoss, {"alpha": 0.4}), (WorstNLLLoss, {})])
def test_same_seed_same_result(loss_cls, kwargs):
    losses_a, params_a = train(loss_cls, seed=3, **kwargs)
    losses_b, params_b = train(loss_cls, seed=3, **kwargs)
    torch.testing.assert_close(losses_a, losses_b, rtol=0, atol=0)
    torch.testing.assert_close(params_a, params_b, rtol=0, atol=0)
    losses_c, _ = train(loss_cls, seed=4, **kwargs)
    assert not torch.equal(losses_a, losses_c)


def heteroscedastic(n, g):
    obs = torch.rand(n, 2, generator=g) * 4 - 2
    action = torch.rand(n, 1, generator=g) * 2 - 1
    noise_std = 0.05 + 0.5 * obs[:, :1].abs()  # noise grows with |s_0|
    loc = obs + torch.cat([torch.sin(obs[:, :1]) + action, 0.5 * obs[:, 1:] * action], -1)
    nxt = loc + noise_std * torch.randn(n, 2, generator=g)
    td = TensorDict(
        {"observation": obs, "action": action, ("next", "observation"): nxt}, batch_size=[n]
    )
    oracle_nll = -torch.distributions.Normal(loc, noise_std).log_prob(nxt).sum(-1).mean()
    return td, float(oracle_nll)


@pytest.fixture
def one_thread():
    # Tiny matmuls: one intra-op thread is faster and immune to a busy machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_short_fit_lowers_validation_nll(one_thread):
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    (train_td, _), (val_td, oracle) = heteroscedastic(4096, g), heteroscedastic(1024, g)
    model = GaussianWorldModel(2, 1, hidden_sizes=(64, 64)).fit_normalizer(train_td)
    loss = MeanNLLLoss(model)
    opt = TAdam(model.parameters(), lr=3e-3)

    def val_nll():
        with torch.no_grad():
            return float(-model.agent_log_prob(val_td).mean())

    start = val_nll()
    perm = torch.randperm(4096, generator=g)
    for step in range(400):
        idx = perm[(step * 64) % 4096 : (step * 64) % 4096 + 64]
        out = loss(train_td[idx])
        opt.zero_grad()
        out["loss_nll"].backward()
        opt.step()
    end = val_nll()
    # Most of the gap to the true conditional density's NLL is closed.
    assert end - oracle < 0.25 * (start - oracle), (start, end, oracle)
    # Heteroscedastic noise is learned: predicted std grows with |s_0|.
    probe_obs = torch.tensor([[0.0, 0.0], [1.8, 0.0]])
    _, scale = model.predict(probe_obs, torch.zeros(2, 1))
    assert scale[1, 0] > 2 * scale[0, 0]


def test_vmapped_twin_gradients_equal_separate_gradients():
    torch.manual_seed(0)
    model = GaussianWorldModel(3, 2, hidden_sizes=(16,))
    td = single_td(n=32)
    model.fit_normalizer(td)
    loss = IDMOLoss(model, alpha=0.5)
    params = TensorDict.from_module(model).detach()
    other = params.apply(lambda x: x + 0.05 * torch.randn_like(x))
    alphas = torch.tensor([0.1, 0.9])

    def objective(p, alpha):
        with p.to_module(model):
            return loss.objective(-model.agent_log_prob(td), None, alpha)

    grads = torch.vmap(torch.func.grad(objective))(torch.stack([params, other]), alphas)
    for i, (p, a) in enumerate(((params, 0.1), (other, 0.9))):
        loss.alpha = a
        p = p.clone()
        for name, _ in model.named_parameters():
            p.get(tuple(name.split("."))).requires_grad_(True)
        with p.to_module(model):
            loss(td)["loss_nll"].backward()
        for name, _ in model.named_parameters():
            key = tuple(name.split("."))
            torch.testing.assert_close(grads[i][key], p.get(key).grad)


def test_multi_group_loss_and_single_agent_mask():
    from torchrl_bv.modules import MultiGroupWorldModel

    torch.manual_seed(0)
    adv = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    prey = GaussianWorldModel(5, 4, group="agent", n_agents=1, discrete_actions=True)
    model = MultiGroupWorldModel({"adversary": adv, "agent": prey})
    td = group_td()
    prey_td = group_td(seed=1)
    td["agent", "observation"] = prey_td["adversary", "observation"][:, :1]
    td["agent", "action"] = prey_td["adversary", "action"][:, :1]
    td["next", "agent", "observation"] = prey_td["next", "adversary", "observation"][:, :1]
    out = MeanNLLLoss(model)(td)["loss_nll"]
    expected = MeanNLLLoss(adv)(td)["loss_nll"] + MeanNLLLoss(prey)(td)["loss_nll"]
    torch.testing.assert_close(out, expected)
    with pytest.raises(ValueError, match="each group"):
        MeanNLLLoss(model).set_keys(observation="obs")
    # Single agent: a [N] mask selects samples.
    single = GaussianWorldModel(3, 2, hidden_sizes=(8,))
    data = single_td(n=10)
    data["mask"] = torch.arange(10) < 6
    torch.testing.assert_close(
        WorstNLLLoss(single)(data)["loss_nll"], WorstNLLLoss(single)(data[:6])["loss_nll"]
    )


def test_training_on_nearly_deterministic_dims_stays_finite(one_thread):
    # LunarLander-like leg contacts: a binary dim that almost never changes.
    g = torch.Generator().manual_seed(0)
    n = 2048
    obs = torch.randn(n, 3, generator=g)
    obs[:, 2] = (torch.rand(n, generator=g) < 0.5).float()
    nxt = obs + 0.1 * torch.randn(n, 3, generator=g)
    flips = torch.rand(n, generator=g) < 0.01
    nxt[:, 2] = torch.where(flips, 1.0 - obs[:, 2], obs[:, 2])
    td = TensorDict(
        {"observation": obs, "action": torch.zeros(n, 1), ("next", "observation"): nxt},
        batch_size=[n],
    )
    torch.manual_seed(0)
    model = GaussianWorldModel(3, 1, hidden_sizes=(32, 32)).fit_normalizer(td)
    loss = SPMOLoss(model, alpha=0.5)
    opt = TAdam(model.parameters(), lr=1e-2)
    for step in range(150):
        out = loss(td[(step * 64) % n : (step * 64) % n + 64])
        opt.zero_grad()
        out["loss_nll"].backward()
        opt.step()
        assert torch.isfinite(out["loss_nll"])
    assert all(torch.isfinite(p).all() for p in model.parameters())
    _, scale = model.predict(obs, torch.zeros(n, 1))
    # The std of the contact dim stays above the soft floor exp(min_log_std) * target std.
    floor = torch.exp(torch.tensor(model.min_log_std)) * model.target_normalizer.scale[2]
    assert (scale[:, 2] >= 0.99 * floor).all() and torch.isfinite(scale).all()
    assert torch.isfinite(model.agent_log_prob(td)).all()


@pytest.mark.parametrize(
    ("loss_cls", "kwargs"),
    [(IDMOLoss, {"alpha": 0.6}), (SPMOLoss, {"alpha": 0.4, "beta": 0.05}), (WorstNLLLoss, {})],
)
def test_multi_agent_loss_equals_loop_over_separate_models(loss_cls, kwargs):
    # Reference: one plain single-agent model per agent, holding that agent's weights and
    # statistics, each with its own loss on its own data; the group loss is their sum and
    # each agent's gradient is that of its own separate model.
    from test_world_model import copy_agent

    torch.manual_seed(0)
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    td = group_td(n=48, seed=2)
    model.fit_normalizer(td)
    total = loss_cls(model, **kwargs)(td)["loss_nll"]
    total.backward()
    expected = 0.0
    for a in range(3):
        single = copy_agent(model, a)
        sub = TensorDict(
            {
                "observation": td["adversary", "observation"][:, a],
                "action": td["adversary", "action"][:, a],
                ("next", "observation"): td["next", "adversary", "observation"][:, a],
            },
            batch_size=[48],
        )
        value = loss_cls(single, **kwargs)(sub)["loss_nll"]
        value.backward()
        expected = expected + value.detach()
        for k in range(len(model.net.weights)):
            torch.testing.assert_close(model.net.weights[k].grad[a], single.net.weights[k].grad)
            torch.testing.assert_close(model.net.biases[k].grad[a, 0], single.net.biases[k].grad)
    torch.testing.assert_close(total.detach(), expected)
