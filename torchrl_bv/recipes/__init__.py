"""Hydra recipes of ``torchrl-bv``, shipped inside the package (``pkg://torchrl_bv.recipes``).

Being package data, they are found from any working directory and in non-editable installs.
The directory layout is the Hydra config tree: ``train.yaml`` and ``collect.yaml`` are the
primary configs; ``recipe/``, ``env/``, ``method/``, ``meta_objective/``, ``profile/`` and
``study/`` are config groups.

Examples:
    >>> from torchrl_bv.recipes import RECIPES_DIR
    >>> sorted(p.stem for p in (RECIPES_DIR / "recipe" / "lunar_lander").glob("*.yaml"))
    ['cvar', 'cvar_idmo_mo', 'cvar_mo', 'idmo', 'idmo_mo', 'mean', 'spmo', 'spmo_mo', 'worst']
"""

from pathlib import Path

__all__ = ["RECIPES_DIR", "SEARCH_PATH"]

RECIPES_DIR = Path(__file__).resolve().parent
SEARCH_PATH = "pkg://torchrl_bv.recipes"
