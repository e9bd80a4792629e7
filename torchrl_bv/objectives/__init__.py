"""World-model losses: Mean, Worst, IDMO, SPMO and CVaR NLL objectives (torchrl LossModules).

One family (:mod:`~torchrl_bv.objectives.family`): each loss is a form (tail, IDMO, SPMO)
of a tail statistic (:data:`~torchrl_bv.objectives.nll_losses.WORST`,
:data:`~torchrl_bv.objectives.cvar_losses.CVAR`).
"""

from torchrl_bv.objectives import functional
from torchrl_bv.objectives.common import (
    OUTPUT_KEYS,
    REDUCTIONS,
    Coefficient,
    NLLLossBase,
    check_trainable,
)
from torchrl_bv.objectives.cvar_losses import CVAR, CVaRIDMOLoss, CVaRNLLLoss, CVaRSPMOLoss
from torchrl_bv.objectives.family import (
    IDMOLossBase,
    NLLLossFamily,
    SPMOLossBase,
    TailLossBase,
    TailStatistic,
)
from torchrl_bv.objectives.nll_losses import (
    WORST,
    IDMOLoss,
    MeanNLLLoss,
    SPMOLoss,
    WorstNLLLoss,
)

__all__ = [
    "CVAR",
    "OUTPUT_KEYS",
    "REDUCTIONS",
    "WORST",
    "CVaRIDMOLoss",
    "CVaRNLLLoss",
    "CVaRSPMOLoss",
    "Coefficient",
    "IDMOLoss",
    "IDMOLossBase",
    "MeanNLLLoss",
    "NLLLossBase",
    "NLLLossFamily",
    "SPMOLoss",
    "SPMOLossBase",
    "TailLossBase",
    "TailStatistic",
    "WorstNLLLoss",
    "check_trainable",
    "functional",
]
