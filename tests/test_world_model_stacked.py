"""``stacked(T)``: T learners of one model as one agent-batched model (the batched twins)."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_bv.meta import TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.modules import AgentMLP, GaussianWorldModel, MultiGroupWorldModel
from torchrl_bv.objectives import IDMOLoss


def _single(n: int, seed: int = 0, dim: int = 3) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, dim, generator=g), torch.randn(n, 1, generator=g)
    nxt = TensorDict(observation=0.9 * obs + 0.2 * act, batch_size=[n])
    return TensorDict(observation=obs, action=act, next=nxt, batch_size=[n])


def _group(n: int, agents: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, agents, 4, generator=g)
    return obs, torch.randint(5, (n, agents), generator=g), obs + 0.1


def _per_learner(model: GaussianWorldModel, stacked: GaussianWorldModel, inputs, learners: int):
    """log_prob of the stacked model on every learner's copy of ``inputs``: [T, *B, A]."""
    dim = inputs[0].ndim - (1 if model.n_agents is None else 2)
    lp = stacked.log_prob(*(model.repeat_for_learners(x, learners, dim) for x in inputs))
    return lp.view(*lp.shape[:-1], learners, model.num_columns).movedim(-2, 0)


@pytest.mark.parametrize("learners", [1, 2, 5])
@pytest.mark.parametrize("agents", [None, 1, 3])
def test_every_learner_of_the_stack_is_the_model_and_trains_on_its_own(learners, agents):
    torch.manual_seed(0)
    model = GaussianWorldModel(
        4, 5, group=None if agents is None else "g", n_agents=agents, discrete_actions=True,
        hidden_sizes=(8, 6),
    )  # fmt: skip
    inputs = _group(7, agents or 1)
    if agents is None:
        inputs = tuple(x.squeeze(1) for x in inputs)
    norm = model.input_normalizer
    norm.set_statistics(torch.full_like(norm.loc, 0.5), torch.full_like(norm.scale, 2.0))
    stacked = model.stacked(learners)
    assert stacked.n_agents == learners * (agents or 1)
    assert stacked.num_columns == learners * model.num_columns
    reference = model.log_prob(*inputs)
    for lp in _per_learner(model, stacked, inputs, learners):
        torch.testing.assert_close(lp, reference)
    # own parameters: changing the stack leaves the model alone, and learner 0's weights
    # move only learner 0's columns
    with torch.no_grad():
        stacked.net.weights[0][: agents or 1].add_(1.0)
    torch.testing.assert_close(model.log_prob(*inputs), reference)
    moved = _per_learner(model, stacked, inputs, learners)
    assert not torch.allclose(moved[0], reference)
    for lp in moved[1:]:
        torch.testing.assert_close(lp, reference)


def test_the_stack_keeps_every_option_keys_and_activations_by_construction():
    model = GaussianWorldModel(
        3, 2, group="adv", n_agents=2, predict_delta=False, min_log_std=-3.0, max_log_std=0.5,
        normalizer_eps=1e-3, hidden_sizes=(5,), activation_class=nn.ELU,
    )  # fmt: skip
    model.net.activations[0].alpha = 0.3  # state of an activation module, not an argument
    model.set_keys(observation=("adv", "obs"))
    model.option_added_later = "kept"  # e.g. a future constructor argument
    stacked = model.stacked(3)
    for name in ("predict_delta", "min_log_std", "max_log_std", "group", "discrete_actions",
                 "observation_dim", "action_dim", "option_added_later"):  # fmt: skip
        assert getattr(stacked, name) == getattr(model, name), name
    assert stacked.tensor_keys.observation == ("adv", "obs")
    assert stacked.tensor_keys is not model.tensor_keys
    assert stacked.input_normalizer.eps == 1e-3 and stacked.net.hidden_sizes == (5,)
    assert (
        isinstance(stacked.net.activations[0], nn.ELU) and stacked.net.activations[0].alpha == 0.3
    )
    obs, act = torch.randn(4, 2, 3), torch.randn(4, 2, 2)
    nxt = torch.randn(4, 2, 3)
    reference = model.log_prob(obs, act, nxt)
    for lp in _per_learner(model, stacked, (obs, act, nxt), 3):
        torch.testing.assert_close(lp, reference)


def test_agent_mlp_and_multi_group_stacks():
    torch.manual_seed(0)
    net = AgentMLP(3, 2, n_agents=2, hidden_sizes=(4,))
    stacked = net.stacked(3)
    x = torch.randn(6, 2, 3)
    torch.testing.assert_close(stacked(x.repeat(1, 3, 1)), net(x).repeat(1, 3, 1))
    multi = MultiGroupWorldModel(
        {
            "a": GaussianWorldModel(4, 5, group="a", n_agents=2, discrete_actions=True),
            "b": GaussianWorldModel(4, 5, group="b", n_agents=1, discrete_actions=True),
        }
    )
    twins = multi.stacked(2)
    assert type(twins) is MultiGroupWorldModel and twins.in_keys == multi.in_keys
    assert [m.n_agents for m in twins.submodels()] == [4, 2]
    with pytest.raises(ValueError, match="num_learners must be a positive int"):
        multi.stacked(0)


class Offset(GaussianWorldModel):
    """A subclass whose maths lives in log_prob: the batched twins run it as it is."""

    def log_prob(self, observation, action, next_observation):
        return super().log_prob(observation, action, next_observation) - 0.25


class WithTemperature(GaussianWorldModel):
    """A subclass with a parameter of its own, which stacked() cannot know how to stack."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.temperature = nn.Parameter(torch.ones(()))


@pytest.mark.parametrize("cls", [Offset, WithTemperature])
def test_subclasses_run_batched_when_they_can_and_through_vmap_otherwise(cls):
    train, val = _single(96), _single(32, seed=1)
    torch.manual_seed(0)
    model = cls(3, 1, hidden_sizes=(8,)).fit_normalizer(train)
    runs = {}
    for vectorize in ("auto", "vmap"):
        copy_ = copy.deepcopy(model)
        twins = TwinMetaOptimizer(
            IDMOLoss(copy_), WeightedMeanWorst(0.5), lr=1e-2, batch_size=32, vectorize=vectorize
        )
        runs[vectorize] = (twins, twins.train_epoch(train, val), copy_)
    auto, vmap = runs["auto"], runs["vmap"]
    if cls is Offset:  # before: a subclass (type(x) is ...) silently fell back to vmap
        assert auto[0].vectorize == "BatchedTwins" and isinstance(auto[0].twins.twin, Offset)
    else:
        assert auto[0].vectorize == "VmapTwins"
        with pytest.raises(NotImplementedError, match="WithTemperature.stacked .* 'temperature'"):
            model.stacked(2)
        with pytest.raises(ValueError, match="vectorize='batched': .*'temperature'"):
            TwinMetaOptimizer(IDMOLoss(model), WeightedMeanWorst(0.5), vectorize="batched")
    for key in ("meta_base", "meta_sample", "train_nll_mean"):
        assert auto[1][key] == pytest.approx(vmap[1][key], rel=1e-5)
    for p, q in zip(auto[2].parameters(), vmap[2].parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
