"""World-model losses: Mean, Worst, IDMO, SPMO and CVaR NLL objectives (torchrl LossModules)."""

from torchrl_bv.objectives import functional
from torchrl_bv.objectives.common import OUTPUT_KEYS, REDUCTIONS, Coefficient, NLLLossBase
from torchrl_bv.objectives.cvar_losses import CVaRIDMOLoss, CVaRNLLLoss, CVaRSPMOLoss
from torchrl_bv.objectives.nll_losses import (
    IDMOLoss,
    MeanNLLLoss,
    SPMOLoss,
    WorstNLLLoss,
)

__all__ = [
    "OUTPUT_KEYS",
    "REDUCTIONS",
    "CVaRIDMOLoss",
    "CVaRNLLLoss",
    "CVaRSPMOLoss",
    "Coefficient",
    "IDMOLoss",
    "MeanNLLLoss",
    "NLLLossBase",
    "SPMOLoss",
    "WorstNLLLoss",
    "functional",
]
