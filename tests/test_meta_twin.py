import copy
import io
import math

import pytest
import torch
from tensordict import TensorDict
from tmomentum.optimizers import TAdam as RefTAdam

from torchrl_bv.meta import (
    BetaMetaPolicy,
    FixedAlphaTrainer,
    MetaOptimizationError,
    TwinMetaOptimizer,
    WeightedMeanWorst,
)
from torchrl_bv.meta._twins import learner_layout
from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel
from torchrl_bv.objectives import IDMOLoss, MeanNLLLoss, SPMOLoss
from torchrl_bv.optim import TAdam
from torchrl_bv.trainers import TrainingError


def _single(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 3, generator=g), torch.randn(n, 1, generator=g)
    noise = torch.randn(n, 3, generator=g) * torch.rand(n, 1, generator=g)
    nxt = TensorDict(observation=0.9 * obs + 0.2 * act + 0.1 * noise, batch_size=[n])
    return TensorDict(observation=obs, action=act, next=nxt, batch_size=[n])


def _discrete(n, seed=0):
    td = _single(n, seed)
    td["action"] = torch.randint(3, (n,), generator=torch.Generator().manual_seed(seed))
    td["next", "observation"] = td["observation"] + 0.1 * td["action"].unsqueeze(-1)
    return td


def _discrete_model(train):
    torch.manual_seed(0)
    model = GaussianWorldModel(3, 3, discrete_actions=True, hidden_sizes=(16,))
    return model.fit_normalizer(train)


def _multi(n, seed=0):
    g = torch.Generator().manual_seed(seed)

    def group(agents, dim):
        return TensorDict(
            observation=torch.randn(n, agents, dim, generator=g),
            action=torch.randint(5, (n, agents), generator=g),
            batch_size=[n],
        )

    td = TensorDict(adversary=group(2, 4), agent=group(1, 3), batch_size=[n])
    td["next"] = TensorDict(
        adversary=TensorDict(
            observation=td["adversary", "observation"] * 0.8 + 0.1, batch_size=[n]
        ),
        agent=TensorDict(
            observation=td["agent", "observation"] + 0.05 * torch.randn(n, 1, 3, generator=g),
            batch_size=[n],
        ),
        batch_size=[n],
    )
    td["adversary", "mask"] = torch.rand(n, 2, generator=g) > 0.1
    return td


def _single_model(train):
    torch.manual_seed(0)
    return GaussianWorldModel(3, 1, hidden_sizes=(16, 16)).fit_normalizer(train)


def _multi_model(train):
    torch.manual_seed(0)
    groups = {
        "adversary": GaussianWorldModel(
            4, 5, group="adversary", n_agents=2, discrete_actions=True, hidden_sizes=(16,)
        ),
        "agent": GaussianWorldModel(
            3, 5, group="agent", n_agents=1, discrete_actions=True, hidden_sizes=(16,)
        ),
    }
    return MultiGroupWorldModel(groups).fit_normalizer(train)


def _group_model(train):
    torch.manual_seed(0)
    model = GaussianWorldModel(
        4, 5, group="adversary", n_agents=2, discrete_actions=True, hidden_sizes=(16,)
    )
    return model.fit_normalizer(train)


CASES = {
    "single-idmo": (_single, _single_model, IDMOLoss, {"alpha": (0.0, 1.0)}),
    "group-idmo": (_multi, _group_model, IDMOLoss, {"alpha": (0.0, 1.0)}),
    "multi-idmo": (_multi, _multi_model, IDMOLoss, {"alpha": (0.0, 1.0)}),
    "discrete-idmo": (_discrete, _discrete_model, IDMOLoss, {"alpha": (0.0, 1.0)}),
    "single-spmo-alpha-beta": (
        _single,
        _single_model,
        SPMOLoss,
        {"alpha": (0.0, 1.0), "beta": (1e-3, 1e-1)},
    ),
}


class PerAgentRefTAdam:
    """tmomentum's t-Adam on every agent's slice of agent-batched parameters, separately.

    The oracle for "each agent is its own model": an agent-batched parameter ``[A, ...]``
    is stepped as ``A`` independent tensors (shadow copies), exactly as ``A`` separate
    single-agent models with their own t-Adam would be.
    """

    def __init__(self, model, lr):
        layout = learner_layout(model)
        self.model, self.pairs = model, []
        for name, p in model.named_parameters():
            agents = layout[name][1]
            for a in [None] if agents is None else range(agents):
                shadow = torch.nn.Parameter((p if a is None else p[a]).detach().clone())
                self.pairs.append((p, a, shadow))
        self.opt = RefTAdam([shadow for _, _, shadow in self.pairs], lr=lr)

    def zero_grad(self):
        self.model.zero_grad(set_to_none=True)

    def step(self):
        for p, a, shadow in self.pairs:
            shadow.grad = (p.grad if a is None else p.grad[a]).clone()
        self.opt.step()
        with torch.no_grad():
            for p, a, shadow in self.pairs:
                (p if a is None else p[a]).copy_(shadow)

    def state_dict(self):
        return self.opt.state_dict()

    def load_state_dict(self, state):
        self.opt.load_state_dict(state)
        with torch.no_grad():  # the shadows follow the model they mirror
            for p, a, shadow in self.pairs:
                shadow.copy_(p if a is None else p[a])


def _sequential_epoch(model, loss, alpha_beta, optimizer, batches):
    for batch in batches:
        nll = -model.agent_log_prob(batch)
        objective = loss.objective(nll, model.agent_mask(batch), **alpha_beta)
        optimizer.zero_grad()
        objective.backward()
        optimizer.step()


@pytest.mark.parametrize(
    ("case", "vectorize"),
    [(case, "auto") for case in CASES]
    + [("single-idmo", "vmap"), ("multi-idmo", "vmap"), ("single-spmo-alpha-beta", "vmap")],
)
def test_vectorised_twins_equal_sequential_training(case, vectorize):
    make_data, make_model, loss_cls, ranges = CASES[case]
    train, val = make_data(160, 0), make_data(48, 1)
    meta = WeightedMeanWorst(0.5)
    model = make_model(train)
    reference = [copy.deepcopy(model), copy.deepcopy(model)]
    policy = BetaMetaPolicy(ranges)
    twins = TwinMetaOptimizer(
        loss_cls(model),
        meta,
        policy=policy,
        lr=3e-3,
        batch_size=32,
        meta_lr=0.0,
        vectorize=vectorize,
    )
    expected = "VmapTwins" if vectorize == "vmap" else "BatchedTwins"
    assert twins.vectorize == expected
    # Reference: two separate models, tmomentum's t-Adam per agent, the same batches in the
    # same order.
    refs = [PerAgentRefTAdam(m, lr=3e-3) for m in reference]
    ref_losses = [loss_cls(m) for m in reference]
    for _ in range(2):
        state = twins.generator.get_state()
        stats = twins.train_epoch(train, val)
        gen = torch.Generator().set_state(state)
        values = [policy.mean().detach(), policy.sample(generator=gen)]
        perm = torch.randperm(160, generator=gen)
        batches = train[perm].split(32)
        for i in (0, 1):
            kwargs = dict(zip(policy.names, values[i]))
            _sequential_epoch(reference[i], ref_losses[i], kwargs, refs[i], batches)
        assert stats["meta_base"] == pytest.approx(meta(reference[0], val), rel=1e-5)
        assert stats["meta_sample"] == pytest.approx(meta(reference[1], val), rel=1e-5)
        assert stats["alpha_sample"] == pytest.approx(float(values[1][0]))
        winner = int(stats["winner_sample"])
        assert winner == int(stats["meta_sample"] <= stats["meta_base"])
        for (name, p), q in zip(model.named_parameters(), reference[winner].parameters()):
            torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
            for i in (0, 1):  # both twins hold the winner after the copy
                torch.testing.assert_close(twins.twin_params[tuple(name.split("."))][i], q)
        # The loser restarts from the winner, optimiser state included (as the twins do).
        reference[1 - winner].load_state_dict(reference[winner].state_dict())
        refs[1 - winner].load_state_dict(copy.deepcopy(refs[winner].state_dict()))


def test_twins_equal_after_each_epoch_including_optimizer_state():
    train, val = _single(128), _single(32, 1)
    twins = TwinMetaOptimizer(
        IDMOLoss(_single_model(train)), WeightedMeanWorst(1.0), lr=1e-2, meta_lr=1e-2
    )
    for _ in range(3):
        twins.train_epoch(train, val)
        for p in twins.optimizer.param_groups[0]["params"]:
            torch.testing.assert_close(p[0], p[1], rtol=0, atol=0)
            state = twins.optimizer.state[p]
            for key in ("exp_avg", "exp_avg_sq", "W_t"):
                torch.testing.assert_close(state[key][0], state[key][1], rtol=0, atol=0)


class _PrefersAlpha:
    """Synthetic meta-objective: called for the base then the sample twin, it scores each by
    the alpha it was trained with (read from the optimiser), preferring large or small."""

    def __init__(self, sign):
        self.sign, self.calls, self.twins = sign, 0, None

    def __call__(self, model, data):
        index = self.calls % 2
        self.calls += 1
        return -self.sign * float(self.twins.epoch_hyperparameters[index, 0])


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_policy_gradient_sign(sign):
    train, val = _single(64), _single(16, 1)
    meta = _PrefersAlpha(sign)
    twins = TwinMetaOptimizer(
        IDMOLoss(_single_model(train)), meta, lr=1e-3, meta_lr=2e-2, batch_size=64
    )
    meta.twins = twins
    start = float(twins.policy.mean().detach())
    for _ in range(15):
        twins.train_epoch(train, val)
    end = float(twins.policy.mean().detach())
    assert sign * (end - start) > 0.1, (start, end)


def test_warmup_keeps_policy_still_and_entropy_bonus_widens_it():
    train, val = _single(64), _single(16, 1)
    constant = lambda model, data: 1.0  # noqa: E731  (no signal: only the bonus acts)
    twins = TwinMetaOptimizer(
        IDMOLoss(_single_model(train)),
        constant,
        policy=BetaMetaPolicy(init_concentration=20.0),
        meta_lr=1e-2,
        entropy_coef=1.0,
        warmup_epochs=2,
        batch_size=64,
    )
    start = twins.policy.state_dict()
    entropy0 = float(twins.policy.entropy().detach())
    for epoch in range(14):
        stats = twins.train_epoch(train, val)
        assert stats["policy_updated"] == float(epoch >= 2)
        if epoch == 1:
            for key, value in twins.policy.state_dict().items():
                torch.testing.assert_close(value, start[key])
    assert float(twins.policy.entropy().detach()) > entropy0 + 0.3


def test_non_finite_twin_loses_and_both_non_finite_raise():
    train, val = _single(64), _single(16, 1)
    scores = iter([1.0, math.nan, math.inf, 2.0, math.nan, math.nan])
    twins = TwinMetaOptimizer(
        IDMOLoss(_single_model(train)), lambda m, d: next(scores), meta_lr=1e-2
    )
    policy_before = copy.deepcopy(twins.policy.state_dict())
    stats = twins.train_epoch(train, val)
    assert stats["nonfinite_sample"] == 1.0 and stats["winner_sample"] == 0.0
    assert stats["policy_updated"] == 0.0 and math.isnan(stats["meta_delta"])
    stats = twins.train_epoch(train, val)
    assert stats["nonfinite_base"] == 1.0 and stats["winner_sample"] == 1.0
    for key, value in twins.policy.state_dict().items():
        torch.testing.assert_close(value, policy_before[key])
    with pytest.raises(MetaOptimizationError, match="epoch 2: every twin is non-finite"):
        twins.train_epoch(train, val)


@pytest.mark.parametrize("case", ["single-idmo", "multi-idmo"])
@pytest.mark.parametrize("vectorize", ["auto", "vmap"])
@pytest.mark.parametrize("bad", [0, 1])
def test_twin_diverging_in_training_loses_without_touching_the_other(case, vectorize, bad):
    make_data, make_model, loss_cls, _ = CASES[case]
    train, val = make_data(64, 0), make_data(32, 1)
    model = make_model(train)
    clean = TwinMetaOptimizer(loss_cls(copy.deepcopy(model)), WeightedMeanWorst(0.5))
    twins = TwinMetaOptimizer(loss_cls(model), WeightedMeanWorst(0.5), vectorize=vectorize)
    with torch.no_grad():
        twins.twins.parameters()[0][bad].fill_(math.nan)  # only twin `bad` diverges
    stats, expected = twins.train_epoch(train, val), clean.train_epoch(train, val)
    key = ("nonfinite_base", "nonfinite_sample")
    assert (stats[key[bad]], stats[key[1 - bad]]) == (1.0, 0.0)
    assert stats["winner_sample"] == float(1 - bad) and stats["policy_updated"] == 0.0
    # The healthy twin trained exactly as without the NaN next to it, and was kept.
    healthy = ("meta_base", "meta_sample")[1 - bad]
    assert stats[healthy] == pytest.approx(expected[healthy], rel=1e-6)
    for p in twins.optimizer.param_groups[0]["params"]:
        assert torch.isfinite(p).all()
        for value in twins.optimizer.state[p].values():
            if isinstance(value, torch.Tensor):
                assert torch.isfinite(value).all()


def test_invalid_arguments():
    train = _single(16)
    model = _single_model(train)
    meta = WeightedMeanWorst(0.5)
    with pytest.raises(ValueError, match="declare coefficients to meta-optimise"):
        TwinMetaOptimizer(MeanNLLLoss(model), meta)
    with pytest.raises(ValueError, match="'gamma' is not a coefficient of IDMOLoss"):
        TwinMetaOptimizer(IDMOLoss(model), meta, policy=BetaMetaPolicy({"gamma": (0, 1)}))
    with pytest.raises(ValueError, match="'beta' is not a coefficient of IDMOLoss"):
        TwinMetaOptimizer(
            IDMOLoss(model), meta, policy=BetaMetaPolicy({"alpha": (0, 1), "beta": (0, 1)})
        )
    with pytest.raises(ValueError, match="batch_size"):
        TwinMetaOptimizer(IDMOLoss(model), meta, batch_size=0)
    with pytest.raises(ValueError, match="warmup_epochs"):
        TwinMetaOptimizer(IDMOLoss(model), meta, warmup_epochs=-1)
    with pytest.raises(ValueError, match="meta_objective"):
        TwinMetaOptimizer(IDMOLoss(model), None)
    with pytest.raises(ValueError, match="vectorize"):
        TwinMetaOptimizer(IDMOLoss(model), meta, vectorize="loop")

    class Custom(GaussianWorldModel):  # its columns are not log_prob's: batched cannot run it
        def agent_log_prob(self, tensordict):
            return super().agent_log_prob(tensordict) - 1.0

    custom = Custom(3, 1, hidden_sizes=(4,)).fit_normalizer(train)
    with pytest.raises(ValueError, match="vectorize='batched' needs a GaussianWorldModel"):
        TwinMetaOptimizer(IDMOLoss(custom), meta, vectorize="batched")
    assert TwinMetaOptimizer(IDMOLoss(custom), meta).vectorize == "VmapTwins"
    multi = _multi_model(_multi(16))
    with pytest.raises(ValueError, match="every group"):
        TwinMetaOptimizer(IDMOLoss(multi), meta, policy=BetaMetaPolicy({"alpha_agent": (0, 1)}))


@pytest.mark.parametrize(
    ("case", "optimizer_class"),
    [("single-idmo", TAdam), ("multi-idmo", TAdam), ("single-idmo", torch.optim.AdamW)],
)
def test_state_dict_resume_equals_uninterrupted(case, optimizer_class):
    make_data, make_model, _, _ = CASES[case]
    train, val = make_data(96), make_data(32, 1)

    def make():
        return TwinMetaOptimizer(
            IDMOLoss(make_model(train)),
            WeightedMeanWorst(0.7),
            lr=1e-2,
            meta_lr=1e-2,
            optimizer_class=optimizer_class,
        )

    full = make()
    history = [full.train_epoch(train, val) for _ in range(4)]
    part = make()
    for _ in range(2):
        part.train_epoch(train, val)
    buffer = io.BytesIO()
    torch.save(part.state_dict(), buffer)
    buffer.seek(0)
    resumed = make()
    resumed.load_state_dict(torch.load(buffer, weights_only=True))
    resumed_history = [resumed.train_epoch(train, val) for _ in range(2)]
    assert resumed_history == history[2:]
    for p, q in zip(full.world_model.parameters(), resumed.world_model.parameters()):
        torch.testing.assert_close(p, q, rtol=0, atol=0)


def test_fixed_alpha_trainer_equals_hand_written_loop():
    train, val = _single(96), _single(32, 1)
    model = _single_model(train)
    reference = copy.deepcopy(model)
    raw_mean = WeightedMeanWorst(0.0, shift="none")  # the raw mean NLL, as val_nll_mean
    trainer = FixedAlphaTrainer(IDMOLoss(model, alpha=0.3), raw_mean, lr=1e-2)
    ref_opt = RefTAdam(reference.parameters(), lr=1e-2)
    ref_loss = IDMOLoss(reference, alpha=0.3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(2):
        stats = trainer.train_epoch(train, val)
        batches = train[torch.randperm(96, generator=gen)].split(64)
        _sequential_epoch(reference, ref_loss, {}, ref_opt, batches)
    for p, q in zip(model.parameters(), reference.parameters()):
        torch.testing.assert_close(p, q)
    assert stats["alpha_mean"] == pytest.approx(0.3)
    assert stats["val_meta"] == pytest.approx(raw_mean(reference, val), rel=1e-5)
    assert stats["val_nll_mean"] == pytest.approx(stats["val_meta"], rel=1e-5)


def test_fixed_alpha_trainer_raises_on_non_finite_loss():
    train = _single(32)
    model = _single_model(train)
    bad = train.clone()
    bad["next", "observation"][3, 0] = math.nan
    trainer = FixedAlphaTrainer(MeanNLLLoss(model))
    with pytest.raises(TrainingError, match="epoch 0") as raised:
        trainer.train_epoch(bad)
    assert not isinstance(raised.value, MetaOptimizationError)  # no meta-optimisation here
    assert issubclass(MetaOptimizationError, TrainingError)  # `except TrainingError` takes both


@pytest.mark.parametrize("vectorize", ["auto", "vmap"])
def test_one_alpha_per_group_equals_separate_group_losses(vectorize):
    train, val = _multi(96, 0), _multi(32, 1)
    model = _multi_model(train)
    reference = copy.deepcopy(model)
    policy = BetaMetaPolicy(
        {"alpha_adversary": (0.0, 1.0), "alpha_agent": (0.0, 1.0)},
        init_mean={"alpha_adversary": 0.2, "alpha_agent": 0.9},
    )
    twins = TwinMetaOptimizer(
        IDMOLoss(model),
        WeightedMeanWorst(0.5),
        policy=policy,
        lr=3e-3,
        meta_lr=0.0,
        batch_size=32,
        vectorize=vectorize,
    )
    assert twins.vectorize == ("VmapTwins" if vectorize == "vmap" else "BatchedTwins")
    # Reference: the base twin, i.e. every group trained by its own IDMO loss and alpha.
    groups = reference.submodels()
    losses = [IDMOLoss(groups[0], alpha=0.2), IDMOLoss(groups[1], alpha=0.9)]
    opt = RefTAdam(reference.parameters(), lr=3e-3)
    state = twins.generator.get_state()
    stats = twins.train_epoch(train, val)
    gen = torch.Generator().set_state(state)
    policy.sample(generator=gen)
    for batch in train[torch.randperm(96, generator=gen)].split(32):
        opt.zero_grad()
        sum(loss(batch)["loss_nll"] for loss in losses).backward()
        opt.step()
    assert stats["alpha_adversary_mean"] == pytest.approx(0.2)
    assert stats["alpha_agent_mean"] == pytest.approx(0.9)
    assert stats["meta_base"] == pytest.approx(WeightedMeanWorst(0.5)(reference, val), rel=1e-5)


def test_batched_twins_built_under_no_grad_train_every_parameter():
    train, val = _multi(64), _multi(32, 1)
    with torch.no_grad():
        twins = TwinMetaOptimizer(
            IDMOLoss(_multi_model(train)), WeightedMeanWorst(0.5), lr=1e-2, batch_size=16
        )
    assert twins.vectorize == "BatchedTwins"
    before = twins.twin_params.clone()
    twins.train_epoch(train, val)
    after = twins.twin_params
    for key in before.keys(include_nested=True, leaves_only=True):
        assert not torch.equal(before[key], after[key]), key


TORCH_OPTIMIZERS = {
    "adam": (torch.optim.Adam, {}),
    "adamw-amsgrad": (torch.optim.AdamW, {"weight_decay": 0.1, "amsgrad": True}),
    "sgd-nesterov": (torch.optim.SGD, {"momentum": 0.9, "nesterov": True}),
    "nadam": (torch.optim.NAdam, {}),
    "rmsprop-centered": (torch.optim.RMSprop, {"centered": True, "momentum": 0.5}),
}


@pytest.mark.parametrize(
    ("case", "vectorize", "optimizer"),
    [("single-idmo", "auto", name) for name in TORCH_OPTIMIZERS]
    + [("multi-idmo", "auto", "adam"), ("single-idmo", "vmap", "adam")],
)
def test_twins_with_a_torch_optimizer_equal_two_sequential_trainings(case, vectorize, optimizer):
    make_data, make_model, loss_cls, ranges = CASES[case]
    optimizer_class, kwargs = TORCH_OPTIMIZERS[optimizer]
    train, val = make_data(160, 0), make_data(48, 1)
    meta = WeightedMeanWorst(0.5)
    model = make_model(train)
    reference = [copy.deepcopy(model), copy.deepcopy(model)]
    policy = BetaMetaPolicy(ranges)
    twins = TwinMetaOptimizer(
        loss_cls(model),
        meta,
        policy=policy,
        lr=3e-3,
        batch_size=32,
        meta_lr=0.0,
        vectorize=vectorize,
        optimizer_class=optimizer_class,
        optimizer_kwargs=kwargs,
    )
    assert type(twins.optimizer) is optimizer_class
    # Reference: two separate models, each with its own torch optimiser, the same batches.
    refs = [optimizer_class(m.parameters(), lr=3e-3, **kwargs) for m in reference]
    ref_losses = [loss_cls(m) for m in reference]
    for _ in range(3):
        state = twins.generator.get_state()
        stats = twins.train_epoch(train, val)
        gen = torch.Generator().set_state(state)
        values = [policy.mean().detach(), policy.sample(generator=gen)]
        batches = train[torch.randperm(160, generator=gen)].split(32)
        for i in (0, 1):
            kwargs_i = dict(zip(policy.names, values[i]))
            _sequential_epoch(reference[i], ref_losses[i], kwargs_i, refs[i], batches)
        assert stats["meta_base"] == pytest.approx(meta(reference[0], val), rel=1e-5)
        assert stats["meta_sample"] == pytest.approx(meta(reference[1], val), rel=1e-5)
        winner = int(stats["winner_sample"])
        assert winner == int(stats["meta_sample"] <= stats["meta_base"])
        for (name, p), q in zip(model.named_parameters(), reference[winner].parameters()):
            torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
            for i in (0, 1):
                torch.testing.assert_close(twins.twin_params[tuple(name.split("."))][i], q)
        # Both twins now hold the winner's optimiser state, slice for slice.
        ref_state = refs[winner].state_dict()["state"]
        for index, (name, p) in enumerate(twins.twins.canonical().items()):
            stacked = twins.optimizer.state[_leaf(twins, name)]
            for key, value in ref_state[index].items():
                if value.dim() == 0:  # the step count, shared by both twins
                    torch.testing.assert_close(stacked[key], value)
                    continue
                for i in (0, 1):
                    got = stacked[key].view(2, *p.shape[1:])[i]
                    torch.testing.assert_close(got, value, rtol=1e-4, atol=1e-5)
        reference[1 - winner].load_state_dict(reference[winner].state_dict())
        refs[1 - winner].load_state_dict(copy.deepcopy(refs[winner].state_dict()))


def _leaf(twins, name):
    """The optimiser's stacked leaf of a model parameter (the batched twins may view it)."""
    view = twins.twins.canonical()[name]
    for leaf in twins.optimizer.param_groups[0]["params"]:
        if leaf.data_ptr() == view.data_ptr() and leaf.numel() == view.numel():
            return leaf
    raise AssertionError(name)


def test_optimizer_class_is_validated():
    train = _single(16)
    model = _single_model(train)
    meta = WeightedMeanWorst(0.5)

    class MyAdam(torch.optim.Adam):  # a subclass may change the update: refused
        pass

    for bad in (torch.optim.LBFGS, torch.optim.SparseAdam, MyAdam):
        with pytest.raises(ValueError, match="optimizer_class must be element-wise.*Adam"):
            TwinMetaOptimizer(IDMOLoss(model), meta, optimizer_class=bad)
    for bad in (torch.nn.Linear, "torch.optim.Adam", torch.optim.Adam([torch.zeros(1)])):
        for trainer in (TwinMetaOptimizer, FixedAlphaTrainer):
            with pytest.raises(ValueError, match="optimizer_class must be a torch.optim.Opt"):
                trainer(IDMOLoss(model), meta, optimizer_class=bad)
    with pytest.raises(ValueError, match="optimizer_kwargs: torch.optim.Adam refused"):
        TwinMetaOptimizer(
            IDMOLoss(model), meta, optimizer_class=torch.optim.Adam, optimizer_kwargs={"k_dof": 1}
        )
    with pytest.raises(ValueError, match="optimizer_class must step without a closure"):
        FixedAlphaTrainer(IDMOLoss(model), optimizer_class=torch.optim.LBFGS)
    # The fixed-alpha trainer takes any optimiser, e.g. one that is not element-wise.
    fixed = FixedAlphaTrainer(IDMOLoss(model), optimizer_class=MyAdam)
    assert type(fixed.optimizer) is MyAdam


def test_fixed_alpha_trainer_with_a_torch_optimizer_equals_hand_written_loop():
    train, val = _single(96), _single(32, 1)
    model = _single_model(train)
    reference = copy.deepcopy(model)
    trainer = FixedAlphaTrainer(
        IDMOLoss(model, alpha=0.3),
        lr=1e-2,
        optimizer_class=torch.optim.Rprop,
        optimizer_kwargs={"etas": (0.4, 1.3)},
    )
    ref_opt = torch.optim.Rprop(reference.parameters(), lr=1e-2, etas=(0.4, 1.3))
    ref_loss = IDMOLoss(reference, alpha=0.3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(2):
        trainer.train_epoch(train, val)
        batches = train[torch.randperm(96, generator=gen)].split(64)
        _sequential_epoch(reference, ref_loss, {}, ref_opt, batches)
    for p, q in zip(model.parameters(), reference.parameters()):
        torch.testing.assert_close(p, q)
    assert not torch.equal(next(model.parameters()), next(_single_model(train).parameters()))


@pytest.mark.parametrize("case", ["single", "multi"])
def test_kept_twins_validation_statistics_come_from_its_scoring_pass(case, monkeypatch):
    # With eq. 17 as the meta-objective, scoring a twin computes exactly its validation
    # statistics: the kept twin's are read from there (no third pass), bit for bit what
    # nll_statistics of the kept model gives; another chunking keeps the separate pass.
    from torchrl_bv.meta import objectives

    data = _single if case == "single" else _multi
    train, val = data(300), data(120, 1)
    make = _single_model if case == "single" else _multi_model
    calls = []
    original = objectives.nll_statistics
    monkeypatch.setattr(
        objectives, "nll_statistics", lambda *a, **k: (calls.append(1), original(*a, **k))[1]
    )
    for meta, passes in ((WeightedMeanWorst(0.5), 0), (WeightedMeanWorst(0.5, batch_size=50), 1)):
        calls.clear()
        twins = TwinMetaOptimizer(IDMOLoss(make(train)), meta, lr=1e-3, num_samples=2)
        for _ in range(2):
            stats = twins.train_epoch(train, val)
            mean, worst = original(twins.world_model, val)
            assert stats["val_nll_mean"] == float(mean.mean())
            assert stats["val_nll_worst"] == float(worst.mean())
        assert len(calls) == 2 * passes
