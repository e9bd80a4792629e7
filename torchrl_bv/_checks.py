"""Type and range checks of user-given numbers, shared by the whole package (torch-free).

``bool`` is a subclass of ``int`` in Python, so ``isinstance(True, int)`` holds; every
check of a count, a size or a seed must refuse ``True``/``False`` explicitly. These helpers
say it once. The messages have the form ``"<name>: expected <what>, got <value>"`` (no final
full stop), the form of the package's one-line errors, so a caller can raise them as they
are or prefix the name with the key of the recipe node.

Examples:
    >>> is_int(3), is_int(True), is_int(3.0)
    (True, False, False)
    >>> is_real(0.5), is_real(2), is_real(False), is_real("1")
    (True, True, False, False)
    >>> check_int("epochs", 3, low=1)
    3
    >>> check_int("epochs", 0, low=1)
    Traceback (most recent call last):
    ...
    ValueError: epochs: expected an integer >= 1, got 0
    >>> check_real("w", 1.5, low=0.0, high=1.0)
    Traceback (most recent call last):
    ...
    ValueError: w: expected a number in [0, 1], got 1.5
"""

from __future__ import annotations

import math
from typing import Any

__all__ = [
    "SEED_MAX",
    "check_int",
    "check_real",
    "expected_int",
    "expected_real",
    "is_int",
    "is_real",
]

# torch.manual_seed takes [-2**63, 2**64); gymnasium refuses negative seeds.
SEED_MAX = 2**64 - 1


def is_int(x: Any) -> bool:
    """Whether ``x`` is an ``int`` and not a ``bool``.

    Examples:
        >>> [is_int(v) for v in (0, -2, True, 1.0, "3", None)]
        [True, True, False, False, False, False]
    """
    return isinstance(x, int) and not isinstance(x, bool)


def is_real(x: Any) -> bool:
    """Whether ``x`` is an ``int`` or a ``float`` and not a ``bool`` (NaN and inf included).

    Examples:
        >>> [is_real(v) for v in (0, 2.5, float("inf"), True, "0.5", None)]
        [True, True, True, False, False, False]
    """
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _bound(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def expected_int(low: int | None = None, high: int | None = None) -> str:
    """What :func:`check_int` expects, in words.

    Examples:
        >>> expected_int(1), expected_int(0, 9), expected_int()
        ('an integer >= 1', 'an integer in [0, 9]', 'an integer')
    """
    if low is not None and high is not None:
        return f"an integer in [{low}, {high}]"
    if low is not None:
        return f"an integer >= {low}"
    if high is not None:
        return f"an integer <= {high}"
    return "an integer"


def expected_real(
    low: float | None = None, high: float | None = None, *, finite: bool = False
) -> str:
    """What :func:`check_real` expects, in words.

    Examples:
        >>> expected_real(0.0, 1.0), expected_real(0.0, finite=True)
        ('a number in [0, 1]', 'a finite number >= 0')
    """
    noun = "a finite number" if finite else "a number"
    if low is not None and high is not None:
        return f"{noun} in [{_bound(low)}, {_bound(high)}]"
    if low is not None:
        return f"{noun} >= {_bound(low)}"
    if high is not None:
        return f"{noun} <= {_bound(high)}"
    return noun


def check_int(name: str, value: Any, *, low: int | None = None, high: int | None = None) -> int:
    """``value`` if it is an integer in ``[low, high]`` (either end optional).

    Raises:
        ValueError: ``"<name>: expected an integer >= <low>, got <value>"`` (or the interval).

    Examples:
        >>> check_int("seed", 7, low=0)
        7
        >>> check_int("seed", True, low=0)
        Traceback (most recent call last):
        ...
        ValueError: seed: expected an integer >= 0, got True
    """
    if (
        not is_int(value)
        or (low is not None and value < low)
        or (high is not None and value > high)
    ):
        raise ValueError(f"{name}: expected {expected_int(low, high)}, got {value!r}")
    return value


def check_real(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    finite: bool = False,
) -> float:
    """``float(value)`` if it is a number in ``[low, high]`` (and finite, if asked).

    NaN is refused whenever a bound is given (it compares False with everything).

    Raises:
        ValueError: ``"<name>: expected a number in [<low>, <high>], got <value>"``.

    Examples:
        >>> check_real("entropy_coef", 0, low=0.0, finite=True)
        0.0
        >>> check_real("entropy_coef", float("inf"), low=0.0, finite=True)
        Traceback (most recent call last):
        ...
        ValueError: entropy_coef: expected a finite number >= 0, got inf
    """
    if (
        not is_real(value)
        or (finite and not math.isfinite(value))
        or (low is not None and not value >= low)
        or (high is not None and not value <= high)
    ):
        raise ValueError(
            f"{name}: expected {expected_real(low, high, finite=finite)}, got {value!r}"
        )
    return float(value)
