"""Honest scoring: detected vs undetected failures, dark windows by verdict (costs by hand)."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from tuner.eval.cost import (
    DEFAULT_ESCAPE_COST_S,
    cost_table,
    expected_cost,
    min_success_constraint,
    priced_costs_s,
    run_costs_s,
)
from tuner.eval.profiles import summary_table
from tuner.wafer.campaign import expected_seconds_per_wafer


def _runs(rows: list[tuple[str, bool, str, float]]) -> pd.DataFrame:
    """(window_class, success, verdict, time_s) per run of one aligner x regime."""
    return pd.DataFrame({
        "algorithm": "fix_grad", "regime": "HS-H",
        "scenario_id": [f"s{i}" for i in range(len(rows))], "seed": 0,
        "window_class": [r[0] for r in rows], "success": [r[1] for r in rows],
        "verdict": [r[2] for r in rows], "time_s": [r[3] for r in rows],
        "error": "", "steps": 10, "time_au": [r[3] / 0.543 for r in rows], "accuracy": 1.0,
    })


#: Lit: a success (1 s), a detected failure (2 s + C), an undetected one (3 s + E);
#: dark: a right no_light (4 s), a wrong ok (5 s + E), a wrong suspect (6 s + C);
#: ambiguous: a failure that counts nowhere (7 s).
CASE = [
    ("lit", True, "ok", 1.0),
    ("lit", False, "suspect", 2.0),
    ("lit", False, "ok", 3.0),
    ("dark", False, "no_light", 4.0),
    ("dark", False, "ok", 5.0),
    ("dark", True, "suspect", 6.0),
    ("ambiguous", False, "ok", 7.0),
]


def test_each_runs_cost_by_hand() -> None:
    costs = priced_costs_s(_runs(CASE), failure_cost_s=60.0, escape_cost_s=600.0)
    assert list(costs) == [1.0, 62.0, 603.0, 4.0, 605.0, 66.0, 7.0]
    scored = run_costs_s(_runs(CASE), failure_cost_s=60.0, escape_cost_s=600.0)
    assert list(scored) == [1.0, 62.0, 603.0, 4.0, 605.0, 66.0]  # the ambiguous run left out


def test_expected_cost_separates_detected_and_undetected_failures() -> None:
    cost = expected_cost(_runs(CASE), failure_cost_s=60.0, escape_cost_s=600.0)
    assert cost["expected_s_per_die"] == pytest.approx((1 + 62 + 603 + 4 + 605 + 66) / 6)
    assert cost["n_runs"] == 6 and cost["n_failures"] == 4
    assert cost["n_detected"] == 2 and cost["n_undetected"] == 2
    assert (cost["n_lit"], cost["n_dark"], cost["n_ambiguous"]) == (3, 3, 1)
    assert cost["success_rate"] == pytest.approx(1 / 3)  # lit windows only
    assert cost["mean_time_s"] == pytest.approx(21 / 6)
    assert cost["escape_cost_s"] == 600.0


def test_escape_cost_is_a_parameter_and_defaults_to_600_s() -> None:
    runs = _runs([("lit", True, "ok", 1.0), ("lit", False, "ok", 1.0)])
    assert DEFAULT_ESCAPE_COST_S == 600.0
    assert expected_cost(runs)["expected_s_per_die"] == pytest.approx((1 + 601) / 2)
    assert expected_cost(runs, escape_cost_s=100.0)["expected_s_per_die"] == pytest.approx(51.0)
    with pytest.raises(ValueError, match="escape_cost_s=-1"):
        run_costs_s(runs, escape_cost_s=-1.0)


def test_results_without_verdicts_price_every_failure_as_detected() -> None:
    runs = _runs([("lit", True, "ok", 1.0), ("lit", False, "ok", 1.0)]).drop(
        columns=["verdict", "window_class"])
    cost = expected_cost(runs, failure_cost_s=60.0)
    assert cost["expected_s_per_die"] == pytest.approx((1 + 61) / 2)
    assert (cost["n_detected"], cost["n_undetected"], cost["n_lit"]) == (1, 0, 2)


def test_a_group_of_dark_windows_only_has_no_success_rate() -> None:
    cost = expected_cost(_runs([("dark", False, "no_light", 2.0), ("dark", False, "ok", 2.0)]))
    assert math.isnan(cost["success_rate"]) and math.isnan(cost["success_low"])
    assert cost["expected_s_per_die"] == pytest.approx((2 + 602) / 2)


def test_only_ambiguous_windows_cannot_be_priced() -> None:
    with pytest.raises(ValueError, match="lit or dark"):
        expected_cost(_runs([("ambiguous", True, "ok", 1.0)]))


def test_cost_table_and_summary_count_on_their_windows() -> None:
    table = cost_table(_runs(CASE), failure_cost_s=60.0, escape_cost_s=600.0)
    row = table.iloc[0]
    assert (row["n_detected"], row["n_undetected"], row["n_dark"]) == (2, 2, 3)
    summary = summary_table(_runs(CASE)).iloc[0]
    assert summary["n_runs"] == 3  # Tables 2-5 on lit windows
    assert summary["success_pct"] == pytest.approx(100 / 3)


def test_min_success_is_on_lit_windows() -> None:
    runs = _runs([("lit", True, "ok", 1.0), ("dark", False, "ok", 1.0)])
    # 1 success in 1 lit run (the dark run is not counted): the exact lower bound is
    # 0.025 ** (1 / 1) = 0.025, so the constraint is 0.5 - 0.025.
    assert min_success_constraint(runs, 0.5) == pytest.approx(0.5 - 0.025)


def test_wafer_cost_prices_undetected_dies_at_the_escape_cost() -> None:
    rows = [
        {"wafer": 0, "time_s": 1.0, "success": True, "error": "", "verdict": "ok"},
        {"wafer": 0, "time_s": 1.0, "success": False, "error": "", "verdict": "suspect"},
        {"wafer": 1, "time_s": 2.0, "success": False, "error": "", "verdict": "ok"},
    ]
    # wafer 0: 1 + (1 + 60) = 62 s; wafer 1: 2 + 600 = 602 s
    assert expected_seconds_per_wafer(rows, 60.0, 600.0) == pytest.approx((62 + 602) / 2)


def test_wafer_summary_splits_its_failures_by_verdict() -> None:
    from tuner.wafer.campaign import summarise

    dies = pd.DataFrame({
        "algorithm": "fix_grad", "regime": "HS-NH", "prior": "affine", "wafer": 0,
        "time_s": 1.0, "time_au": 1.8, "steps": 10, "pred_error_v": 1.0, "hinted": True,
        "success": [True, False, False, False], "error": "",
        "verdict": ["ok", "suspect", "ok", "no_light"], "window_class": "lit",
    })
    row = summarise(dies).iloc[0]
    assert row["failures"] == 3
    assert (row["detected_failures"], row["undetected_failures"]) == (2, 1)
