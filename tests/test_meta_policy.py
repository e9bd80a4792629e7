import math

import pytest
import torch
from torch.distributions import Beta

from torchrl_bv.meta import BetaMetaPolicy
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
        (delta * policy.log_prob(alpha)).backward()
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
