import io
import math

import pytest
import torch
from tmomentum.optimizers import TAdam as RefTAdam
from torch import nn

from torchrl_bv.optim import TAdam


def _mlp(seed: int, dtype: torch.dtype = torch.float32) -> nn.Module:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(5, 16), nn.ReLU(), nn.Linear(16, 3)).to(dtype)


def _loss(model: nn.Module, step: int, dtype: torch.dtype) -> torch.Tensor:
    gen = torch.Generator().manual_seed(1000 + step)
    x = torch.randn(32, 5, generator=gen, dtype=dtype)
    # Heavy-tailed targets give outlier gradients, where the Student-t weight matters.
    y = torch.empty(32, 3, dtype=dtype).cauchy_(generator=gen) if step % 7 == 0 else x[:, :3]
    return (model(x) - y).pow(2).mean()


OPTIONS = [
    {},
    {"lr": 1e-2, "k_dof": 0.5},
    {"lr": 3e-3, "weight_decay": 1e-2},
    {"lr": 3e-3, "amsgrad": True},
    {"lr": 3e-3, "amsgrad": 0.9, "betas": (0.8, 0.99), "eps": 1e-6},
    {"lr": 3e-3, "k_dof": math.inf},
]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("options", OPTIONS)
def test_matches_tmomentum_step_for_step(options, dtype):
    ours_model, ref_model = _mlp(0, dtype), _mlp(0, dtype)
    ours, ref = (
        TAdam(ours_model.parameters(), **options),
        RefTAdam(ref_model.parameters(), **options),
    )
    torch.manual_seed(1)
    for step in range(50):
        for model, opt in ((ours_model, ours), (ref_model, ref)):
            opt.zero_grad()
            _loss(model, step, dtype).backward()
            opt.step()
        for p, q in zip(ours_model.parameters(), ref_model.parameters()):
            torch.testing.assert_close(p, q)
    for p, q in zip(ours_model.parameters(), ref_model.parameters()):
        s, r = ours.state[p], ref.state[q]
        assert s["step"] == r["step"] == 50
        for key in ("exp_avg", "exp_avg_sq", "W_t", "max_exp_avg_sq"):
            if key in r:
                torch.testing.assert_close(s[key], r[key])
    # The updates moved the parameters (so the comparison is not trivial).
    assert not torch.allclose(next(ours_model.parameters()), next(_mlp(0, dtype).parameters()))


def test_default_hyperparameters_match_reference():
    p = nn.Parameter(torch.zeros(3))
    ours, ref = TAdam([p]), RefTAdam([p])
    for key, value in ref.defaults.items():
        assert ours.defaults[key] == value, key
    assert ours.defaults["stacked_dims"] == 0


def test_infinite_dof_equals_adam():
    a, b = _mlp(0, torch.float64), _mlp(0, torch.float64)
    opt_a = TAdam(a.parameters(), lr=1e-2, k_dof=math.inf, weight_decay=1e-3)
    opt_b = torch.optim.Adam(b.parameters(), lr=1e-2, weight_decay=1e-3, foreach=False)
    for step in range(30):
        for model, opt in ((a, opt_a), (b, opt_b)):
            opt.zero_grad()
            _loss(model, step, torch.float64).backward()
            opt.step()
    for p, q in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(p, q)


def _stack(models):
    return [
        nn.Parameter(torch.stack([m.get_parameter(n).detach() for m in models]))
        for n, _ in models[0].named_parameters()
    ]


@pytest.mark.parametrize("options", [{}, {"amsgrad": True, "weight_decay": 1e-2}])
def test_stacked_equals_separate(options):
    models = [_mlp(0), _mlp(1)]
    stacked = _stack(models)
    opt = TAdam(stacked, lr=1e-2, stacked_dims=1, **options)
    refs = [RefTAdam(m.parameters(), lr=1e-2, **options) for m in models]
    gen = torch.Generator().manual_seed(3)
    for step in range(40):
        grads = [torch.randn(p.shape, generator=gen) for p in stacked]
        if step % 5 == 0:  # an outlier gradient for learner 1 only
            grads = [g * torch.tensor([1.0, 50.0]).view(2, *(1,) * (g.dim() - 1)) for g in grads]
        for p, g in zip(stacked, grads):
            p.grad = g.clone()
        opt.step()
        for i, (model, ref) in enumerate(zip(models, refs)):
            for q, g in zip(model.parameters(), grads):
                q.grad = g[i].clone()
            ref.step()
    for i, model in enumerate(models):
        for p, q in zip(stacked, model.parameters()):
            torch.testing.assert_close(p[i], q)
            torch.testing.assert_close(opt.state[p]["W_t"][i], refs[i].state[q]["W_t"])
            torch.testing.assert_close(opt.state[p]["exp_avg"][i], refs[i].state[q]["exp_avg"])
    assert opt.state[stacked[0]]["W_t"].shape == (2,)
    assert opt.state[stacked[0]]["dim"] == models[0][0].weight.numel()


def test_stacked_learners_are_isolated_from_non_finite_gradients():
    p = nn.Parameter(torch.zeros(2, 4))
    opt = TAdam([p], lr=0.1, stacked_dims=1)
    for _ in range(3):
        p.grad = torch.tensor([[1.0, 2.0, 3.0, 4.0], [math.nan, 1.0, 1.0, 1.0]])
        opt.step()
    assert torch.isfinite(p[0]).all() and torch.isfinite(opt.state[p]["W_t"][0])
    assert not torch.isfinite(p[1]).all()


def test_copy_learner_copies_every_state_tensor():
    p = nn.Parameter(torch.zeros(2, 4))
    opt = TAdam([p], lr=0.1, stacked_dims=1, amsgrad=True)
    for _ in range(3):
        p.grad = torch.randn(2, 4)
        opt.step()
    opt.copy_learner_(1, 0)
    for key in ("exp_avg", "exp_avg_sq", "max_exp_avg_sq", "W_t"):
        torch.testing.assert_close(opt.state[p][key][0], opt.state[p][key][1])
    with pytest.raises(ValueError, match="stacked_dims"):
        TAdam([nn.Parameter(torch.zeros(2))]).copy_learner_(0, 1)


def test_skips_parameters_without_gradient_and_runs_closure():
    a, b = nn.Parameter(torch.ones(3)), nn.Parameter(torch.ones(3))
    opt = TAdam([a, b], lr=0.1, k_dof=math.inf)

    def closure():
        opt.zero_grad()
        loss = (a * 2.0).sum()
        loss.backward()
        return loss

    assert opt.step(closure).item() == 6.0
    torch.testing.assert_close(a.detach(), torch.full((3,), 0.9))
    torch.testing.assert_close(b.detach(), torch.ones(3))
    assert b not in opt.state


def test_parameters_with_different_step_counts_match_tmomentum():
    # The first layer misses every third step, so the group's step counts differ.
    model, reference = _mlp(0), _mlp(0)
    opt = TAdam(model.parameters(), lr=1e-2)
    ref = RefTAdam(reference.parameters(), lr=1e-2)
    for step in range(8):
        for m, o in ((model, opt), (reference, ref)):
            o.zero_grad()
            _loss(m, step, torch.float32).backward()
            if step % 3 == 0:
                m[0].weight.grad = m[0].bias.grad = None
            o.step()
    assert opt.state[model[0].weight]["step"] != opt.state[model[2].weight]["step"]
    for p, q in zip(model.parameters(), reference.parameters()):
        torch.testing.assert_close(p, q)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"lr": -1.0}, "lr"),
        ({"eps": -1e-8}, "eps"),
        ({"betas": (1.0, 0.999)}, r"betas\[0\]"),
        ({"betas": (0.9, -0.1)}, r"betas\[1\]"),
        ({"betas": (0.9,)}, "betas"),
        ({"k_dof": 0.0}, "k_dof"),
        ({"k_dof": -math.inf}, "k_dof"),
        ({"weight_decay": -1.0}, "weight_decay"),
        ({"amsgrad": 1.5}, "amsgrad"),
        ({"stacked_dims": -1}, "stacked_dims"),
        ({"stacked_dims": 1.0}, "stacked_dims"),
        ({"stacked_dims": 2}, "stacked_dims"),  # the parameter below has one dimension
    ],
)
def test_invalid_arguments_raise(kwargs, field):
    with pytest.raises(ValueError, match=field):
        TAdam([nn.Parameter(torch.zeros(3))], **kwargs)


def test_state_dict_round_trip_with_weights_only_load():
    def run(model, opt, steps):
        for step in steps:
            opt.zero_grad()
            _loss(model, step, torch.float32).backward()
            opt.step()

    model = _mlp(0)
    opt = TAdam(model.parameters(), lr=1e-2, amsgrad=True)
    run(model, opt, range(10))
    buffer = io.BytesIO()
    torch.save({"model": model.state_dict(), "opt": opt.state_dict()}, buffer)
    run(model, opt, range(10, 20))

    buffer.seek(0)
    saved = torch.load(buffer, weights_only=True)
    resumed = _mlp(5)
    resumed.load_state_dict(saved["model"])
    resumed_opt = TAdam(resumed.parameters(), lr=1e-2, amsgrad=True)
    resumed_opt.load_state_dict(saved["opt"])
    run(resumed, resumed_opt, range(10, 20))
    for p, q in zip(model.parameters(), resumed.parameters()):
        torch.testing.assert_close(p, q, rtol=0, atol=0)
