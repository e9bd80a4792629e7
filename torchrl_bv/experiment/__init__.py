"""Glue between the Hydra recipes and the library: schema, run directories, train/collect tasks.

The tasks are what ``torchrl-bv train`` / ``collect`` run; they build every component from
the configuration with :func:`hydra.utils.instantiate` and use only the public API of
:mod:`torchrl_bv.data`, :mod:`torchrl_bv.modules`, :mod:`torchrl_bv.objectives`,
:mod:`torchrl_bv.meta` and :mod:`torchrl_bv.trainers`.
"""

from torchrl_bv.experiment.errors import ConfigError, ExperimentError, RunDirectoryError
from torchrl_bv.experiment.rundir import RunDirectory, run_name

__all__ = ["ConfigError", "ExperimentError", "RunDirectory", "RunDirectoryError", "run_name"]
