"""Tests of tuner.eval.cost: expected seconds per die against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from tuner.eval.cost import (
    COST_COLUMNS,
    DEFAULT_FAILURE_COST_S,
    cost_table,
    expected_cost,
    fallback_cost_s,
    mean_interval,
    meets_min_success,
    min_success_constraint,
    run_costs_s,
)
from tuner.eval.profiles import success_interval, summary_table
from tuner.eval.regimes import SECONDS_PER_AU


def frame(times_s, success, error=None, algorithm="fix_grad", regime="HS-H") -> pd.DataFrame:
    n = len(times_s)
    return pd.DataFrame({
        "algorithm": algorithm, "regime": regime,
        "scenario_id": [f"s{i}" for i in range(n)], "seed": 0, "steps": 10,
        "time_s": times_s, "time_au": np.asarray(times_s, float) / SECONDS_PER_AU,
        "accuracy": 0.97, "success": success,
        "error": error if error is not None else [""] * n,
    })


@pytest.mark.parametrize("failed", [0, 2])
def test_one_failure_at_60_s_costs_its_share(failed: int) -> None:
    """Times 1, 2, 3 s, one failure at 60 s: (1 + 2 + 3) / 3 + 60 / 3 = 22 s, whichever failed."""
    success = [True, True, True]
    success[failed] = False
    cost = expected_cost(frame([1.0, 2.0, 3.0], success))
    assert DEFAULT_FAILURE_COST_S == 60.0
    assert cost["expected_s_per_die"] == pytest.approx(22.0)
    assert cost["mean_time_s"] == pytest.approx(2.0)
    assert cost["failure_rate"] == pytest.approx(1 / 3) and cost["n_failures"] == 1
    assert cost["expected_au_per_die"] == pytest.approx(22.0 / 0.5431)
    assert list(run_costs_s(frame([1.0, 2.0, 3.0], success))) == [
        t + 60.0 * (i == failed) for i, t in enumerate([1.0, 2.0, 3.0])
    ]


def test_failure_cost_is_a_parameter() -> None:
    cost = expected_cost(frame([1.0, 2.0, 3.0, 4.0], [True, False, False, True]), 11.6)
    assert cost["expected_s_per_die"] == pytest.approx(10 / 4 + 2 * 11.6 / 4)
    assert expected_cost(frame([1.0, 3.0], [False, False]), 0.0)["expected_s_per_die"] == 2.0
    with pytest.raises(ValueError, match="failure_cost_s"):
        expected_cost(frame([1.0], [True]), -1.0)


def test_errored_runs_are_failures_costing_their_partial_time() -> None:
    """success=True with an error is a failure (profiles.solved); a NaN time costs 0 s."""
    runs = frame([2.0, 4.0, float("nan")], [True, True, True], ["", "stage fault: x", "boom"])
    cost = expected_cost(runs)
    assert cost["n_failures"] == 2
    assert cost["expected_s_per_die"] == pytest.approx((2.0 + 4.0 + 0.0 + 2 * 60.0) / 3)
    summary = summary_table(runs)
    assert cost["failure_rate"] == pytest.approx(1.0 - summary["success_pct"][0] / 100.0)


def test_success_read_back_from_csv_as_text_counts() -> None:
    runs = frame([1.0, 1.0], ["True", "False"], [float("nan"), float("nan")])
    assert expected_cost(runs)["expected_s_per_die"] == pytest.approx(1.0 + 30.0)


def test_interval_of_a_known_case() -> None:
    """100 dies of 1 s, 10 failed: cost 1 + 60 f, mean 7 s, SE 60 sqrt(0.09 / 100) = 1.8 s.

    Every die is its own window (no scan column), so the bootstrap resamples dies
    and the success interval is exact on all 100 runs.
    """
    success = np.arange(100) % 10 != 0
    cost = expected_cost(frame(np.ones(100), success), seed=3)
    assert cost["expected_s_per_die"] == pytest.approx(7.0)
    low, high = cost["expected_s_low"], cost["expected_s_high"]
    assert low == pytest.approx(7.0 - 1.96 * 1.8, abs=0.6)
    assert high == pytest.approx(7.0 + 1.96 * 1.8, abs=0.6)
    s_low, s_high = stats.binomtest(90, 100).proportion_ci(0.95, method="exact")
    assert (cost["success_low"], cost["success_high"]) == pytest.approx((s_low, s_high))
    assert cost["expected_au_low"] == pytest.approx(low / SECONDS_PER_AU)


def test_interval_is_seeded_and_degenerate_when_all_equal() -> None:
    values = np.array([1.0, 2.0, 7.0, 3.0, 61.0])
    assert mean_interval(values, seed=5) == mean_interval(values, seed=5)
    assert mean_interval(np.full(4, 2.5)) == (2.5, 2.5)
    with pytest.raises(ValueError):
        mean_interval(np.zeros(0))
    with pytest.raises(ValueError):
        mean_interval(values, confidence=1.0)


def test_cost_table_groups_by_algorithm_and_regime_in_paper_order() -> None:
    runs = pd.concat([
        frame([1.0, 1.0], [True, False], algorithm="fix_grad", regime="HS-NH"),
        frame([2.0, 2.0], [True, True], algorithm="fix_grad", regime="HS-H"),
        frame([0.5, 0.5], [False, False], algorithm="cross", regime="HS-H"),
    ])
    table = cost_table(runs)
    assert list(table.columns) == COST_COLUMNS
    assert list(zip(table["algorithm"], table["regime"])) == [
        ("cross", "HS-H"), ("fix_grad", "HS-H"), ("fix_grad", "HS-NH")]
    assert list(table["expected_s_per_die"]) == pytest.approx([60.5, 2.0, 31.0])


def test_fallback_cost_is_the_fallbacks_mean_time() -> None:
    runs = pd.concat([frame([10.0, 12.0], [True, True], algorithm="ref_coarse_fine"),
                      frame([1.0], [False])])
    assert fallback_cost_s(runs, "HS-H") == pytest.approx(11.0)
    cost = expected_cost(runs[runs["algorithm"] == "fix_grad"], fallback_cost_s(runs, "HS-H"))
    assert cost["expected_s_per_die"] == pytest.approx(12.0)
    with pytest.raises(ValueError, match="LS-H"):
        fallback_cost_s(runs, "LS-H")


def test_min_success_uses_the_lower_bound() -> None:
    perfect = frame(np.ones(40), [True] * 40)  # 40/40: exact lower bound 0.025 ** (1 / 40)
    assert min_success_constraint(perfect, 0.9) == pytest.approx(0.9 - 0.025 ** (1 / 40))
    assert meets_min_success(perfect, 0.9)
    assert not meets_min_success(perfect, 0.95) and not meets_min_success(perfect, 1.0)
    success = np.arange(40) % 5 != 0  # 80 %
    runs = frame(np.ones(40), success)
    low, _ = success_interval(success)
    assert low < 0.8
    assert min_success_constraint(runs, 0.8) == pytest.approx(0.8 - low)
    assert not meets_min_success(runs, 0.8) and meets_min_success(runs, low)
    with pytest.raises(ValueError, match="min_success"):
        min_success_constraint(runs, 95.0)
    assert math.isfinite(min_success_constraint(runs, 0.0))
