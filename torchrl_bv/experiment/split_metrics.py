"""Final evaluation of a trained world model on the test split (the ``results.json`` metrics).

``torchrl-bv train`` writes these metrics into ``results.json``; ``torchrl-bv evaluate``
(:mod:`torchrl_bv.experiment.evaluate`) computes them along executed trajectories.
(Formerly ``torchrl_bv.experiment.evaluate``, from where :func:`evaluate_test_split` is
still importable.)
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from torchrl_bv.data.windows import window_starts
from torchrl_bv.meta import OpenLoopNLL, WeightedMeanWorst

__all__ = ["evaluate_test_split"]

log = logging.getLogger(__name__)


def evaluate_test_split(
    world_model: nn.Module,
    test: TensorDictBase,
    *,
    horizons: Sequence[int] = (1, 10),
    num_sequences: int = 256,
    seed: int = 0,
    objectives: Mapping[str, Callable[[nn.Module, TensorDictBase], float]] | None = None,
) -> dict[str, float | None]:
    """Raw NLL statistics of ``world_model`` on ``test`` (no utopia shift), in nats.

    ``nll_mean`` / ``nll_worst`` are the mean and the largest per-sample NLL
    (:class:`~torchrl_bv.meta.WeightedMeanWorst` with ``w = 0`` and ``w = 1``; with several
    agents, per agent and then averaged). ``open_loop_nll_h{H}`` is the raw
    :class:`~torchrl_bv.meta.OpenLoopNLL` with horizon ``H``, the mean NLL of the prediction
    ``H`` steps ahead (``open_loop_nll_h1``: one step, ``open_loop_nll_h10``: ten steps, the
    first ``H - 1`` of them open loop), over ``num_sequences`` windows of ``H`` transitions
    (fewer if the split holds fewer; ``None`` if no test episode is long enough).

    ``objectives`` adds one entry per callable ``(world_model, data) -> float`` under its
    name, e.g. the run's meta-objective on the test split (``None`` where the split is too
    small for it, e.g. an open-loop horizon longer than every test episode).

    Examples:
        >>> import torch
        >>> from torchrl_bv.data.synthetic import example_transitions
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> _ = torch.manual_seed(0)
        >>> data = example_transitions(num_episodes=3, episode_length=6)
        >>> model = GaussianWorldModel(8, 2, hidden_sizes=(8,)).fit_normalizer(data)
        >>> res = evaluate_test_split(model, data, horizons=[1, 10], num_sequences=4)
        >>> sorted(res), res["open_loop_nll_h10"] is None
        (['nll_mean', 'nll_worst', 'open_loop_nll_h1', 'open_loop_nll_h10'], True)
        >>> res["nll_worst"] >= res["nll_mean"]
        True
    """
    was_training = world_model.training
    world_model.eval()
    try:
        with torch.no_grad():
            results: dict[str, float | None] = {
                "nll_mean": WeightedMeanWorst(0.0, shift="none")(world_model, test),
                "nll_worst": WeightedMeanWorst(1.0, shift="none")(world_model, test),
            }
            for h in horizons:
                available = int(window_starts(test, horizon=int(h)).numel())
                key = f"open_loop_nll_h{int(h)}"
                if available == 0:
                    log.warning("%s: no test episode holds %d transitions; left empty", key, h)
                    results[key] = None
                    continue
                k = min(int(num_sequences), available)
                objective = OpenLoopNLL(int(h), shift="none", num_sequences=k, seed=seed)
                results[key] = objective(world_model, test)
            for name, extra in (objectives or {}).items():
                try:
                    results[name] = float(extra(world_model, test))
                except ValueError as err:  # e.g. too few test windows for its horizon
                    log.warning("%s: not computed on the test split (%s)", name, err)
                    results[name] = None
    finally:
        world_model.train(was_training)
    return results
