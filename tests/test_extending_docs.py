"""docs/extending.md's examples: the loss works as written (twins included), and the
environment entry it tells to copy is the registry's."""

import re
from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_bv.meta import BetaMetaPolicy, TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import WorstNLLLoss

DOC = Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def _example_namespace(section="## A new loss"):
    text = DOC.read_text().split(section, 1)[1].split("\n## ", 1)[0]
    (block,) = re.findall(r"```python\n(.*?)```", text, re.S)
    namespace: dict = {}
    exec(compile(block, f"docs/extending.md[{section}]", "exec"), namespace)
    return namespace


def _data(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 3, generator=g), torch.randn(n, 1, generator=g)
    nxt = {"observation": obs + 0.1 * torch.randn(n, 3, generator=g)}
    return TensorDict(observation=obs, action=act, next=nxt, batch_size=[n])


def test_the_example_loss_is_a_top_k_mean_and_meta_optimisable():
    top_k = _example_namespace()["TopKNLLLoss"]
    torch.manual_seed(0)
    model = GaussianWorldModel(3, 1, hidden_sizes=(8,)).fit_normalizer(_data(64))
    td = _data(16, 1)
    torch.testing.assert_close(
        top_k(model, k=1.0)(td)["loss_nll"], WorstNLLLoss(model)(td)["loss_nll"]
    )
    nll = -model.agent_log_prob(td).squeeze(-1).detach()
    expected = (nll - nll.min()).topk(4).values.mean()
    torch.testing.assert_close(top_k(model, k=4.0)(td)["loss_nll"].detach(), expected)
    twins = TwinMetaOptimizer(
        top_k(model),
        WeightedMeanWorst(0.5),
        policy=BetaMetaPolicy({"k": (1.0, 8.0)}),
        lr=1e-3,
        batch_size=32,
    )
    stats = twins.train_epoch(_data(64), _data(32, 2))
    assert 1.0 < stats["k_sample"] < 8.0


def test_the_environment_entry_to_copy_is_the_registrys():
    from torchrl_bv.environments import ENVIRONMENTS

    entry = _example_namespace("## A new environment")["LUNAR_LANDER"]
    assert entry == ENVIRONMENTS["lunar_lander"]
