"""Beyond the reference scheme: K sampled twins, meta rounds every N batches, per-agent
decisions, per-agent t-Adam learners, and the loss holding the alpha in use."""

import copy
import math

import pytest
import torch
from test_meta_twin import (
    PerAgentRefTAdam,
    _group_model,
    _multi,
    _multi_model,
    _sequential_epoch,
    _single,
    _single_model,
)
from tmomentum.optimizers import TAdam as RefTAdam

from torchrl_bv.meta import BetaMetaPolicy, FixedAlphaTrainer, TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.meta._twins import per_agent_names
from torchrl_bv.objectives import IDMOLoss, SPMOLoss


def _draws(policy, state, k, n):
    gen = torch.Generator().set_state(state)
    samples = torch.stack([policy.sample(generator=gen) for _ in range(k)])
    perm = torch.randperm(n, generator=gen)
    return samples, perm


def test_k_sampled_twins_equal_k_plus_one_sequential_trainings_and_average_the_gradient():
    train, val = _single(160, 0), _single(48, 1)
    meta = WeightedMeanWorst(0.5)
    model = _single_model(train)
    reference = [copy.deepcopy(model) for _ in range(3)]
    twins = TwinMetaOptimizer(
        IDMOLoss(model), meta, lr=3e-3, batch_size=32, meta_lr=1e-4, num_samples=2
    )
    assert twins.twin_params.batch_size == torch.Size([3])
    refs = [RefTAdam(m.parameters(), lr=3e-3) for m in reference]
    losses = [IDMOLoss(m) for m in reference]
    mean = twins.policy.mean().detach()
    policy0 = copy.deepcopy(twins.policy)
    state = twins.generator.get_state()
    stats = twins.train_epoch(train, val)
    samples, perm = _draws(policy0, state, 2, 160)
    values = [mean, samples[0], samples[1]]
    for i in range(3):
        _sequential_epoch(
            reference[i], losses[i], {"alpha": values[i]}, refs[i], train[perm].split(32)
        )
    scores = [meta(m, val) for m in reference]
    assert stats["meta_base"] == pytest.approx(scores[0], rel=1e-5)
    assert stats["meta_sample"] == pytest.approx(scores[1], rel=1e-5)
    best = min(range(3), key=lambda i: (scores[i], -i))  # a sample wins ties
    assert stats["winner_sample"] == float(best > 0)
    for p, q in zip(model.parameters(), reference[best].parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    # The policy's gradient is the mean of the K REINFORCE terms (base twin as baseline),
    # each Delta L divided by the RMS of the first round's (this one's) two.
    deltas = [scores[k] - scores[0] for k in (1, 2)]
    scale = math.sqrt((deltas[0] ** 2 + deltas[1] ** 2) / 2)
    objective = sum(d / scale * policy0.log_prob(values[k]) for d, k in zip(deltas, (1, 2))) / 2
    grads = torch.autograd.grad(objective, list(policy0.parameters()))
    for g, p in zip(grads, twins.policy.parameters()):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-7)


def test_one_round_of_all_batches_is_the_epoch():
    train, val = _single(160, 0), _single(48, 1)
    runs = []
    for meta_every in (None, 5, 50):
        torch.manual_seed(0)
        model = _single_model(train)
        twins = TwinMetaOptimizer(
            IDMOLoss(model), WeightedMeanWorst(0.5), lr=3e-3, batch_size=32, meta_every=meta_every
        )
        runs.append([twins.train_epoch(train, val) for _ in range(2)])
    assert runs[0] == runs[1] == runs[2]


def test_meta_rounds_every_n_batches_step_the_policy_each_round():
    train, val = _single(160, 0), _single(48, 1)
    twins = TwinMetaOptimizer(
        IDMOLoss(_single_model(train)), WeightedMeanWorst(0.5), batch_size=32, meta_every=2
    )
    stats = twins.train_epoch(train, val)  # 5 batches: rounds of 2, 2 and 1
    assert stats["meta_rounds"] == 3.0 and stats["policy_updated"] == 1.0
    steps = {s["step"] for s in twins.meta_optimizer.state.values()}
    assert steps == {3}
    for leaf in twins.twins.parameters():  # every round ends with the twins equal
        torch.testing.assert_close(leaf[0], leaf[1], rtol=0, atol=0)


@pytest.mark.parametrize("vectorize", ["auto", "vmap"])
def test_per_agent_decisions_equal_per_agent_replays(vectorize):
    """Each agent keeps the twin that is best *for it*, with its own optimiser state."""
    train, val = _multi(160, 0), _multi(48, 1)
    meta = WeightedMeanWorst(0.5)
    model = _group_model(train)
    names = per_agent_names(model)
    assert names == ["alpha_adversary_0", "alpha_adversary_1"]
    reference = [copy.deepcopy(model), copy.deepcopy(model)]
    twins = TwinMetaOptimizer(
        IDMOLoss(model),
        meta,
        lr=3e-3,
        batch_size=32,
        meta_lr=0.0,
        per_agent=True,
        vectorize=vectorize,
    )
    assert twins.policy.names == names
    refs = [PerAgentRefTAdam(m, lr=3e-3) for m in reference]
    losses = [IDMOLoss(m) for m in reference]
    for _ in range(3):
        mean = twins.policy.mean().detach()
        state = twins.generator.get_state()
        stats = twins.train_epoch(train, val)
        samples, perm = _draws(twins.policy, state, 1, 160)
        for i, alpha in enumerate((mean, samples[0])):
            _sequential_epoch(
                reference[i], losses[i], {"alpha": alpha}, refs[i], train[perm].split(32)
            )
        scores = torch.stack([meta.column_values(m, val) for m in reference])  # [2, agents]
        winners = (scores[1] <= scores[0]).long().tolist()
        assert stats["winner_sample"] == pytest.approx(sum(winners) / 2)
        for agent, winner in enumerate(winners):
            for p, q in zip(model.parameters(), reference[winner].parameters()):
                torch.testing.assert_close(p[agent], q[agent], rtol=1e-5, atol=1e-6)
            loser = 1 - winner  # the loser agent restarts from the winner, optimiser included
            with torch.no_grad():
                for p, q in zip(reference[loser].parameters(), reference[winner].parameters()):
                    p[agent].copy_(q[agent])
            for (_, a, shadow_l), (_, _, shadow_w) in zip(refs[loser].pairs, refs[winner].pairs):
                if a == agent:
                    shadow_l.data.copy_(shadow_w.data)
                    for key, value in refs[winner].opt.state[shadow_w].items():
                        target = refs[loser].opt.state[shadow_l]
                        target[key] = value.clone() if torch.is_tensor(value) else value


def test_per_agent_t_adam_equals_independent_agents():
    """An agent-batched model's t-Adam treats every agent as its own model (tmomentum)."""
    train = _multi(128, 0)
    model = _group_model(train)
    reference = copy.deepcopy(model)
    trainer = FixedAlphaTrainer(IDMOLoss(model, alpha=0.3), None, lr=1e-2, batch_size=32)
    state = trainer.generator.get_state()
    trainer.train_epoch(train)
    perm = torch.randperm(128, generator=torch.Generator().set_state(state))
    ref_opt = PerAgentRefTAdam(reference, lr=1e-2)
    _sequential_epoch(
        reference, IDMOLoss(reference), {"alpha": 0.3}, ref_opt, train[perm].split(32)
    )
    for p, q in zip(model.parameters(), reference.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("per_agent", [False, True])
def test_loss_alpha_is_the_logged_alpha_bar_after_every_epoch(per_agent):
    train, val = _multi(96, 0), _multi(32, 1)
    loss = SPMOLoss(_multi_model(train))
    twins = TwinMetaOptimizer(loss, WeightedMeanWorst(1.0), meta_lr=1e-3, per_agent=per_agent)
    for _ in range(3):
        stats = twins.train_epoch(train, val)
        if per_agent:
            names = per_agent_names(loss.world_model)
            expected = torch.tensor([stats[f"{n}_mean"] for n in names])
            assert stats["alpha_mean"] == pytest.approx(float(expected.mean()))
        else:
            expected = torch.tensor(stats["alpha_mean"])
        torch.testing.assert_close(
            loss.alpha, expected.to(loss.alpha.dtype).reshape(loss.alpha.shape)
        )
    # the loss computes with those per-agent alphas (what the kept model trained with)
    assert torch.isfinite(loss(train)["loss_nll"])


def test_invalid_round_options():
    train = _single(16)
    model = _single_model(train)
    meta = WeightedMeanWorst(0.5)
    with pytest.raises(ValueError, match="num_samples"):
        TwinMetaOptimizer(IDMOLoss(model), meta, num_samples=0)
    with pytest.raises(ValueError, match="meta_every"):
        TwinMetaOptimizer(IDMOLoss(model), meta, meta_every=0)
    with pytest.raises(ValueError, match="per_agent"):
        TwinMetaOptimizer(IDMOLoss(model), meta, per_agent="yes")
    with pytest.raises(ValueError, match="per-agent values"):
        TwinMetaOptimizer(IDMOLoss(model), lambda m, d: 0.0, per_agent=True)
    group = _group_model(_multi(16))
    with pytest.raises(ValueError, match="one policy name per agent"):
        TwinMetaOptimizer(IDMOLoss(group), meta, per_agent=True, policy=BetaMetaPolicy())


def test_per_agent_agent_without_a_valid_validation_sample_keeps_its_base_twin():
    train, val = _multi(96, 0), _multi(32, 1)
    val["adversary", "mask"][:, 1] = False  # agent 1 has nothing to be scored on
    model = _group_model(train)
    # Enough training for agent 0's twins to score differently: at lr 1e-4 the two damped
    # t-Adam steps of a 96-sample epoch leave them within 1e-7 of each other, their
    # meta-objectives round to the same float32 (Delta L = 0, a tie that carries no policy
    # term), and whether they did depended on the torch build.
    twins = TwinMetaOptimizer(
        IDMOLoss(model), WeightedMeanWorst(0.5), per_agent=True, lr=1e-2, batch_size=16
    )
    stats = twins.train_epoch(train, val)
    assert stats["policy_updated"] == 1.0  # agent 0 still informs the policy
    # agent 0's comparison (Delta L != 0) set its Delta L scale, agent 1 had none
    assert twins.policy.delta_scale[0] > 0 and twins.policy.delta_scale[1] == 0
    # agent 1 gave no REINFORCE term: its own network got no gradient, agent 0's did
    assert twins.policy.independent
    for p in twins.policy.net[1].parameters():
        torch.testing.assert_close(p.grad, torch.zeros_like(p.grad))
    assert any(bool(p.grad.abs().sum() > 0) for p in twins.policy.net[0].parameters())
    # and its twins were not swapped: the kept model's agent 1 is the base twin's
    assert stats["winner_sample"] in (0.0, 0.5)


def test_the_winner_of_each_decision_hand_computed():
    train = _single(32)
    model = _single_model(train)
    twins = TwinMetaOptimizer(IDMOLoss(model), WeightedMeanWorst(0.5), num_samples=2)
    inf = math.inf
    everyone = torch.ones(3, 2, dtype=torch.bool)
    meta = torch.tensor([[1.0, 1.0], [1.0, 2.0], [0.5, 3.0]], dtype=torch.float64)
    # column 0: sample 2 is best; column 1: the base beats both samples
    assert twins._winners(meta, everyone, everyone.any(0)).tolist() == [2, 0]
    # a tie goes to the sample (the reference rule), the first of equal samples
    tie = torch.tensor([[1.0], [1.0], [1.0]], dtype=torch.float64)
    ok = torch.ones(3, 1, dtype=torch.bool)
    assert twins._winners(tie, ok, ok.any(0)).tolist() == [1]
    # a non-finite sample cannot win; nothing scored keeps the base
    ok = torch.tensor([[True], [False], [True]])
    assert twins._winners(torch.tensor([[1.0], [0.0], [2.0]]), ok, ok.any(0)).tolist() == [0]
    nothing = torch.zeros(3, 1, dtype=torch.bool)
    assert twins._winners(torch.full((3, 1), inf), nothing, nothing.any(0)).tolist() == [0]
