"""``compile=True``: the compiled training steps and imagined steps against eager ones.

The stated tolerance (``torchrl_bv.trainers.compiled.RTOL`` / ``ATOL``) is what compiled
training must keep against eager training on the same batches: inductor fuses and reorders
float32 arithmetic, so the numbers are not bitwise. What must be bitwise is checked with
``torch.equal``: the functional t-Adam update run eagerly, the uncompiled functional step
(the one a batch of another size takes) and every fallback to eager.

Compiling takes seconds to tens of seconds on a small machine: the trainer, twin and
planner comparisons are marked ``slow``; the fast suite compiles one toy step.
"""

from __future__ import annotations

import copy
import logging
import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_bv import _compile
from torchrl_bv.envs import (
    LunarLanderReward,
    LunarLanderTermination,
    ModelEnv,
    MPCPolicy,
    make_planner,
)
from torchrl_bv.meta import TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel
from torchrl_bv.objectives import IDMOLoss, SPMOLoss
from torchrl_bv.optim import TAdam
from torchrl_bv.optim.functional import STATE_TENSORS, tadam_scalars, tadam_update_
from torchrl_bv.trainers import FixedAlphaTrainer, PopulationTrainer
from torchrl_bv.trainers.compiled import ATOL, RTOL, CompiledTrainStep

BATCH = 64


def transitions(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 8, generator=g), torch.rand(n, 2, generator=g) * 2 - 1
    nxt = obs + 0.1 * torch.tanh(obs.roll(1, -1)) + 0.05 * torch.randn(n, 8, generator=g)
    nxt[:, :2] += 0.1 * act
    return TensorDict(
        observation=obs,
        action=act,
        next=TensorDict(observation=nxt, batch_size=[n]),
        batch_size=[n],
    )


def multi_transitions(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(batch_size=[n])
    for group, (agents, dim) in {"adversary": (3, 6), "agent": (1, 4)}.items():
        obs = torch.randn(n, agents, dim, generator=g)
        act = torch.randint(5, (n, agents), generator=g)
        td[group, "observation"] = obs
        td[group, "action"] = act
        td["next", group, "observation"] = obs + 0.1 * act.unsqueeze(-1) - 0.2
    return td


def single_model(train: TensorDict) -> GaussianWorldModel:
    torch.manual_seed(0)
    return GaussianWorldModel(8, 2, hidden_sizes=(16, 16)).fit_normalizer(train)


def multi_model(train: TensorDict) -> MultiGroupWorldModel:
    torch.manual_seed(0)
    groups = {
        g: GaussianWorldModel(d, 5, group=g, n_agents=a, discrete_actions=True, hidden_sizes=(16,))
        for g, (a, d) in {"adversary": (3, 6), "agent": (1, 4)}.items()
    }
    return MultiGroupWorldModel(groups).fit_normalizer(train)


def assert_params_close(a: torch.nn.Module, b: torch.nn.Module) -> None:
    pa, pb = dict(a.named_parameters()), dict(b.named_parameters())
    for name in pa:
        torch.testing.assert_close(pa[name], pb[name], rtol=RTOL, atol=ATOL, msg=name)


def assert_params_equal(a: torch.nn.Module, b: torch.nn.Module) -> None:
    pa, pb = dict(a.named_parameters()), dict(b.named_parameters())
    assert all(torch.equal(pa[name], pb[name]) for name in pa)


# ------------------------------------------------------------------- bitwise


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"weight_decay": 0.01, "amsgrad": True},
        {"k_dof": math.inf, "amsgrad": 0.5},
    ],
)
def test_tadam_update_run_eagerly_is_bitwise_tadam_step(options):
    """The functional update equals TAdam.step (flat buffers) bit for bit, step after step."""
    torch.manual_seed(0)
    shapes = [(2, 3, 4), (2, 5), (2, 1, 4)]
    params = [torch.nn.Parameter(torch.randn(s)) for s in shapes]
    mine = [torch.nn.Parameter(p.detach().clone()) for p in params]
    ref = TAdam(params, lr=1e-2, stacked_dims=1, **options)
    opt = TAdam(mine, lr=1e-2, stacked_dims=1, **options)
    group = opt.param_groups[0]
    states = [opt._init_state(p, group) for p in mine]
    for step in range(1, 8):
        grads = [torch.randn(s) * (10.0 if step == 4 else 1.0) for s in shapes]  # an outlier
        for p, g in zip(params, grads):
            p.grad = g.clone()
        ref.step()
        scalars = [torch.tensor([x]) for x in tadam_scalars(group, step)]
        state = {n: [s[n] for s in states] for n in STATE_TENSORS if n in states[0]}
        with torch.no_grad():
            tadam_update_(group, mine, grads, state, *scalars)
        for p, q in zip(params, mine):
            assert torch.equal(p, q), step
        for p, s in zip(params, states):
            for name, value in ref.state[p].items():
                if torch.is_tensor(value):
                    assert torch.equal(value, s[name]), (step, name)


def test_uncompiled_functional_step_is_bitwise_the_eager_trainer():
    """A batch of another size runs the functional step uncompiled: eager numbers exactly.

    Every batch takes that path here (the compiled size is set to one that never occurs),
    so nothing is compiled and two epochs equal the eager trainer's bit for bit.
    """
    train, val = transitions(5 * BATCH + 10), transitions(50, 1)
    eager = FixedAlphaTrainer(SPMOLoss(single_model(train), alpha=0.5), lr=1e-3)
    functional = FixedAlphaTrainer(SPMOLoss(single_model(train), alpha=0.5), lr=1e-3, compile=True)
    functional._compiled_step.batch_size = -1
    for _ in range(2):
        assert eager.train_epoch(train, val) == functional.train_epoch(train, val)
    assert_params_equal(eager.world_model, functional.world_model)
    assert functional._compiled_step.compiled.graphs == 0
    state, other = eager.optimizer.state_dict(), functional.optimizer.state_dict()
    for key, value in state["state"].items():
        for name, tensor in value.items():
            assert torch.equal(torch.as_tensor(tensor), torch.as_tensor(other["state"][key][name]))


@pytest.mark.parametrize(
    ("kind", "vectorize"), [("single", "batched"), ("multi", "batched"), ("single", "vmap")]
)
def test_uncompiled_functional_population_step_is_bitwise_the_eager_population(kind, vectorize):
    """The population's functional step (its objective, gradient and t-Adam update, the SPMO
    branch share among the outputs) run uncompiled equals the eager population bit for bit."""
    data = transitions if kind == "single" else multi_transitions
    make = single_model if kind == "single" else multi_model
    train, val = data(4 * BATCH + 10), data(50, 1)
    eager, functional = (
        PopulationTrainer(
            SPMOLoss(make(train)),
            {"alpha": [0.0, 0.5, 1.0]},
            lr=1e-3,
            vectorize=vectorize,
            compile=c,
        )
        for c in (False, True)
    )
    functional._compiled_step.batch_size = -1
    for _ in range(2):
        assert eager.train_epoch(train, val) == functional.train_epoch(train, val)
    for p, q in zip(eager.learners.parameters(), functional.learners.parameters()):
        assert torch.equal(p, q)
    assert functional._compiled_step.compiled.graphs == 0


def test_eager_default_path_is_bitwise_unchanged_reference():
    """compile=False (the default) is the eager loop: equal to a hand-written reference."""
    train = transitions(3 * BATCH)
    trainer = FixedAlphaTrainer(IDMOLoss(single_model(train), alpha=0.5), lr=1e-3)
    assert trainer._compiled_step is None and trainer.compiled is False
    model = single_model(train)
    loss = IDMOLoss(model, alpha=0.5)
    opt = TAdam(model.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(0)
    trainer.train_epoch(train)
    perm = torch.randperm(train.shape[0], generator=generator)
    for batch in train[perm].split(BATCH):
        loss.objective(-model.agent_log_prob(batch)).backward()
        opt.step()
        opt.zero_grad()
    assert_params_equal(trainer.world_model, model)


def test_model_env_step_equals_the_base_class_step_bitwise():
    """ModelEnv._step builds the base class's result at once: same keys, same tensors."""
    from torchrl.envs.model_based import ModelBasedEnvBase

    for particles in (1, 3):
        env = ModelEnv(
            GaussianWorldModel(8, 2, hidden_sizes=(8,)),
            LunarLanderReward(),
            LunarLanderTermination(),
            action_bounds=(-1, 1),
            particles=particles,
        )
        td = env.reset(TensorDict(observation=torch.randn(4, 8) * 0.3, batch_size=[4]))
        td["action"] = torch.rand(4, 2) * 2 - 1
        torch.manual_seed(1)
        mine = env._step(td.clone())
        torch.manual_seed(1)
        base = ModelBasedEnvBase._step(env, td.clone())
        assert set(mine.keys(True, True)) == set(base.keys(True, True))
        for key in base.keys(True, True):
            assert torch.equal(mine[key], base[key]), key
        assert mine.batch_size == base.batch_size and mine.device == base.device


# ------------------------------------------------------------------ fallback


def test_failed_compilation_logs_one_line_and_trains_eagerly(monkeypatch, caplog):
    def no_compiler(self):
        raise RuntimeError("InductorError: CppCompileError: no C++ compiler\nlong details")

    monkeypatch.setattr(_compile.LazyCompiled, "_build", no_compiler)
    train, val = transitions(3 * BATCH + 5), transitions(40, 1)
    eager = FixedAlphaTrainer(IDMOLoss(single_model(train)), lr=1e-3)
    fallback = FixedAlphaTrainer(IDMOLoss(single_model(train)), lr=1e-3, compile=True)
    with caplog.at_level(logging.WARNING, logger="torchrl_bv.compile"):
        for _ in range(2):
            assert eager.train_epoch(train, val) == fallback.train_epoch(train, val)
    assert_params_equal(eager.world_model, fallback.world_model)
    records = [r for r in caplog.records if r.name == "torchrl_bv.compile"]
    assert len(records) == 1
    message = records[0].getMessage()
    assert "\n" not in message and "no C++ compiler" in message and "eagerly" in message


def test_unsupported_optimizer_logs_one_line_and_stays_eager(caplog):
    train = transitions(2 * BATCH)
    with caplog.at_level(logging.WARNING, logger="torchrl_bv.compile"):
        trainer = FixedAlphaTrainer(
            IDMOLoss(single_model(train)), optimizer_class=torch.optim.Adam, compile=True
        )
    assert trainer._compiled_step is None
    (record,) = caplog.records
    assert record.getMessage() == (
        "compile=True needs optimizer_class=TAdam, got torch.optim.adam.Adam; training eagerly"
    )


@pytest.mark.parametrize("bad", ["yes", 1, None])
def test_compile_flag_must_be_a_bool(bad):
    train = transitions(BATCH)
    with pytest.raises(ValueError, match=r"^compile must be a bool, got"):
        FixedAlphaTrainer(IDMOLoss(single_model(train)), compile=bad)
    with pytest.raises(ValueError, match=r"^compile must be a bool, got"):
        TwinMetaOptimizer(IDMOLoss(single_model(train)), WeightedMeanWorst(0.5), compile=bad)
    with pytest.raises(ValueError, match=r"^compile must be a bool, got"):
        PopulationTrainer(IDMOLoss(single_model(train)), {"alpha": [0.0, 1.0]}, compile=bad)


def test_model_env_compile_options_are_checked():
    env = ModelEnv(GaussianWorldModel(3, 1, hidden_sizes=(4,)), lambda t: t["action"])
    with pytest.raises(ValueError, match=r"^compile: ModelEnv accepts only fullgraph"):
        env.compile(mode="max-autotune")
    assert env.compile().compiled and not env.eager().compiled
    with pytest.raises(ValueError, match=r"^compile must be a bool or None"):
        MPCPolicy(make_planner(env, horizon=2, population=4, elites=2), compile="yes")


# ------------------------------------------------------------- compiled: fast


def test_compiled_toy_step_matches_eager_tadam_without_recompiling():
    """One small compiled step (fast suite): equal to eager t-Adam within the tolerance.

    The learning rate changes half way and the step count grows: still one graph.
    """
    torch.manual_seed(0)
    target = torch.randn(2, 5)
    w_eager = torch.nn.Parameter(torch.zeros(2, 5))
    w = torch.nn.Parameter(torch.zeros(2, 5))
    eager = TAdam([w_eager], lr=0.05, stacked_dims=1)
    opt = TAdam([w], lr=0.05, stacked_dims=1)

    def objective(params, x):
        loss = ((params["w"] * x - target) ** 2).sum()
        return loss, loss.detach()

    step = CompiledTrainStep(objective, {"w": w}, opt, "a toy step")
    for i in range(12):
        if i == 6:
            for o in (eager, opt):
                o.param_groups[0]["lr"] = 0.01
        x = torch.full((5,), 1.0 + 0.1 * i)
        loss = ((w_eager * x - target) ** 2).sum()
        loss.backward()
        eager.step()
        eager.zero_grad()
        torch.testing.assert_close(step(x), loss.detach(), rtol=RTOL, atol=ATOL)
        torch.testing.assert_close(w, w_eager, rtol=RTOL, atol=ATOL)
    assert step.failed is None, step.failed
    assert step.compiled.graphs == 1
    assert opt.state[w]["step"] == 12 and w.grad is None


# ------------------------------------------------------------- compiled: slow


@pytest.mark.slow
@pytest.mark.parametrize("loss_class", [IDMOLoss, SPMOLoss])
def test_compiled_fixed_alpha_trainer_matches_eager(loss_class):
    """3 epochs of 16 full batches and a partial one: parameters and stats within tolerance."""
    train, val = transitions(16 * BATCH + 10), transitions(100, 1)
    eager = FixedAlphaTrainer(loss_class(single_model(train), alpha=0.5), lr=1e-3)
    compiled = FixedAlphaTrainer(loss_class(single_model(train), alpha=0.5), lr=1e-3, compile=True)
    for epoch in range(3):
        if epoch == 2:  # a new learning rate is a new tensor value, not a new graph
            for t in (eager, compiled):
                t.optimizer.param_groups[0]["lr"] = 5e-4
        a, b = eager.train_epoch(train, val), compiled.train_epoch(train, val)
        assert a.keys() == b.keys()
        for key in a:
            torch.testing.assert_close(
                b[key], a[key], rtol=RTOL, atol=ATOL, equal_nan=True, msg=key
            )
    assert_params_close(eager.world_model, compiled.world_model)
    step = compiled._compiled_step
    assert step.failed is None and step.compiled.graphs == 1
    # the checkpoint of a compiled run resumes eagerly (same state layout)
    resumed = FixedAlphaTrainer(loss_class(single_model(train), alpha=0.5), lr=5e-4)
    resumed.load_state_dict(copy.deepcopy(compiled.state_dict()))
    resumed.train_epoch(train, val)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kind", "vectorize"), [("single", "batched"), ("multi", "batched"), ("single", "vmap")]
)
def test_compiled_twins_match_eager(kind, vectorize):
    """The twins' training (3 rounds, alpha changing per round) within the tolerance.

    Compared on ``_train_twins``, the step that is compiled: a whole meta round also takes
    discrete decisions (the winner, the sign of dL) that a rounding difference can flip
    when two twins are nearly equal.
    """
    data = transitions if kind == "single" else multi_transitions
    make = single_model if kind == "single" else multi_model
    train = data(8 * BATCH + 7)
    twins = {
        c: TwinMetaOptimizer(
            SPMOLoss(make(train)),
            WeightedMeanWorst(0.5),
            lr=1e-3,
            vectorize=vectorize,
            compile=c,
        )
        for c in (False, True)
    }
    for round_ in range(3):
        hyper = torch.tensor([[0.5, 0.0], [0.2 + 0.3 * round_, 0.0]])[:, :1]
        batches = twins[False].epoch_batches(train)
        twins[True].epoch_batches(train)  # the same generator draw
        a = twins[False]._train_twins(batches, hyper)
        b = twins[True]._train_twins(batches, hyper)
        for x, y in zip(a, b):
            torch.testing.assert_close(y, x, rtol=RTOL, atol=ATOL)
    pa, pb = twins[False].twin_params, twins[True].twin_params
    for key in pa.keys(True, True):
        torch.testing.assert_close(pb[key], pa[key], rtol=RTOL, atol=ATOL, msg=str(key))
    step = twins[True]._compiled_step
    assert step.failed is None and step.compiled.graphs == 1


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "vectorize"), [("single", "batched"), ("multi", "batched")])
def test_compiled_population_matches_eager(kind, vectorize):
    """3 epochs of 8 full batches and a partial one: every member's statistics and weights
    within the tolerance, one graph for the whole run."""
    data = transitions if kind == "single" else multi_transitions
    make = single_model if kind == "single" else multi_model
    train, val = data(8 * BATCH + 7), data(100, 1)
    eager, compiled = (
        PopulationTrainer(
            SPMOLoss(make(train)),
            {"alpha": [0.0, 0.3, 1.0]},
            WeightedMeanWorst(0.5),
            lr=1e-3,
            vectorize=vectorize,
            compile=c,
        )
        for c in (False, True)
    )
    for _ in range(3):
        a, b = eager.train_epoch(train, val), compiled.train_epoch(train, val)
        assert a.keys() == b.keys()
        for key in a:
            torch.testing.assert_close(
                b[key], a[key], rtol=RTOL, atol=ATOL, equal_nan=True, msg=key
            )
    pa, pb = eager.learners.canonical(), compiled.learners.canonical()
    for name in pa:
        torch.testing.assert_close(pb[name], pa[name], rtol=RTOL, atol=ATOL, msg=name)
    step = compiled._compiled_step
    assert step.failed is None and step.compiled.graphs == 1


@pytest.mark.slow
@pytest.mark.parametrize("particles", [1, 5])
def test_compiled_imagined_rollout_matches_eager(particles):
    """Rollouts of the compiled ModelEnv (mean and sampled particles, same draws)."""
    model = GaussianWorldModel(8, 2, hidden_sizes=(32, 32)).eval()
    envs = {
        c: ModelEnv(
            model,
            LunarLanderReward(),
            LunarLanderTermination(),
            action_bounds=(-1, 1),
            particles=particles,
            risk_q=0.5,
            compile=c,
        )
        for c in (False, True)
    }
    start = TensorDict(observation=torch.randn(20, 8) * 0.3, batch_size=[20])
    actions = torch.rand(20, 6, 2) * 2 - 1

    class Actions:  # the same action sequence for both
        def __init__(self) -> None:
            self.step = 0

        def __call__(self, td: TensorDict) -> TensorDict:
            td.set("action", actions[:, self.step])
            self.step += 1
            return td

    outs = {}
    for compiled, env in envs.items():
        torch.manual_seed(3)
        with torch.no_grad():
            outs[compiled] = env.rollout(
                6,
                Actions(),
                auto_reset=False,
                tensordict=env.reset(start.clone()),
                break_when_any_done=False,
            )
    for key in (("next", "observation"), ("next", "reward"), ("next", "done")):
        a, b = outs[False].get(key, None), outs[True].get(key, None)
        if a is None:
            continue
        if a.dtype == torch.bool:
            assert torch.equal(a, b)
        else:
            torch.testing.assert_close(b, a, rtol=RTOL, atol=1e-3)  # rewards are ~100
    step = envs[True]._compiled_step
    assert step.failed is None and step.graphs == 1
    # the planner on top: MPCPolicy(compile=True) compiles its environment
    policy = MPCPolicy(make_planner(envs[False], horizon=3, population=8, elites=2), compile=True)
    assert policy.env.compiled
