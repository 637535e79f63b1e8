"""Tests of tuner.eval.intervals: exact rates at 0 % and 100 %, cluster-resampled means."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from tuner.eval.intervals import (
    clusters_of,
    describe,
    effective_sample_size,
    exact_interval,
    mean_interval,
    success_interval,
)


def _scans(n_scans: int = 8, windows: int = 9) -> np.ndarray:
    return np.repeat([f"scan{i}" for i in range(n_scans)], windows)


def test_72_of_72_lower_bound_is_the_exact_formula_below_100_percent() -> None:
    """Clopper-Pearson at k = n: low solves p ** n = alpha / 2, so low = 0.025 ** (1 / 72)."""
    low, high = success_interval(np.ones(72, bool), clusters=_scans())
    assert low == pytest.approx(0.025 ** (1 / 72), rel=1e-12)
    assert low == pytest.approx(0.9500, abs=5e-4) and low < 1.0 and high == 1.0
    exact = stats.binomtest(72, 72).proportion_ci(0.95, method="exact")
    assert low == pytest.approx(exact.low, rel=1e-12)


def test_0_of_72_upper_bound_is_above_zero() -> None:
    low, high = success_interval(np.zeros(72, bool))
    assert low == 0.0 and high == pytest.approx(1 - 0.025 ** (1 / 72), rel=1e-12)


def test_exact_interval_matches_scipy_at_whole_counts() -> None:
    for k, n in ((0, 5), (3, 7), (40, 40), (57, 72)):
        exact = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
        assert exact_interval(k, n) == pytest.approx((exact.low, exact.high), rel=1e-12)
    with pytest.raises(ValueError, match="successes"):
        exact_interval(5, 4)


def test_independent_windows_keep_n_and_correlated_scans_shrink_it_to_the_scan_count() -> None:
    scans = _scans()
    spread = np.tile(np.arange(9) < 6, 8)  # two thirds in every scan: no scan effect
    assert effective_sample_size(spread, scans) == 72
    by_scan = np.repeat(np.arange(8) < 6, 9)  # a scan succeeds or fails as a whole
    assert effective_sample_size(by_scan, scans) == 8
    assert effective_sample_size(by_scan) == 72  # without clusters: runs independent
    wide = success_interval(by_scan, clusters=scans)
    narrow = success_interval(by_scan)
    assert wide[0] < narrow[0] and wide[1] > narrow[1]
    assert wide == pytest.approx(exact_interval(6, 8))


def test_cluster_bootstrap_is_wider_than_the_per_run_one_on_correlated_windows() -> None:
    """Windows of one scan share its level: resampling runs pretends 72 draws, scans 8."""
    rng = np.random.default_rng(7)
    scan_level = np.repeat(rng.normal(10.0, 3.0, 8), 9)
    times = scan_level + rng.normal(0.0, 0.3, 72)
    scans = _scans()
    run_low, run_high = mean_interval(times, seed=0)
    scan_low, scan_high = mean_interval(times, seed=0, clusters=scans)
    assert scan_low < times.mean() < scan_high
    assert (scan_high - scan_low) > 2.0 * (run_high - run_low)
    assert mean_interval(times, seed=0, clusters=scans) == (scan_low, scan_high)  # seeded


def test_one_cluster_per_run_is_scipys_bootstrap_of_the_mean() -> None:
    values = np.random.default_rng(3).exponential(2.0, 30)
    ours = mean_interval(values, seed=0)
    scipy = stats.bootstrap((values,), np.mean, method="percentile",
                            rng=np.random.default_rng(0)).confidence_interval
    width = scipy.high - scipy.low
    assert ours == pytest.approx((scipy.low, scipy.high), abs=0.05 * width)


def test_degenerate_means_and_bad_input() -> None:
    assert mean_interval(np.full(5, 2.5), clusters=list("aabbc")) == (2.5, 2.5)
    assert mean_interval(np.array([1.0, 3.0]), clusters=["a", "a"]) == (2.0, 2.0)
    with pytest.raises(ValueError, match="one per run"):
        mean_interval(np.array([1.0, 3.0]), clusters=["a"])
    with pytest.raises(ValueError, match="empty"):
        success_interval(np.array([], bool))
    with pytest.raises(ValueError, match="confidence"):
        mean_interval(np.array([1.0, 2.0]), confidence=1.0)


def test_clusters_fall_back_from_scan_to_window_to_run() -> None:
    frame = pd.DataFrame({"dataset": ["a", "a", "b"], "scenario_id": ["a/0", "a/1", "b/0"]})
    assert list(clusters_of(frame)) == ["a", "a", "b"] and describe(frame) == "2 scans"
    one_scan = frame.assign(dataset="a")
    assert list(clusters_of(one_scan)) == ["a/0", "a/1", "b/0"]
    assert describe(one_scan) == "3 windows"
    assert list(clusters_of(frame[[]])) == ["0", "1", "2"] and describe(frame[[]]) == "3 runs"
