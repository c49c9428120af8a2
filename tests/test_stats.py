"""Figures over seeds: Student-t and bootstrap intervals, the IQM, performance profiles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torchrl_stereonav.stats import BOUNDS, figure_ci, iqm_ci, mean_ci, performance_profile, summarize, t_quantile_975


def test_t_quantiles_are_the_tables():
    assert t_quantile_975(1) == pytest.approx(12.7062, abs=1e-4)
    assert t_quantile_975(9) == pytest.approx(2.2622, abs=1e-4)
    assert t_quantile_975(100_000) == pytest.approx(1.95996, abs=1e-4)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="df must be an int >= 1"):
            t_quantile_975(bad)


def test_the_unbounded_interval_is_students():
    out = mean_ci([1.0, 2.0, 3.0])
    assert out["mean"] == 2.0 and out["n"] == 3
    assert out["ci95_low"] == pytest.approx(2.0 - 4.302653 / math.sqrt(3), abs=1e-6)
    assert out["ci95_high"] == pytest.approx(2.0 + 4.302653 / math.sqrt(3), abs=1e-6)
    assert mean_ci([5.0]) == {"mean": 5.0, "ci95_low": None, "ci95_high": None, "n": 1}


def test_a_bounded_figure_keeps_its_interval_in_range():
    rates = [1.0] * 30 + [0.97, 0.99]
    t = mean_ci(rates)
    assert t["ci95_high"] > 1.0  # Student's runs past 100%
    boot = mean_ci(rates, bounds=(0.0, 1.0))
    assert boot["mean"] == t["mean"] and 0.0 <= boot["ci95_low"] < boot["mean"] < boot["ci95_high"] <= 1.0
    assert boot == mean_ci(rates, bounds=(0.0, 1.0))  # a fixed bootstrap seed: the same interval
    assert mean_ci([1.0] * 8, bounds=(0.0, 1.0))["ci95_low"] == 1.0 == mean_ci([1.0] * 8, bounds=(0, 1))["ci95_high"]
    assert figure_ci("eval_success_rate", rates) == boot and BOUNDS["spl"] == (0.0, 1.0)
    assert figure_ci("eval_mean_steps", rates) == t
    with pytest.raises(ValueError, match=r"values must lie in bounds \[0.0, 1.0\], got \[0.5, 1.5\]"):
        mean_ci([0.5, 1.5], bounds=(0.0, 1.0))


def test_the_bootstrap_agrees_with_student_on_many_normal_runs():
    values = np.random.default_rng(3).normal(10.0, 2.0, size=200)
    t, boot = mean_ci(values), mean_ci(values, bounds=(-100.0, 100.0))
    width_t, width_boot = t["ci95_high"] - t["ci95_low"], boot["ci95_high"] - boot["ci95_low"]
    assert width_boot == pytest.approx(width_t, rel=0.1)
    assert boot["ci95_low"] == pytest.approx(t["ci95_low"], abs=0.1 * width_t)


def test_the_iqm_is_the_mean_of_the_middle_half_and_ignores_an_outlier():
    assert iqm_ci(range(1, 9))["iqm"] == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    out = iqm_ci([0.0] + [1.0] * 6 + [100.0])
    assert out["iqm"] == 1.0 and out["iqm_ci95_low"] <= 1.0 <= out["iqm_ci95_high"]
    assert iqm_ci([2.0]) == {"iqm": 2.0, "iqm_ci95_low": None, "iqm_ci95_high": None}


def test_summaries_carry_both_and_bad_values_are_named():
    runs = [{"eval_success_rate": r, "eval_mean_steps": s} for r, s in ((1.0, 10), (0.9, 12), (1.0, 11), (0.8, None))]
    summary = summarize(runs, ("eval_success_rate", "eval_mean_steps"))
    assert summary["eval_success_rate"]["ci95_high"] <= 1.0 and summary["eval_success_rate"]["n"] == 4
    assert summary["eval_mean_steps"]["n"] == 3 and summary["eval_mean_steps"]["iqm"] == pytest.approx(11.0)
    with pytest.raises(ValueError, match="mean_ci needs at least one value"):
        mean_ci([])
    with pytest.raises(ValueError, match=r"iqm_ci needs finite values, got \[nan\]"):
        iqm_ci([1.0, float("nan")])


def test_performance_profiles_count_the_runs_above_each_threshold():
    assert performance_profile([0.2, 0.5, 0.9, 1.0], [0.0, 0.5, 0.95, 1.0]) == [1.0, 0.5, 0.25, 0.0]


def test_the_iqm_and_the_quantile_are_scipys():
    from scipy import stats

    values = np.random.default_rng(5).random(37)
    assert iqm_ci(values)["iqm"] == pytest.approx(float(stats.trim_mean(values, 0.25)), abs=1e-12)
    assert t_quantile_975(12) == pytest.approx(float(stats.t.ppf(0.975, 12)), abs=1e-12)


def test_difference_ci_welch_and_bounded_bootstrap():
    from torchrl_stereonav.stats import difference_ci

    # Welch: unequal variances and sizes (hand-computed: se^2 = 1/3 + 4.5/2, df = 1.236...)
    d = difference_ci([1.0, 2.0, 3.0], [0.0, 3.0])
    se = math.sqrt(1 / 3 + 4.5 / 2)
    df = (1 / 3 + 2.25) ** 2 / ((1 / 3) ** 2 / 2 + 2.25**2 / 1)
    from scipy.special import stdtrit

    assert d["difference"] == 0.5
    assert d["ci95_high"] - 0.5 == pytest.approx(float(stdtrit(df, 0.975)) * se)
    # Bounded figures: the bootstrap of the difference stays within [low - high, high - low]
    # and tells a real difference from none.
    same = difference_ci([1.0, 0.9, 1.0, 0.95], [0.95, 1.0, 1.0, 0.9], bounds=(0.0, 1.0))
    assert same["difference"] == pytest.approx(0.0, abs=1e-12) and same["ci95_low"] < 0.0 < same["ci95_high"]
    apart = difference_ci([1.0, 0.99, 1.0, 0.98], [0.5, 0.6, 0.55, 0.52], bounds=(0.0, 1.0))
    assert 0.0 < apart["ci95_low"] <= apart["difference"] <= apart["ci95_high"] <= 1.0
    with pytest.raises(ValueError, match="at least 2 values in each set, got 1 and 2"):
        difference_ci([1.0], [1.0, 2.0])
