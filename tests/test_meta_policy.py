import math

import pytest
import torch
from test_meta_twin import _single, _single_model
from torch.distributions import Beta

from torchrl_bv.meta import BetaMetaPolicy, TwinMetaOptimizer
from torchrl_bv.meta.policy import _log_mass_below
from torchrl_bv.objectives import IDMOLoss
from torchrl_bv.optim import TAdam


@pytest.mark.parametrize(
    ("ranges", "init_mean"),
    [
        (None, None),
        ({"alpha": (0.0, 1.0)}, 0.2),
        ({"alpha": (0.0, 1.0), "beta": (1e-5, 1e-3)}, {"alpha": 0.7, "beta": 1e-4}),
        ({"a": (-2.0, 3.0)}, 2.5),
    ],
)
@pytest.mark.parametrize("parametrization", ["mean_concentration", "concentrations"])
def test_initial_mean_is_exact_and_concentrations_bounded(ranges, init_mean, parametrization):
    torch.manual_seed(0)
    policy = BetaMetaPolicy(ranges, init_mean=init_mean, parametrization=parametrization)
    ranges = ranges or {"alpha": (0.0, 1.0)}
    if init_mean is None:
        expected = [(lo + hi) / 2 for lo, hi in ranges.values()]
    elif isinstance(init_mean, dict):
        expected = [init_mean[name] for name in ranges]
    else:
        expected = [init_mean] * len(ranges)
    torch.testing.assert_close(policy.mean().detach(), torch.tensor(expected))
    with torch.no_grad():  # perturb the network: the bound holds for any weights
        for p in policy.parameters():
            p.add_(torch.randn_like(p) * 5)
    a, b = policy.concentrations()
    if parametrization == "concentrations":
        assert bool((a >= 1.0).all() and (b >= 1.0).all())
    else:  # a + b above the floor, both positive and finite: a valid Beta for any weights
        assert bool((a + b >= 2.0 - 1e-4).all() and (a > 0).all() and (b > 0).all())
        assert bool(torch.isfinite(a).all() and torch.isfinite(b).all())


def test_log_prob_and_entropy_equal_a_scaled_beta():
    policy = BetaMetaPolicy({"alpha": (0.0, 1.0), "beta": (-1.0, 3.0)}, init_mean={"beta": 2.0})
    a, b = (c.detach() for c in policy.concentrations())
    value = torch.tensor([0.3, 0.5])
    expected = (
        Beta(a[0], b[0]).log_prob(torch.tensor(0.3))
        + Beta(a[1], b[1]).log_prob(torch.tensor((0.5 + 1.0) / 4.0))
        - math.log(4.0)
    )
    torch.testing.assert_close(policy.log_prob(value).detach(), expected)
    entropy = Beta(a, b).entropy().sum() + math.log(4.0)
    torch.testing.assert_close(policy.entropy().detach(), entropy)
    # A Beta(a, b) over [low, high] has mean low + (high - low) * a / (a + b).
    torch.testing.assert_close(
        policy.mean().detach(), torch.tensor([0.0, -1.0]) + torch.tensor([1.0, 4.0]) * a / (a + b)
    )


def test_samples_are_reproducible_in_range_and_follow_the_distribution():
    policy = BetaMetaPolicy({"alpha": (0.0, 1.0), "w": (2.0, 4.0)}, init_mean={"alpha": 0.25})
    first = policy.sample(generator=torch.Generator().manual_seed(7))
    again = policy.sample(generator=torch.Generator().manual_seed(7))
    torch.testing.assert_close(first, again, rtol=0, atol=0)
    gen = torch.Generator().manual_seed(0)
    draws = torch.stack([policy.sample(generator=gen) for _ in range(3000)])
    assert bool((draws[:, 0] > 0).all() and (draws[:, 0] < 1).all())
    assert bool((draws[:, 1] > 2).all() and (draws[:, 1] < 4).all())
    torch.testing.assert_close(draws.mean(0), policy.mean().detach(), atol=0.02, rtol=0)
    assert not draws.requires_grad


@pytest.mark.parametrize(
    ("parametrization", "lr"), [("mean_concentration", 1e-5), ("concentrations", 0.05)]
)
def test_reinforce_step_moves_the_mean_towards_a_better_sample(parametrization, lr):
    policy = BetaMetaPolicy(parametrization=parametrization)
    opt = torch.optim.SGD(policy.parameters(), lr=lr)
    for sample, delta in ((0.8, -1.0), (0.8, 1.0)):  # better / worse than the base twin
        policy_state = {k: v.clone() for k, v in policy.state_dict().items()}
        before = float(policy.mean().detach())
        opt.zero_grad()
        (delta * policy.log_prob(torch.tensor([sample]))).backward()
        opt.step()
        moved = float(policy.mean().detach()) - before
        assert moved * -delta > 0
        policy.load_state_dict(policy_state)


def test_default_optimizer_is_tadam_with_reference_lr():
    opt = BetaMetaPolicy().make_optimizer()
    assert isinstance(opt, TAdam) and opt.defaults["lr"] == 1e-4


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"ranges": {}}, "ranges"),
        ({"ranges": {"alpha": (1.0, 0.0)}}, "low < high"),
        ({"ranges": {"alpha": (0.0, math.inf)}}, "finite"),
        ({"init_mean": 1.0}, "strictly inside"),
        ({"init_mean": {"gamma": 0.5}}, "not in ranges"),
        (
            {"init_mean": 0.1, "init_concentration": 5.0, "parametrization": "concentrations"},
            "init_concentration >",
        ),
        ({"init_concentration": 1.5}, "init_concentration"),
        ({"init_concentration": 2.0}, "min_total_concentration = 2.0"),
        ({"min_concentration": -1.0}, "min_concentration"),
        ({"min_total_concentration": math.nan}, "min_total_concentration"),
        ({"parametrization": "logit"}, "parametrization must be one of"),
        ({"input_scale": 0.0}, "input_scale"),
        ({"hidden_size": 0}, "hidden_size"),
    ],
)
def test_invalid_arguments(kwargs, field):
    with pytest.raises(ValueError, match=field):
        BetaMetaPolicy(**kwargs)


def _reach(target: float, *, parametrization: str = "mean_concentration", steps: int) -> list:
    """ᾱ per step under t-Adam at the paper's meta lr on a noise-free |alpha - target|."""
    torch.manual_seed(0)
    policy = BetaMetaPolicy(parametrization=parametrization)
    opt = policy.make_optimizer(lr=1e-4)
    gen = torch.Generator().manual_seed(0)
    means = []
    for _ in range(steps):
        base = float(policy.mean().detach())
        alpha = policy.sample(generator=gen)
        delta = abs(float(alpha) - target) - abs(base - target)
        opt.zero_grad()
        policy.reinforce_objective(alpha[None], torch.tensor([[delta]])).backward()
        opt.step()
        means.append(float(policy.mean().detach()))
    return means


@pytest.mark.parametrize("target", [0.05, 0.95])
def test_default_parametrization_reaches_either_end_at_the_paper_meta_lr(target):
    means = _reach(target, steps=150)
    assert abs(means[-1] - target) < 0.05, means[-10:]
    # the form of 0.1 does not get far in the same budget: the reason for the new default
    old = _reach(target, parametrization="concentrations", steps=150)
    assert abs(old[-1] - 0.5) < 0.1, old[-10:]


def test_independent_hyperparameters_share_nothing():
    torch.manual_seed(0)
    policy = BetaMetaPolicy(
        {"alpha_a": (0.0, 1.0), "alpha_b": (0.0, 1.0)}, init_mean=0.3, independent=True
    )
    torch.testing.assert_close(policy.mean().detach(), torch.tensor([0.3, 0.3]))
    # the log-density of hyperparameter 0 depends only on network 0 (and its input)
    policy.log_probs(torch.tensor([0.4, 0.6]))[0].backward()
    assert all(p.grad is None or not p.grad.abs().sum() for p in policy.net[1].parameters())
    assert policy.constant_input.grad[1].abs().sum() == 0
    assert policy.constant_input.grad[0].abs().sum() > 0
    with pytest.raises(ValueError, match="independent"):
        BetaMetaPolicy(independent="yes")


class _Comparisons:
    """A meta-objective that makes every round one signed comparison of a scripted size.

    ``script[r] = (size, prefer_higher)``: in round ``r`` the base twin scores 0 and the
    sample twin ``-size`` (better) if it lies on the preferred side of ᾱ, else ``+size``.
    """

    def __init__(self, script):
        self.script, self.calls, self.twins = script, 0, None

    def __call__(self, model, data):
        index, round_ = self.calls % 2, self.calls // 2
        self.calls += 1
        if index == 0:
            return 0.0
        hyper = self.twins.epoch_hyperparameters  # [base, sample] x [alpha]
        size, prefer_higher = self.script[round_]
        return -size if bool(hyper[1, 0] > hyper[0, 0]) == prefer_higher else size


@pytest.mark.parametrize("meta_lr", [1e-3, 1e-4])
def test_a_noise_level_comparison_barely_moves_alpha_and_consistent_evidence_does(meta_lr):
    # The replay of issue #22: one comparison at noise level (1e-6) preferring a lower alpha,
    # then 50 consistent ones of 1e-2 preferring a higher one. Raw, the first one threw ᾱ
    # from 0.50 to 0.39 (meta lr 1e-4) or 0.01 (1e-3, the quick profile's), where the
    # clamped draws' density scores kept pushing it down (0.00 after the 50).
    train, val = _single(64), _single(16, 1)
    meta = _Comparisons([(1e-6, False)] + [(1e-2, True)] * 50)
    twins = TwinMetaOptimizer(
        IDMOLoss(_single_model(train)), meta, lr=1e-3, meta_lr=meta_lr, batch_size=64
    )
    meta.twins = twins
    start = float(twins.policy.mean().detach())
    stats = twins.train_epoch(train, val)
    assert stats["meta_delta"] in (1e-6, -1e-6)  # the round was the scripted comparison
    after_first = float(twins.policy.mean().detach())
    assert abs(after_first - start) < 0.01, after_first
    for _ in range(50):
        twins.train_epoch(train, val)
    end = float(twins.policy.mean().detach())
    assert end > start + 0.3, (start, after_first, end)


def test_reinforce_objective_divides_each_delta_by_its_first_nonzero_rounds_rms():
    torch.manual_seed(0)
    policy = BetaMetaPolicy({"alpha": (0.0, 1.0), "q": (0.0, 1.0)})
    # round 1: alpha's Delta L is 2; q's comparison is unusable (NaN): no term, no scale
    s1 = torch.tensor([[0.3, 0.6]])
    objective = policy.reinforce_objective(s1, torch.tensor([[2.0, math.nan]]))
    torch.testing.assert_close(objective, policy.log_probs(s1[0])[0] * 2.0 / 2.0)
    torch.testing.assert_close(policy.delta_scale, torch.tensor([2.0, 0.0]))
    # round 2, K = 2: alpha keeps its scale 2 (one usable term); q's first usable round
    # is all 0: no scale yet, terms 0
    s2 = torch.tensor([[0.4, 0.2], [0.7, 0.9]])
    objective = policy.reinforce_objective(s2, torch.tensor([[1.0, 0.0], [math.nan, 0.0]]))
    torch.testing.assert_close(objective, policy.log_probs(s2[0])[0] * 1.0 / 2.0)
    torch.testing.assert_close(policy.delta_scale, torch.tensor([2.0, 0.0]))
    # round 3: q's scale is the RMS of 3 and 1; alpha's Delta L 8 is divided by 2
    objective = policy.reinforce_objective(s2, torch.tensor([[8.0, 3.0], [math.nan, 1.0]]))
    scale_q = math.sqrt((9.0 + 1.0) / 2)
    torch.testing.assert_close(policy.delta_scale, torch.tensor([2.0, scale_q]))
    lp = torch.stack([policy.log_probs(s) for s in s2])
    expected = lp[0, 0] * 8.0 / 2.0 + (lp[0, 1] * 3.0 + lp[1, 1] * 1.0) / scale_q / 2
    torch.testing.assert_close(objective, expected)
    # the scale is part of the state; a state saved without it loads and starts afresh
    state = policy.state_dict()
    fresh = BetaMetaPolicy({"alpha": (0.0, 1.0), "q": (0.0, 1.0)})
    fresh.load_state_dict(state)
    torch.testing.assert_close(fresh.delta_scale, policy.delta_scale)
    fresh.load_state_dict({k: v for k, v in state.items() if k != "delta_scale"})
    assert fresh.delta_scale.tolist() == [0.0, 0.0]
    # every Delta L so far 0: no gradient (and no NaN)
    zero = BetaMetaPolicy()
    zero.reinforce_objective(torch.tensor([[0.3]]), torch.tensor([[0.0]])).backward()
    assert all(p.grad is not None and not p.grad.abs().sum() for p in zero.parameters())
    # scale_delta=False: Delta L as it is
    raw = BetaMetaPolicy(scale_delta=False)
    torch.testing.assert_close(
        raw.reinforce_objective(s1[:, :1], torch.tensor([[2.0]])), 2.0 * raw.log_prob(s1[0, :1])
    )
    with pytest.raises(ValueError, match="scale_delta"):
        BetaMetaPolicy(scale_delta=1)
    with pytest.raises(ValueError, match="delta must have shape"):
        policy.reinforce_objective(s1, torch.zeros(2, 2))


def _log_mass_below_reference(a: float, b: float, x: float) -> float:
    """log P(u <= x), u ~ Beta(a, b), by quadrature: with t = u^a the integrand is smooth,
    P = (1 / (a B(a, b))) * integral_0^{x^a} (1 - t^(1/a))^(b - 1) dt."""
    t = torch.linspace(0.0, x**a, 200_001, dtype=torch.float64)
    integral = torch.trapezoid((1 - t ** (1 / a)) ** (b - 1), t)
    log_beta = math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b)
    return float(torch.log(integral)) - math.log(a) - log_beta


@pytest.mark.parametrize(("a", "b"), [(0.05, 3.0), (0.3, 0.7), (2.0, 2.0), (1.5, 40.0)])
def test_log_mass_below_the_clamp_equals_quadrature_and_its_gradient(a, b):
    x = 1e-6
    expected = _log_mass_below_reference(a, b, x)
    at = torch.tensor(a, dtype=torch.float64, requires_grad=True)
    bt = torch.tensor(b, dtype=torch.float64, requires_grad=True)
    value = _log_mass_below(at, bt, x)
    assert float(value.detach()) == pytest.approx(expected, rel=1e-9, abs=1e-9)
    grad_a, grad_b = torch.autograd.grad(value, (at, bt))
    h = 1e-5
    fd_a = (_log_mass_below_reference(a + h, b, x) - _log_mass_below_reference(a - h, b, x)) / 2 / h
    fd_b = (_log_mass_below_reference(a, b + h, x) - _log_mass_below_reference(a, b - h, x)) / 2 / h
    assert float(grad_a) == pytest.approx(fd_a, rel=1e-5, abs=1e-6)
    assert float(grad_b) == pytest.approx(fd_b, rel=1e-5, abs=1e-6)


def test_log_probs_of_a_clamped_draw_is_the_log_mass_of_its_atom():
    policy = BetaMetaPolicy(
        {"alpha": (0.0, 1.0), "beta": (1e-5, 1e-3)},
        init_mean={"alpha": 0.02, "beta": 1e-5 + 0.02 * (1e-3 - 1e-5)},
    )
    a, b = (c.detach().double() for c in policy.concentrations())
    gen = torch.Generator().manual_seed(0)
    draws = torch.stack([policy.sample(generator=gen) for _ in range(200)])
    low = draws.min(0).values  # mean 0.02 with a + b = 4: most draws fall below 1e-6
    torch.testing.assert_close(low, torch.tensor([1e-6, 1e-5 + (1e-3 - 1e-5) * 1e-6]))
    lp = policy.log_probs(low).detach().double()
    for i in range(2):
        expected = _log_mass_below_reference(float(a[i]), float(b[i]), 1e-6)
        assert float(lp[i]) == pytest.approx(expected, rel=1e-5)
    # the upper clamp point is the atom {u >= 1 - eps}, i.e. {1 - u <= eps} of Beta(b, a)
    top = policy.log_probs(torch.tensor([1.0, 1e-3])).detach().double()
    for i in range(2):
        expected = _log_mass_below_reference(float(b[i]), float(a[i]), 1e-6)
        assert float(top[i]) == pytest.approx(expected, rel=1e-5)
    # inside, the density as before
    inside = torch.tensor([0.3, 5e-4])
    expected = Beta(a, b).log_prob(torch.tensor([0.3, (5e-4 - 1e-5) / (1e-3 - 1e-5)]).double())
    expected = expected - torch.log(torch.tensor([1.0, 1e-3 - 1e-5], dtype=torch.float64))
    torch.testing.assert_close(
        policy.log_probs(inside).detach().double(), expected, rtol=1e-5, atol=1e-5
    )


@pytest.mark.parametrize("meta_lr", [1e-3, 1e-4])
def test_a_policy_at_a_bound_comes_back_under_consistent_evidence(meta_lr):
    # ᾱ = 0.01 (where one raw noise comparison threw it at meta lr 1e-3): most draws are
    # clamped to 1e-6. Scored by the density at 1e-6, a clamped draw that lost pushed ᾱ
    # further down (0.00 after 100 rounds); scored as the atom below 1e-6 it comes back.
    torch.manual_seed(0)
    policy = BetaMetaPolicy(init_mean=0.01)
    opt = policy.make_optimizer(lr=meta_lr)
    gen = torch.Generator().manual_seed(0)
    clamped = 0
    for step in range(100):
        base = float(policy.mean().detach())
        alpha = policy.sample(generator=gen)
        clamped += step < 20 and float(alpha) <= 1.0001e-6  # at the clamp point
        delta = -1.0 if float(alpha) > base else 1.0  # a higher alpha is better
        opt.zero_grad()
        (delta * policy.log_prob(alpha)).backward()
        opt.step()
    assert clamped >= 10  # the premise: the policy sat at the bound
    assert float(policy.mean().detach()) > 0.5
