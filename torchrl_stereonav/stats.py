"""Figures over seeds, as the field reports them: the mean with a 95% interval, and the
interquartile mean (IQM) with its bootstrap interval.

Seeds are the unit of evidence. Every learning figure is reported over runs as

* the mean with a two-sided 95% interval: Student's ``mean +- t * s / sqrt(n)`` for
  unbounded figures (steps, ratios), and for figures confined to a range (rates, SPL,
  :data:`BOUNDS`) the percentile bootstrap of the mean, which lies inside the range by
  construction (a normal interval of 8 runs at 99.9% caught runs past 100%);
* the IQM, the mean of the middle 50% of runs, with its percentile-bootstrap 95%
  interval: what rliable (Agarwal et al. 2021, "Deep RL at the Edge of the Statistical
  Precipice") reports over seeds, robust to an outlying run. With one task the
  stratified bootstrap is the bootstrap over runs.

Student's quantiles come from scipy (``scipy.special.stdtrit``), the bootstrap's from
numpy. Bootstraps draw from a fixed seed, so the same runs give the same intervals.
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import numpy as np

__all__ = ["BOUNDS", "difference_ci", "figure_ci", "headline", "interval", "iqm_ci", "mean_ci", "performance_profile", "summarize", "summary_line",
           "t_quantile_975"]

BOUNDS: dict[str, tuple[float, float]] = {
    "eval_success_rate": (0.0, 1.0),
    "success_rate": (0.0, 1.0),
    "random_success_rate": (0.0, 1.0),
    "spl": (0.0, 1.0),
    "train_success_rate_last_50": (0.0, 1.0),
    "caught": (0.0, 1.0),
    "positive_pairs": (0.0, 1.0),
    "committed_cells": (0.0, 1.0),
    "visited_pairs": (0.0, 1.0),
    "visited_cells": (0.0, 1.0),
}
"""The range of the bounded figures (by name): their intervals are bootstrap intervals."""

RESAMPLES = 10_000
"""Bootstrap resamples per interval."""


def t_quantile_975(df: int) -> float:
    """The 97.5% quantile of Student's t with ``df`` degrees of freedom (``scipy.special.stdtrit``).

    Examples:
        >>> round(t_quantile_975(7), 3), round(t_quantile_975(31), 3), round(t_quantile_975(63), 3)
        (2.365, 2.04, 1.998)
    """
    if isinstance(df, bool) or not isinstance(df, int) or df < 1:
        raise ValueError(f"df must be an int >= 1, got {df!r}")
    from scipy.special import stdtrit  # scipy.special: 0.4 s to import, against 1.5 s for scipy.stats

    return float(stdtrit(df, 0.975))


def _values(values: Iterable[float], name: str) -> np.ndarray:
    array = np.asarray([float(v) for v in values], dtype=np.float64)
    if array.size == 0:
        raise ValueError(f"{name} needs at least one value")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} needs finite values, got {array[~np.isfinite(array)][:3].tolist()}")
    return array


def _bootstrap(array: np.ndarray, statistic) -> tuple[float, float]:
    """The 95% percentile-bootstrap interval of ``statistic`` (over the last axis) of the
    values: :data:`RESAMPLES` resamples with replacement from a fixed seed, and the 2.5%
    and 97.5% quantiles of their statistics (``numpy.quantile``)."""
    if np.all(array == array[0]):  # every resample is the same: the interval is the value
        value = float(statistic(array))
        return value, value
    resamples = array[np.random.default_rng(0).integers(0, array.size, size=(RESAMPLES, array.size))]
    low, high = np.quantile(statistic(resamples), [0.025, 0.975])
    return float(low), float(high)


def mean_ci(values: Iterable[float], *, bounds: tuple[float, float] | None = None) -> dict:
    """``{"mean", "ci95_low", "ci95_high", "n"}`` of the values (the interval is None for n = 1).

    Without ``bounds``: Student's t interval. With ``bounds=(low, high)``, the range the
    figure lives in: the percentile bootstrap of the mean, inside the range (values
    outside it raise ``ValueError``).

    Examples:
        >>> mean_ci([1.0, 2.0, 3.0])["mean"], round(mean_ci([1.0, 2.0, 3.0])["ci95_high"], 3)
        (2.0, 4.484)
        >>> rates = [1.0] * 7 + [0.99]
        >>> round(mean_ci(rates)["ci95_high"], 4), mean_ci(rates, bounds=(0, 1))["ci95_high"]
        (1.0017, 1.0)
    """
    array = _values(values, "mean_ci")
    n, mean = array.size, float(array.mean())
    if bounds is not None:
        low, high = bounds
        if array.min() < low or array.max() > high:
            raise ValueError(f"mean_ci: values must lie in bounds [{low}, {high}], got [{array.min()}, {array.max()}]")
    if n == 1:
        return {"mean": mean, "ci95_low": None, "ci95_high": None, "n": 1}
    if bounds is not None:
        ci_low, ci_high = _bootstrap(array, lambda x: x.mean(axis=-1))
        return {"mean": mean, "ci95_low": ci_low, "ci95_high": ci_high, "n": n}
    sd = float(array.std(ddof=1))
    half = t_quantile_975(n - 1) * sd / math.sqrt(n)
    return {"mean": mean, "ci95_low": mean - half, "ci95_high": mean + half, "n": n}


def difference_ci(values: Iterable[float], reference: Iterable[float], *,
                  bounds: tuple[float, float] | None = None) -> dict:  # fmt: skip
    """``{"difference", "ci95_low", "ci95_high"}``: the mean of ``values`` minus the mean of
    ``reference`` (two independent sets of runs) with its 95% interval.

    Without ``bounds``: Welch's t interval (Welch-Satterthwaite degrees of freedom,
    ``scipy.special.stdtrit``). With ``bounds``: the percentile bootstrap of the difference,
    each set resampled on its own (:data:`RESAMPLES`, fixed seed). Two sets of runs reach
    "the same figure" at the 95% level when the interval holds 0.

    Examples:
        >>> d = difference_ci([1.0, 2.0, 3.0], [2.0, 3.0, 4.0])
        >>> d["difference"], round(d["ci95_low"], 3), round(d["ci95_high"], 3)
        (-1.0, -3.267, 1.267)
    """
    a, b = _values(values, "difference_ci"), _values(reference, "difference_ci")
    if a.size < 2 or b.size < 2:
        raise ValueError(f"difference_ci needs at least 2 values in each set, got {a.size} and {b.size}")
    difference = float(a.mean() - b.mean())
    if bounds is not None:
        rng = np.random.default_rng(0)
        draws = (a[rng.integers(0, a.size, size=(RESAMPLES, a.size))].mean(axis=-1)
                 - b[rng.integers(0, b.size, size=(RESAMPLES, b.size))].mean(axis=-1))  # fmt: skip
        low, high = np.quantile(draws, [0.025, 0.975])
        return {"difference": difference, "ci95_low": float(low), "ci95_high": float(high)}
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    if va + vb == 0:
        return {"difference": difference, "ci95_low": difference, "ci95_high": difference}
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    from scipy.special import stdtrit

    half = float(stdtrit(df, 0.975)) * math.sqrt(va + vb)
    return {"difference": difference, "ci95_low": difference - half, "ci95_high": difference + half}


def figure_ci(name: str, values: Iterable[float | None]) -> dict:
    """:func:`mean_ci` of the figure ``name``, bounded where :data:`BOUNDS` names it, over
    the runs that have it (a test figure is None where it is undefined: the oracle's
    ratios where the oracle planned no start); ``n`` says how many; all None gives None.

    Examples:
        >>> figure_ci("spl", [None, None])
        {'mean': None, 'ci95_low': None, 'ci95_high': None, 'n': 0}
    """
    defined = [v for v in values if v is not None]
    if not defined:
        return {"mean": None, "ci95_low": None, "ci95_high": None, "n": 0}
    return mean_ci(defined, bounds=BOUNDS.get(name))


def _iqm(x: np.ndarray) -> np.ndarray:
    """The interquartile mean over the last axis: the mean after cutting ``int(n / 4)``
    values from each end (what ``scipy.stats.trim_mean(x, 0.25)`` gives)."""
    n = x.shape[-1]
    cut = int(0.25 * n)
    return np.sort(x, axis=-1)[..., cut : n - cut].mean(axis=-1)


def iqm_ci(values: Iterable[float]) -> dict:
    """``{"iqm", "iqm_ci95_low", "iqm_ci95_high"}``: the interquartile mean (the 25% trimmed
    mean) and its 95% percentile-bootstrap interval over runs (None for n = 1).

    Examples:
        >>> iqm_ci([0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 100.0])["iqm"]
        1.0
    """
    array = _values(values, "iqm_ci")
    iqm = float(_iqm(array))
    if array.size == 1:
        return {"iqm": iqm, "iqm_ci95_low": None, "iqm_ci95_high": None}
    low, high = _bootstrap(array, _iqm)
    return {"iqm": iqm, "iqm_ci95_low": low, "iqm_ci95_high": high}


def summarize(runs: Sequence[dict], keys: Sequence[str]) -> dict:
    """``{key: figure_ci and iqm_ci over runs}`` for each key (runs where the value is None
    are left out)."""
    summary = {}
    for key in keys:
        values = [r[key] for r in runs if r[key] is not None]
        if values:
            summary[key] = {**figure_ci(key, values), **iqm_ci(values)}
    return summary


def interval(figure: dict | float | None, spec: str) -> str:
    """``mean [low, high]`` of a :func:`mean_ci` figure formatted with ``spec`` (the mean
    alone where the interval is None); a plain number formatted alone; None as ``n/a``.

    Examples:
        >>> interval(mean_ci([1.0, 2.0, 3.0]), ".2f"), interval(mean_ci([3.0]), ".2f"), interval(7, "d")
        ('2.00 [-0.48, 4.48]', '3.00', '7')
    """
    if figure is None:
        return "n/a"
    if not isinstance(figure, dict):
        return format(figure, spec)
    if figure.get("ci95_low") is None:
        return format(figure["mean"], spec)
    return f"{figure['mean']:{spec}} [{figure['ci95_low']:{spec}}, {figure['ci95_high']:{spec}}]"


def summary_line(figures: dict[str, tuple[dict | float | None, str]], *, seeds: int, seconds: float | None = None) -> str:
    """The one line every recipe ends with: ``summary: name mean [low, high], ..., N seeds, X.X s``.

    ``figures`` maps each name to ``(figure, spec)``, written by :func:`interval`.

    Examples:
        >>> caught = mean_ci([1.0, 0.9, 0.8], bounds=(0, 1))  # a bootstrap interval inside [0, 1]
        >>> summary_line({"caught": (caught, ".0%"), "worst seed": (0.8, ".0%")}, seeds=3, seconds=1.25)
        'summary: caught 90% [80%, 100%], worst seed 80%, 3 seeds, 1.2 s'
    """
    parts = [f"{name} {interval(figure, spec)}" for name, (figure, spec) in figures.items()]
    parts.append(f"{seeds} seed{'s' if seeds != 1 else ''}")
    if seconds is not None:
        parts.append(f"{seconds:.1f} s")
    return "summary: " + ", ".join(parts)


def headline(summary: dict, runs: Sequence[dict], *, success: str = "eval_success_rate") -> dict:
    """The figures a learning recipe's :func:`summary_line` leads with: the caught share
    (``summary[success]``) and the worst seed's, steps over the oracle's and SPL.

    Examples:
        >>> runs = [{"eval_success_rate": r, "steps_ratio_to_oracle": 1.5, "spl": 0.8} for r in (1.0, 0.9, 0.8)]
        >>> summary_line(headline(summarize(runs, ("eval_success_rate", "steps_ratio_to_oracle", "spl")), runs), seeds=3)
        'summary: caught 90.0% [80.0%, 100.0%], worst seed 80.0%, steps/oracle 1.50 [1.50, 1.50], SPL 0.80 [0.80, 0.80], 3 seeds'
    """
    return {"caught": (summary.get(success), ".1%"), "worst seed": (min(r[success] for r in runs), ".1%"),
            "steps/oracle": (summary.get("steps_ratio_to_oracle"), ".2f"), "SPL": (summary.get("spl"), ".2f")}


def performance_profile(scores: Sequence[float], thresholds: Sequence[float]) -> list[float]:
    """The fraction of runs whose score is above each threshold (rliable's performance
    profile, the empirical tail distribution of the runs' scores).

    Examples:
        >>> performance_profile([0.2, 0.5, 0.9, 1.0], [0.0, 0.5, 0.95])
        [1.0, 0.5, 0.25]
    """
    array = _values(scores, "performance_profile")
    return [float((array > t).mean()) for t in thresholds]
