"""Optimisers: t-Adam with support for stacked independent learners."""

from torchrl_bv.optim.tadam import TAdam

__all__ = ["TAdam"]
