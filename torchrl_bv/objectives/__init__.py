"""World-model losses: Mean, Worst, IDMO and SPMO NLL objectives (torchrl LossModules)."""

from torchrl_bv.objectives import functional
from torchrl_bv.objectives.nll_losses import (
    OUTPUT_KEYS,
    IDMOLoss,
    MeanNLLLoss,
    SPMOLoss,
    WorstNLLLoss,
)

__all__ = ["OUTPUT_KEYS", "IDMOLoss", "MeanNLLLoss", "SPMOLoss", "WorstNLLLoss", "functional"]
