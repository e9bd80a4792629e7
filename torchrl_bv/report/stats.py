"""Mean and 95% confidence interval over seeds (Student-t), without a SciPy dependency."""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["ci_interval", "mean_ci95", "t_quantile_975"]

# Two-sided 95% quantiles t_{0.975, df} for df = 1..30 (standard tables).
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def t_quantile_975(df: int) -> float:
    """Quantile 0.975 of Student's t with ``df`` degrees of freedom.

    Tabulated up to 30, then the Cornish-Fisher expansion around the normal quantile
    (error below 1e-3 for df > 30).

    Examples:
        >>> t_quantile_975(9)
        2.262
        >>> round(t_quantile_975(1000), 3)
        1.962
    """
    if df < 1:
        raise ValueError(f"df must be >= 1, got {df}.")
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def mean_ci95(values: Sequence[float]) -> tuple[float, float, int]:
    """Mean, half-width of its 95% confidence interval and the number of finite values.

    NaNs are dropped; with fewer than two values the half-width is NaN.

    Examples:
        >>> m, h, n = mean_ci95([1.0, 2.0, 3.0])
        >>> m, round(h, 4), n  # 4.303 * 1 / sqrt(3)
        (2.0, 2.4843, 3)
    """
    xs = [float(v) for v in values if not math.isnan(float(v))]
    n = len(xs)
    if n == 0:
        return math.nan, math.nan, 0
    mean = sum(xs) / n
    if n < 2:
        return mean, math.nan, n
    var = sum((x - mean) ** 2 for x in xs) / (n - 1)
    return mean, t_quantile_975(n - 1) * math.sqrt(var / n), n


def ci_interval(
    mean: float, half: float, bounds: tuple[float, float] | None = None
) -> tuple[float, float]:
    """The interval ``mean ± half``, clipped to ``bounds``, the valid range of the quantity.

    A Student-t interval over few seeds can run far outside the range of a bounded
    quantity (with n = 2 the quantile is 12.7): alpha-bar, a share or a rate is in [0, 1],
    so the part outside it is cut off. Without a half-width (one seed) it is
    ``(mean, mean)``.

    Examples:
        >>> ci_interval(0.25, 2.99, (0.0, 1.0))
        (0.0, 1.0)
        >>> ci_interval(0.5, 0.1)
        (0.4, 0.6)
        >>> ci_interval(2.0, float("nan"))
        (2.0, 2.0)
    """
    if math.isnan(half):
        return mean, mean
    lo, hi = mean - half, mean + half
    if bounds is not None:
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    return lo, hi
