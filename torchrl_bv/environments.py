"""The registry of supported environments: every list and dispatch derives from it.

One :class:`Environment` per environment names its collection function and its operators;
the command line's choices (``torchrl-bv collect ENV``), the configuration checks
(``env=...``) and the collection of a recipe's dataset all read :data:`ENVIRONMENTS`, and
``torchrl_bv.data.schema.ENV_SCHEMAS`` holds the same names (a test checks it). This module
imports nothing heavy, so the command line can use it before loading torch.

Every collection function takes the same keywords (``size``, ``seed``, ``operator``,
``operator_config``, ``env_kwargs``, ``num_envs``, ``overwrite``, ``progress``) and refuses,
with one line, those its environment has no use for. ``docs/extending.md`` lists what a
new environment needs.

Examples:
    >>> ENV_NAMES
    ('lunar_lander', 'predator_prey')
    >>> get_environment("predator_prey").operators
    ('scripted',)
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["ENVIRONMENTS", "ENV_NAMES", "Environment", "get_environment"]


@dataclass(frozen=True)
class Environment:
    """One supported environment.

    Attributes:
        name: short name used by recipes and the command line.
        collector: ``"module:function"`` of its collection function.
        operators: who can produce its actions (the first is the default).
    """

    name: str
    collector: str
    operators: tuple[str, ...] = ("scripted",)

    def collect(self, out_dir: str | Path, **kwargs: Any) -> Path:
        """Collects a dataset into ``out_dir`` (keywords of the module docstring)."""
        module, function = self.collector.split(":")
        return getattr(importlib.import_module(module), function)(out_dir, **kwargs)


ENVIRONMENTS: dict[str, Environment] = {
    env.name: env
    for env in (
        Environment(
            "lunar_lander",
            "torchrl_bv.data.collect:collect_lunar_lander",
            operators=("scripted", "keyboard"),
        ),
        Environment("predator_prey", "torchrl_bv.data.collect:collect_predator_prey"),
    )
}
ENV_NAMES: tuple[str, ...] = tuple(ENVIRONMENTS)


def get_environment(name: str) -> Environment:
    """The registered environment ``name``.

    Raises:
        KeyError: with a message listing the registered names.
    """
    try:
        return ENVIRONMENTS[name]
    except KeyError:
        raise KeyError(
            f"unknown environment {name!r}; expected one of {', '.join(ENV_NAMES)}"
        ) from None
