"""One loss family: tails, per-sample decompositions (``reduction``), coefficients, bases."""

from __future__ import annotations

import pytest
import torch
from test_losses import NLL, FixedNLL, empty_td, group_td, single_td
from torchrl.objectives import LossModule

from torchrl_bv.meta import FixedAlphaTrainer, TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import (
    CVAR,
    WORST,
    CVaRIDMOLoss,
    CVaRNLLLoss,
    CVaRSPMOLoss,
    IDMOLoss,
    IDMOLossBase,
    MeanNLLLoss,
    NLLLossBase,
    SPMOLoss,
    SPMOLossBase,
    TailLossBase,
    TailStatistic,
    WorstNLLLoss,
    check_trainable,
)
from torchrl_bv.objectives import functional as F

LOSSES = [
    (MeanNLLLoss, {}),
    (WorstNLLLoss, {}),
    (IDMOLoss, {"alpha": 0.4}),
    (SPMOLoss, {"alpha": 0.4, "beta": 0.1}),  # worst branch on the data below
    (SPMOLoss, {"alpha": 0.05, "beta": 0.1}),  # mean branch
    (CVaRNLLLoss, {"q": 0.3}),
    (CVaRIDMOLoss, {"alpha": 0.4, "q": 0.3}),
    (CVaRSPMOLoss, {"alpha": 0.4, "beta": 0.1, "q": 0.3}),
]
IDS = [f"{cls.__name__}-{kw}" for cls, kw in LOSSES]


# --------------------------------------------------------- hand computations
# l = [0, 1, 3, 6] (N = 4): L_mean = 2.5, L_worst = 6 at sample 3.
@pytest.mark.parametrize(
    ("cls", "kwargs", "per_sample"),
    [
        (MeanNLLLoss, {}, [0.0, 1.0, 3.0, 6.0]),
        (WorstNLLLoss, {}, [0.0, 0.0, 0.0, 4 * 6.0]),  # N l_i on the arg-max
        (IDMOLoss, {"alpha": 0.5}, [0.0, 1.0, 3.0, 6.0 + 4 * 0.5 * 6.0]),
        # worst branch (2.5 < 0.5 * 6): N a l_max, plus b (l_i + N a l_max)
        (SPMOLoss, {"alpha": 0.5, "beta": 0.1}, [0.0, 0.1, 0.3, 12.0 + 0.1 * (6.0 + 12.0)]),
        # mean branch (2.5 >= 0.3 * 6): l_i, plus b (l_i + N a l_max)
        (SPMOLoss, {"alpha": 0.3, "beta": 0.1}, [0.0, 1.1, 3.3, 6.0 + 0.1 * (6.0 + 7.2)]),
        # q N = 1.5: weights [0, 0, 1/3, 2/3] on the sorted tail
        (CVaRNLLLoss, {"q": 0.375}, [0.0, 0.0, 4 * 3.0 / 3, 4 * 6.0 * 2 / 3]),
    ],
)
def test_per_sample_losses_equal_hand_computation(cls, kwargs, per_sample):
    td = empty_td(4)
    loss = cls(FixedNLL(NLL), reduction="none", **kwargs)(td)["loss_nll"]
    torch.testing.assert_close(loss, torch.tensor(per_sample))
    mean = cls(FixedNLL(NLL), **kwargs)(td)["loss_nll"]
    torch.testing.assert_close(loss.mean(), mean)  # e.g. Worst: 24 / 4 = 6
    total = cls(FixedNLL(NLL), reduction="sum", **kwargs)(td)["loss_nll"]
    torch.testing.assert_close(total, torch.tensor(sum(per_sample)))


def test_tied_maxima_share_the_worst_term():
    model = FixedNLL([[1.0], [5.0], [5.0], [2.0]])  # l = [0, 4, 4, 1]
    loss = WorstNLLLoss(model, reduction="none")(empty_td(4))["loss_nll"]
    torch.testing.assert_close(loss, torch.tensor([0.0, 8.0, 8.0, 0.0]))
    # ... as the gradient of the maximum (amax) shares it.
    WorstNLLLoss(model)(empty_td(4))["loss_nll"].backward()
    torch.testing.assert_close(model.nll.grad, torch.tensor([[0.0], [0.5], [0.5], [0.0]]))


def test_the_brief_table_no_longer_holds():
    # Before, every loss's "none" was the shifted NLL, the same tensor for Mean, Worst
    # and IDMO, whose mean is the Mean loss only.
    torch.manual_seed(0)
    model = GaussianWorldModel(3, 2, hidden_sizes=(16,))
    td = single_td(n=32)
    nones = {}
    for cls, kwargs in LOSSES[:4]:
        none = cls(model, reduction="none", **kwargs)(td)["loss_nll"]
        torch.testing.assert_close(none.mean(), cls(model, **kwargs)(td)["loss_nll"])
        nones[cls.__name__] = none.detach()
    assert not torch.allclose(nones["MeanNLLLoss"], nones["WorstNLLLoss"])
    assert not torch.allclose(nones["MeanNLLLoss"], nones["IDMOLoss"])


# --------------------------------------------- decompositions: slow references
def random_masked(seed=0, n=9, m=3):
    g = torch.Generator().manual_seed(seed)
    nll = torch.rand(n, m, generator=g) * 4
    mask = torch.rand(n, m, generator=g) > 0.3
    mask[0] = True
    mask[-1] = False  # a position valid in no column
    return nll, mask


@pytest.mark.parametrize(
    ("stat", "weights"),
    [
        (F.column_mean, F.column_mean_weights),
        (F.column_worst, F.column_worst_weights),
        (
            lambda x, m: F.column_cvar(x, m, q=torch.tensor([0.2, 0.55, 0.9])),
            lambda x, m: F.column_cvar_weights(x, m, q=torch.tensor([0.2, 0.55, 0.9])),
        ),
    ],
    ids=["mean", "worst", "cvar"],
)
@pytest.mark.parametrize("tied", [False, True])
def test_sample_weights_are_the_gradient_and_decompose_the_statistic(stat, weights, tied):
    nll, mask = random_masked()
    if tied:
        nll = nll.round()  # integers in [0, 4]: many ties
    leaf = nll.clone().requires_grad_()
    (grad,) = torch.autograd.grad(stat(leaf, mask).sum(), leaf)
    w = weights(nll, mask)
    torch.testing.assert_close(w, grad)
    torch.testing.assert_close((w * nll).sum(0), stat(nll, mask))
    assert (w[~mask] == 0).all()
    # A column without valid samples has no weight (t = 1 would pick a masked one).
    none = torch.zeros_like(mask)
    assert (weights(nll, none) == 0).all()


@pytest.mark.parametrize(("cls", "kwargs"), LOSSES, ids=IDS)
def test_decomposition_with_masks_and_agents_matches_the_loss_and_its_gradient(cls, kwargs):
    nll, mask = random_masked(seed=1)
    td = empty_td(9)
    td["mask"] = mask
    model = FixedNLL(nll)
    mean = cls(model, **kwargs)(td)["loss_nll"]
    mean.backward()
    grad = model.nll.grad.clone()
    model.nll.grad = None
    none = cls(model, reduction="none", **kwargs)(td)["loss_nll"]
    valid = mask.any(-1)
    assert none.shape == (9,) and (none[~valid] == 0).all()
    torch.testing.assert_close(none[valid].mean(), mean)
    torch.testing.assert_close(cls(model, reduction="sum", **kwargs)(td)["loss_nll"], none.sum())
    # The per-sample terms carry the "mean" loss's gradient (their weights are detached).
    (none.sum() / valid.sum()).backward()
    torch.testing.assert_close(model.nll.grad, grad)


@pytest.mark.parametrize(("cls", "kwargs"), LOSSES, ids=IDS)
def test_decomposition_of_a_group_with_per_agent_masks_and_coefficients(cls, kwargs):
    torch.manual_seed(0)
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    td = group_td(n=12)
    agents = torch.ones(12, 3, dtype=torch.bool)
    agents[8:, 1] = False
    td["adversary", "mask"] = agents
    td["collector", "mask"] = torch.arange(12) < 10
    per_agent = {k: torch.tensor([v, v / 2, v / 4]) for k, v in kwargs.items()}
    mean = cls(model, **per_agent)(td)["loss_nll"]
    none = cls(model, reduction="none", **per_agent)(td)["loss_nll"]
    torch.testing.assert_close(none[:10].mean(), mean)
    assert (none[10:] == 0).all()
    torch.testing.assert_close(cls(model, reduction="sum", **per_agent)(td)["loss_nll"], none.sum())


def test_a_loss_without_sample_weights_refuses_none_and_sum_in_one_line():
    class SoftMax(NLLLossBase, LossModule):  # log-sum-exp: no per-sample decomposition
        def _scalarize(self, loss, mask):
            return torch.logsumexp(loss, 0)

    SoftMax(FixedNLL(NLL))  # "mean" is fine
    for reduction in ("none", "sum"):
        with pytest.raises(ValueError, match=r"reduction='(none|sum)'.*SoftMax") as err:
            SoftMax(FixedNLL(NLL), reduction=reduction)
        assert "\n" not in str(err.value)


def test_default_reduction_values_and_gradients_are_the_objective():
    # The forward's "mean" loss is objective(): the same value and gradient, bitwise.
    torch.manual_seed(0)
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    td = group_td(n=16)
    for cls, kwargs in LOSSES:
        loss = cls(model, **kwargs)
        model.zero_grad()
        value = loss(td)["loss_nll"]
        value.backward()
        grads = [p.grad.clone() for p in model.parameters()]
        model.zero_grad()
        direct = loss.objective(-model.agent_log_prob(td), loss.valid_mask(td))
        direct.backward()
        assert torch.equal(value, direct), cls
        assert all(torch.equal(a, p.grad) for a, p in zip(grads, model.parameters())), cls


# ------------------------------------------------------------------ the family
def test_worst_and_cvar_losses_are_the_same_forms_up_to_the_tail():
    pairs = [(WorstNLLLoss, CVaRNLLLoss), (IDMOLoss, CVaRIDMOLoss), (SPMOLoss, CVaRSPMOLoss)]
    for (worst, cvar), form in zip(pairs, (TailLossBase, IDMOLossBase, SPMOLossBase)):
        assert worst.__bases__ == cvar.__bases__ == (form, LossModule)
        assert worst.tail is WORST and cvar.tail is CVAR
        assert list(cvar.coefficients) == [*worst.coefficients, "q"]
    # CVaR at q <= 1 / N is the maximum, in every form and every per-sample term.
    model, td = FixedNLL([[1.0, 3.0], [2.0, 0.0], [4.0, 2.0], [7.0, 1.0]]), empty_td(4)
    for worst, cvar in pairs:
        for reduction in ("mean", "none"):
            torch.testing.assert_close(
                cvar(model, q=0.25, reduction=reduction)(td)["loss_nll"],
                worst(model, reduction=reduction)(td)["loss_nll"],
            )


def test_a_new_tail_statistic_gives_every_form():
    class TopTwo(TailStatistic):
        def value(self, loss, mask):
            return F.column_cvar(loss, mask, q=2 / F.column_count(loss, mask))

        def weights(self, loss, mask):
            return F.column_cvar_weights(loss, mask, q=2 / F.column_count(loss, mask))

    class TopTwoIDMO(IDMOLossBase, LossModule):
        tail = TopTwo()

    class TopTwoSPMO(SPMOLossBase, LossModule):
        tail = TopTwo()

    model, td = FixedNLL(NLL), empty_td(4)  # top two of l: (6 + 3) / 2
    out = TopTwoIDMO(model, alpha=0.5)(td)
    torch.testing.assert_close(out["loss_nll"], torch.tensor(2.5 + 0.5 * 4.5))
    spmo = TopTwoSPMO(model, alpha=0.5, beta=0.1)
    torch.testing.assert_close(spmo(td)["loss_nll"], torch.tensor(2.5 + 0.1 * (2.5 + 2.25)))
    assert float(spmo.mean_branch(model.nll.detach())) == 1.0  # 2.5 >= 2.25
    none = TopTwoIDMO(model, alpha=0.5, reduction="none")(td)["loss_nll"]
    torch.testing.assert_close(none, torch.tensor([0.0, 1.0, 3.0 + 3.0, 6.0 + 6.0]))
    with pytest.raises(TypeError, match="unexpected keyword argument 'q'"):
        TopTwoIDMO(model, q=0.5)


def test_a_tail_without_weights_refuses_none():
    class NoWeights(TailStatistic):
        def value(self, loss, mask):
            return F.column_worst(loss, mask)

    class Loss(TailLossBase, LossModule):
        tail = NoWeights()

    torch.testing.assert_close(Loss(FixedNLL(NLL))(empty_td(4))["loss_nll"], torch.tensor(6.0))
    with pytest.raises(ValueError, match="reduction='none'"):
        Loss(FixedNLL(NLL), reduction="none")


def test_constructors_keep_their_arguments():
    model = FixedNLL(NLL)
    with pytest.raises(TypeError, match="unexpected keyword argument 'q'"):
        IDMOLoss(model, q=0.1)
    with pytest.raises(TypeError, match="unexpected keyword argument 'allow_alpha_above_one'"):
        CVaRNLLLoss(model, allow_alpha_above_one=True)
    with pytest.raises(TypeError, match="positional"):
        IDMOLoss(model, 0.3)
    loss = CVaRSPMOLoss(model, alpha=2.0, beta=0.2, q=0.5, allow_alpha_above_one=True)
    assert loss.allow_alpha_above_one and float(loss.alpha) == 2.0 and float(loss.q) == 0.5


def test_only_the_losses_with_a_switch_report_its_branch():
    model, td = FixedNLL(NLL), empty_td(4)
    for cls, kwargs in LOSSES:
        loss = cls(model, **kwargs)
        switched = issubclass(cls, SPMOLossBase)
        assert ("spmo_mean_branch" in loss.out_keys) == switched
        assert ("spmo_mean_branch" in loss(td)) == switched
        assert (loss.mean_branch(model.nll.detach()) is None) == (not switched)
    assert "nll_cvar" in CVaRIDMOLoss(model).out_keys and "nll_cvar" not in IDMOLoss(model).out_keys


# ------------------------------------------------------------ coefficients
def test_constructor_takes_one_coefficient_per_column():
    torch.manual_seed(0)
    model = GaussianWorldModel(5, 4, group="adversary", n_agents=3, discrete_actions=True)
    td = group_td()
    alphas = torch.tensor([0.2, 0.5, 0.7])
    loss = IDMOLoss(model, alpha=alphas)
    assert loss.alpha.shape == (3,) and loss.state_dict()["alpha"].shape == (3,)
    assert loss.alpha.data_ptr() != alphas.data_ptr()  # a copy, as assignment makes
    set_later = IDMOLoss(model)
    set_later.alpha = alphas
    torch.testing.assert_close(loss(td)["loss_nll"], set_later(td)["loss_nll"])
    nll = -model.agent_log_prob(td).detach()
    shifted = nll - nll.amin(0)
    expected = (shifted.mean(0) + alphas * shifted.amax(0)).sum()
    torch.testing.assert_close(loss(td)["loss_nll"].detach(), expected)
    q = CVaRSPMOLoss(model, alpha=alphas, q=torch.tensor([0.1, 0.5, 1.0]))
    assert q.q.shape == (3,)
    for bad, match in (
        (torch.tensor([0.2, 0.5]), r"one value per model column \(3\)"),
        (torch.tensor([0.2, 0.5, 1.5]), r"in \[0, 1\]"),
    ):
        with pytest.raises(ValueError, match=f"alpha.*{match}") as err:
            IDMOLoss(model, alpha=bad)
        assert "\n" not in str(err.value)


@pytest.mark.parametrize(("cls", "kwargs"), LOSSES, ids=IDS)
def test_coefficients_follow_torchrl_schedulable_buffers(cls, kwargs):
    # torchrl 0.15: a loss lists in ``_schedulable_buffers`` the coefficient buffers a
    # scheduler may assign with a float (in place); the metaclass merges them over the
    # bases into ``_all_schedulable_buffers``, which LossModule.__setattr__ reads.
    loss = cls(FixedNLL(NLL), **kwargs)
    assert cls._schedulable_buffers == frozenset(cls.coefficients)
    assert type(loss)._all_schedulable_buffers == frozenset(cls.coefficients)
    for name in type(loss)._all_schedulable_buffers:  # what a torchrl scheduler does
        assert name in loss._buffers
        buffer = loss._buffers[name]
        setattr(loss, name, 0.25)
        assert loss._buffers[name] is buffer and float(buffer) == 0.25
    if "alpha" in kwargs:
        assert "alpha" in type(loss)._all_schedulable_buffers


def test_a_wrong_base_order_fails_in_one_line_naming_the_fix():
    with pytest.raises(TypeError, match=r"list NLLLossBase before LossModule") as err:

        class Wrong(LossModule, NLLLossBase):
            pass

    assert "class Wrong(NLLLossBase, LossModule)" in str(err.value)
    assert "\n" not in str(err.value)
    with pytest.raises(TypeError, match="before LossModule"):

        class WrongForm(LossModule, IDMOLossBase):
            tail = WORST


# ---------------------------------------------------------------- trainers
@pytest.mark.parametrize("reduction", ["sum", "none"])
def test_trainers_refuse_a_reduction_they_would_not_train(reduction):
    model = GaussianWorldModel(3, 1, hidden_sizes=(4,))
    for make in (
        lambda loss: FixedAlphaTrainer(loss),
        lambda loss: TwinMetaOptimizer(loss, WeightedMeanWorst(0.5)),
    ):
        with pytest.raises(ValueError, match=r"^reduction: .*IDMOLoss\.objective\(\)") as err:
            make(IDMOLoss(model, reduction=reduction))
        assert "\n" not in str(err.value)
    for reduction in (None, "mean"):
        check_trainable(IDMOLoss(model, reduction=reduction))
        FixedAlphaTrainer(IDMOLoss(model, reduction=reduction))


def test_the_extending_docs_example_decomposes_per_sample():
    from test_extending_docs import _data, _example_namespace

    top_k = _example_namespace()["TopKNLLLoss"]
    torch.manual_seed(0)
    model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
    td = _data(16)
    none = top_k(model, k=4.0, reduction="none")(td)["loss_nll"]
    torch.testing.assert_close(none.mean(), top_k(model, k=4.0)(td)["loss_nll"])
    assert int((none != 0).sum()) == 4  # the four worst samples, 16 / 4 l_i each
