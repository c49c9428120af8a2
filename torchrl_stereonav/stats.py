"""Figures over seeds: the mean with a 95% confidence interval.

Seeds are the unit of evidence: every learning figure is reported over runs as
the mean and the two-sided 95% Student-t interval ``mean +- t * s / sqrt(n)``.
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

__all__ = ["mean_ci", "summarize", "t_quantile_975"]

# Exact 97.5% quantiles of Student's t for 1..9 degrees of freedom; beyond, the
# Cornish-Fisher expansion (Abramowitz & Stegun 26.7.5) is within 1e-4.
_T975 = (12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622)
_Z975 = 1.959963984540054


def t_quantile_975(df: int) -> float:
    """The 97.5% quantile of Student's t with ``df`` degrees of freedom.

    Examples:
        >>> round(t_quantile_975(7), 3), round(t_quantile_975(31), 3), round(t_quantile_975(63), 3)
        (2.365, 2.04, 1.998)
    """
    if isinstance(df, bool) or not isinstance(df, int) or df < 1:
        raise ValueError(f"df must be an int >= 1, got {df!r}")
    if df <= len(_T975):
        return _T975[df - 1]
    z = _Z975
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160
    return z + g1 / df + g2 / df**2 + g3 / df**3 + g4 / df**4


def mean_ci(values: Iterable[float]) -> dict:
    """``{"mean", "ci95_low", "ci95_high", "n"}`` of the values (the interval is None for n = 1).

    Examples:
        >>> mean_ci([1.0, 2.0, 3.0])["mean"], round(mean_ci([1.0, 2.0, 3.0])["ci95_high"], 3)
        (2.0, 4.484)
    """
    values = [float(v) for v in values]
    if not values:
        raise ValueError("mean_ci needs at least one value")
    n = len(values)
    mean = sum(values) / n
    if n == 1:
        return {"mean": mean, "ci95_low": None, "ci95_high": None, "n": 1}
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    half = t_quantile_975(n - 1) * sd / math.sqrt(n)
    return {"mean": mean, "ci95_low": mean - half, "ci95_high": mean + half, "n": n}


def summarize(runs: Sequence[dict], keys: Sequence[str]) -> dict:
    """``{key: mean_ci over runs}`` for each key (runs where the value is None are left out)."""
    return {key: mean_ci(r[key] for r in runs if r[key] is not None) for key in keys
            if any(r[key] is not None for r in runs)}  # fmt: skip
