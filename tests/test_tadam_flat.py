"""t-Adam's flat-buffer step is bit for bit the per-tensor step it replaced.

The reference is the step as it was before the flat buffers (``_legacy_step_group`` below,
verbatim): one ``torch._foreach_*`` op per update over the separate state tensors. Every
comparison is on the raw bits (``_bits``), so even a last-bit or signed-zero difference
fails, for t-Adam alone and for whole training epochs of both trainers on LunarLander- and
predator-prey-shaped models.
"""

import math
from typing import Any

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_bv.meta import FixedAlphaTrainer, TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel
from torchrl_bv.objectives import IDMOLoss, SPMOLoss
from torchrl_bv.optim import TAdam
from torchrl_bv.optim._flat import FlatState


def _legacy_step_group(self: TAdam, group: dict[str, Any]) -> None:
    params, grads, states = [], [], []
    for p in group["params"]:
        if p.grad is None:
            continue
        state = self.state[p]
        if len(state) == 0:
            state = self._init_state(p, group)
        params.append(p)
        grads.append(p.grad)
        states.append(state)
    if not params:
        return
    beta1, beta2 = group["betas"]
    lr, eps, amsgrad = group["lr"], group["eps"], group["amsgrad"]
    k_dof, ndim = group["k_dof"], group["stacked_dims"]
    exp_avgs = [s["exp_avg"] for s in states]
    exp_avg_sqs = [s["exp_avg_sq"] for s in states]
    for s in states:
        s["step"] += 1
    steps = {s["step"] for s in states}
    if len(steps) == 1:
        step = steps.pop()
        bias_corr2_sqrt = math.sqrt(1.0 - beta2**step)
        eps_scaled: Any = eps * bias_corr2_sqrt
        step_size: Any = -lr * bias_corr2_sqrt / (1.0 - beta1**step)
    else:
        corr2 = [math.sqrt(1.0 - beta2 ** s["step"]) for s in states]
        eps_scaled = [eps * c for c in corr2]
        step_size = [-lr * c / (1.0 - beta1 ** s["step"]) for s, c in zip(states, corr2)]
    if group["weight_decay"] != 0:
        grads = torch._foreach_add(grads, params, alpha=group["weight_decay"])
    if k_dof == math.inf:
        torch._foreach_lerp_(exp_avgs, grads, 1.0 - beta1)
    else:
        dev = torch._foreach_sub(grads, exp_avgs)
        torch._foreach_mul_(dev, dev)
        torch._foreach_div_(dev, torch._foreach_add(exp_avg_sqs, eps))
        wt = [d.reshape(*d.shape[:ndim], -1).sum(-1) for d in dev]
        one_minus = self._one_minus_betaw(states, wt, beta1)
        weights = [
            w.reshape(*w.shape, *((1,) * (m.dim() - ndim))) for w, m in zip(one_minus, exp_avgs)
        ]
        torch._foreach_lerp_(exp_avgs, grads, weights)
    torch._foreach_mul_(exp_avg_sqs, beta2)
    torch._foreach_addcmul_(exp_avg_sqs, grads, grads, value=1.0 - beta2)
    if amsgrad:
        max_sqs = [s["max_exp_avg_sq"] for s in states]
        if float(amsgrad) != 1.0:
            torch._foreach_mul_(max_sqs, float(amsgrad))
        torch._foreach_maximum_(max_sqs, exp_avg_sqs)
        denom = torch._foreach_sqrt(max_sqs)
    else:
        denom = torch._foreach_sqrt(exp_avg_sqs)
    torch._foreach_add_(denom, eps_scaled)
    torch._foreach_addcdiv_(params, exp_avgs, denom, step_size)


@pytest.fixture
def legacy(monkeypatch):
    """Call to switch every TAdam of the test to the reference step."""
    return lambda: monkeypatch.setattr(TAdam, "_step_group", _legacy_step_group)


def _bits(x: torch.Tensor) -> torch.Tensor:
    return x.detach().contiguous().view(-1).view(torch.uint8)


def _assert_same_bits(a: dict[str, Any], b: dict[str, Any], path: str = "") -> None:
    assert a.keys() == b.keys(), path
    for key, x in a.items():
        y = b[key]
        if isinstance(x, dict):
            _assert_same_bits(x, y, f"{path}/{key}")
        elif isinstance(x, torch.Tensor):
            assert x.shape == y.shape and x.dtype == y.dtype, f"{path}/{key}"
            assert torch.equal(_bits(x), _bits(y)), f"{path}/{key} differs"
        elif isinstance(x, float) and math.isnan(x):
            assert math.isnan(y), f"{path}/{key}"
        else:
            assert x == y, f"{path}/{key}"


def _uses_flat_buffers(opt: TAdam) -> bool:
    flats = list(opt._flat.values())
    storages = {f.flat["exp_avg"].untyped_storage().data_ptr() for f in flats}
    return bool(flats) and all(
        s["exp_avg"].untyped_storage().data_ptr() in storages for s in opt.state.values()
    )


OPTIONS = [
    {},
    {"lr": 1e-2, "k_dof": 0.5},
    {"lr": 3e-3, "weight_decay": 1e-2},
    {"lr": 3e-3, "amsgrad": True},
    {"lr": 3e-3, "amsgrad": 0.9, "betas": (0.8, 0.99), "eps": 1e-6},
    {"lr": 3e-3, "k_dof": math.inf},
    {"lr": 1e-3, "eps": 0.0},
]


def _train(opt: TAdam, params: list[nn.Parameter], steps: int, dtype: torch.dtype) -> None:
    gen = torch.Generator().manual_seed(0)
    for step in range(steps):
        opt.zero_grad()
        loss = 0.0
        for p in params:
            # Heavy-tailed targets now and then (outlier gradients), zeros elsewhere.
            target = torch.randn(p.shape, generator=gen, dtype=dtype)
            if step % 5 == 0:
                target = target.cauchy_(generator=gen)
            loss = loss + ((p - target) * (target > -1.0)).pow(2).sum()
        loss.backward()
        opt.step()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("stacked_dims", [0, 1, 2])
@pytest.mark.parametrize("options", OPTIONS)
def test_flat_step_equals_the_per_tensor_step_bitwise(options, stacked_dims, dtype, legacy):
    shapes = [(2, 3, 7, 5), (2, 3, 1, 5), (2, 3, 40), (2, 3, 129)]  # sizes off the vector width

    def run() -> tuple[list[nn.Parameter], TAdam]:
        torch.manual_seed(0)
        params = [nn.Parameter(torch.randn(s, dtype=dtype)) for s in shapes]
        opt = TAdam(params, stacked_dims=stacked_dims, **options)
        _train(opt, params, 25, dtype)
        return params, opt

    params, opt = run()
    assert _uses_flat_buffers(opt)
    legacy()
    ref_params, ref_opt = run()
    assert not ref_opt._flat
    for p, q in zip(params, ref_params):
        assert torch.equal(_bits(p), _bits(q))
    _assert_same_bits(opt.state_dict(), ref_opt.state_dict())


def test_flat_buffers_follow_loaded_and_replaced_state():
    def run(resume: bool) -> list[nn.Parameter]:
        torch.manual_seed(0)
        params = [nn.Parameter(torch.randn(2, 5)), nn.Parameter(torch.randn(2, 3, 4))]
        opt = TAdam(params, lr=1e-2, amsgrad=True, stacked_dims=1)
        _train(opt, params, 6, torch.float32)
        if resume:
            state = opt.state_dict()
            opt = TAdam(params, lr=1e-2, amsgrad=True, stacked_dims=1)
            opt.load_state_dict(state)
            assert not opt._flat
        _train(opt, params, 6, torch.float32)
        opt.copy_learner_(0, 1)  # in place on the views
        opt.state[params[0]]["exp_avg"] = opt.state[params[0]]["exp_avg"].clone()
        _train(opt, params, 6, torch.float32)
        assert _uses_flat_buffers(opt)
        return params

    uninterrupted, resumed = run(False), run(True)
    for p, q in zip(uninterrupted, resumed):
        assert torch.equal(_bits(p), _bits(q))


def test_unsupported_layouts_take_the_per_tensor_step():
    a = nn.Parameter(torch.zeros(4, 3).t())  # not contiguous
    b = nn.Parameter(torch.zeros(3, dtype=torch.float64))
    for params in ([a], [nn.Parameter(torch.zeros(3)), b]):
        opt = TAdam(params)
        for p in params:
            p.grad = torch.ones_like(p)
        opt.step()
        assert not opt._flat
    assert FlatState.supports([b], [torch.ones(3, dtype=torch.float64)])


# ----------------------------------------------------------- whole training epochs
def _lunar(n: int, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 8, generator=g), torch.rand(n, 2, generator=g) * 2 - 1
    nxt = obs + 0.05 * torch.tanh(obs.roll(1, -1)) + 0.02 * torch.randn(n, 8, generator=g)
    nxt[:, 6:] = (obs[:, 6:] > 0).float()  # leg contacts: nearly constant targets
    return TensorDict(
        {"observation": obs, "action": act, ("next", "observation"): nxt}, batch_size=[n]
    )


GROUPS = {"adversary": (3, 16), "agent": (1, 14)}


def _predator_prey(n: int, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(batch_size=[n])
    for group, (agents, dim) in GROUPS.items():
        obs = torch.randn(n, agents, dim, generator=g)
        act = torch.randint(5, (n, agents), generator=g)
        td[group, "observation"] = obs
        td[group, "action"] = act
        td["next", group, "observation"] = obs + 0.05 * act.unsqueeze(-1) - 0.1
    return td


def _model(kind: str, train: TensorDict) -> GaussianWorldModel | MultiGroupWorldModel:
    torch.manual_seed(0)
    if kind == "lunar_lander":
        model = GaussianWorldModel(8, 2, hidden_sizes=(32, 32))
    else:
        model = MultiGroupWorldModel(
            {
                group: GaussianWorldModel(
                    dim,
                    5,
                    group=group,
                    n_agents=agents,
                    discrete_actions=True,
                    hidden_sizes=(32, 32),
                )
                for group, (agents, dim) in GROUPS.items()
            }
        )
    return model.fit_normalizer(train)


def _trainer_run(kind: str, trainer: str, loss_class: type) -> dict[str, Any]:
    data = _lunar if kind == "lunar_lander" else _predator_prey
    train, val = data(448, 0), data(128, 1)
    model = _model(kind, train)
    if trainer == "single":
        run = FixedAlphaTrainer(
            loss_class(model, alpha=0.5), WeightedMeanWorst(0.5), lr=3e-3, batch_size=64
        )
    else:
        run = TwinMetaOptimizer(
            loss_class(model), WeightedMeanWorst(0.5), lr=3e-3, meta_lr=3e-2, batch_size=64
        )
    stats = [run.train_epoch(train, val) for _ in range(3)]
    return {
        "stats": dict(enumerate(stats)),
        "state": run.state_dict(),
        "flat": _uses_flat_buffers(run.optimizer),
    }


@pytest.mark.parametrize("loss_class", [IDMOLoss, SPMOLoss])
@pytest.mark.parametrize("trainer", ["single", "twin"])
@pytest.mark.parametrize("kind", ["lunar_lander", "predator_prey"])
def test_training_epochs_equal_the_per_tensor_step_bitwise(kind, trainer, loss_class, legacy):
    new = _trainer_run(kind, trainer, loss_class)
    assert new.pop("flat")
    legacy()
    reference = _trainer_run(kind, trainer, loss_class)
    assert not reference.pop("flat")
    _assert_same_bits(new, reference)
