"""Alias: :class:`FixedAlphaTrainer` lives in :mod:`torchrl_bv.trainers.fixed`."""

from torchrl_bv.trainers.fixed import FixedAlphaTrainer

__all__ = ["FixedAlphaTrainer"]
