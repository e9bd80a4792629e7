"""torchrl_bv: stochastic world models with a meta-optimised bias-variance trade-off.

The sub-packages are imported lazily so that ``import torchrl_bv`` stays cheap::

    >>> import torchrl_bv
    >>> torchrl_bv.__version__
    '0.1.0'
"""

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

_SUBPACKAGES = (
    "data",
    "envs",
    "experiment",
    "meta",
    "modules",
    "objectives",
    "optim",
    "report",
    "trainers",
)

__all__ = ["__version__", *_SUBPACKAGES]


def __getattr__(name: str) -> Any:
    if name in _SUBPACKAGES:
        return import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
