"""Edges of tuner.eval.cost that mutation testing found unchecked (hand-derived values).

Every key of expected_cost in its unit (a.u. = s / SECONDS_PER_AU, high bound
included), the cost table in the paper's order whatever the input order, the
min-success rule on a single run, and the confidence bounds of the interval.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tuner.eval.cost import (
    COST_COLUMNS,
    cost_table,
    expected_cost,
    fallback_cost_s,
    mean_interval,
    meets_min_success,
    min_success_constraint,
)
from tuner.eval.regimes import SECONDS_PER_AU


def _runs(times_s, success, algorithm="cross", regime="HS-H") -> pd.DataFrame:
    return pd.DataFrame({"algorithm": algorithm, "regime": regime, "time_s": times_s,
                         "success": success, "error": [""] * len(times_s)})


def test_expected_cost_keys_and_units() -> None:
    runs = _runs([1.0, 2.0, 3.0, 4.0], [True, True, True, False])
    cost = expected_cost(runs, failure_cost_s=10.0, seed=0)
    assert list(cost) == ["n_runs", "n_failures", "failure_rate", "mean_time_s", "failure_cost_s",
                          "expected_s_per_die", "expected_s_low", "expected_s_high",
                          "expected_au_per_die", "expected_au_low", "expected_au_high",
                          "success_low", "success_high", "escape_cost_s", "n_detected",
                          "n_undetected", "n_lit", "n_dark", "n_ambiguous", "success_rate"]
    # costs: 1, 2, 3 and the failure's 4 + 10 = 14 s (a failed run costs its time and the fee)
    assert cost["n_runs"] == 4 and cost["n_failures"] == 1 and cost["failure_rate"] == 0.25
    assert cost["failure_cost_s"] == 10.0
    assert cost["mean_time_s"] == pytest.approx(2.5)
    for unit in ("per_die", "low", "high"):
        s = cost[f"expected_s_{unit}"]
        assert cost[f"expected_au_{unit}"] == pytest.approx(s / SECONDS_PER_AU)
    assert cost["expected_s_low"] <= cost["expected_s_per_die"] <= cost["expected_s_high"]


def test_cost_table_is_in_paper_order_whatever_the_input_order() -> None:
    frames = [_runs([1.0, 2.0], [True, True], a, r)
              for a in ("fix_grad", "zz_custom", "cross", "ref_coarse")
              for r in ("LS-NH", "HS-H", "LS-H")]
    table = cost_table(pd.concat(frames[::-1], ignore_index=True), failure_cost_s=5.0)
    assert list(table.columns) == COST_COLUMNS
    assert list(table["algorithm"]) == (["ref_coarse"] * 3 + ["cross"] * 3 + ["fix_grad"] * 3
                                        + ["zz_custom"] * 3)
    assert list(table["regime"]) == ["HS-H", "LS-H", "LS-NH"] * 4


def test_cost_table_is_seeded_like_expected_cost() -> None:
    runs = _runs([1.0, 5.0, 2.0, 8.0, 3.0], [True, False, True, True, False])
    row = cost_table(runs, failure_cost_s=7.0, seed=4).iloc[0]
    direct = expected_cost(runs, failure_cost_s=7.0, seed=4)
    for key in ("expected_s_low", "expected_s_high", "success_low", "success_high"):
        assert row[key] == direct[key]
    default = cost_table(runs, failure_cost_s=7.0).iloc[0]
    assert default["expected_s_low"] == expected_cost(runs, 7.0, seed=0)["expected_s_low"]


def test_min_success_on_one_run_and_its_forwarded_options() -> None:
    one = _runs([1.0], [True])
    # one success out of one: the exact lower bound is 0.025, nowhere near certainty
    assert min_success_constraint(one, 0.5) == pytest.approx(0.5 - 0.025)
    assert not meets_min_success(one, 0.5) and meets_min_success(one, 0.025)
    runs = _runs([1.0] * 10, [True] * 8 + [False] * 2)
    wide = min_success_constraint(runs, 0.5, confidence=0.99)
    narrow = min_success_constraint(runs, 0.5, confidence=0.5)
    assert wide > narrow
    assert meets_min_success(runs, 0.55, confidence=0.5) == (narrow + 0.05 <= 1e-12)


@pytest.mark.parametrize("confidence", [0.0, 1.0, -0.1])
def test_mean_interval_refuses_confidence_outside_0_1(confidence: float) -> None:
    with pytest.raises(ValueError, match="confidence"):
        mean_interval(np.array([1.0, 2.0, 3.0]), confidence)


def test_mean_interval_of_integers_and_its_level() -> None:
    values = np.array([1, 2, 3, 4, 5, 6, 7, 8, 9, 10])
    low95, high95 = mean_interval(values, 0.95, seed=0)
    low50, high50 = mean_interval(values, 0.50, seed=0)
    assert low95 < low50 < 5.5 < high50 < high95
    assert mean_interval(values, 0.95, seed=0) == (low95, high95)


def test_fallback_cost_reads_text_times() -> None:
    runs = pd.DataFrame({"algorithm": ["ref_coarse_fine"] * 3, "regime": ["HS-H"] * 3,
                         "time_s": ["2.0", "4.0", "bad"]})
    assert fallback_cost_s(runs, "HS-H") == pytest.approx(3.0)
