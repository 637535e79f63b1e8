"""Tests of tuner.eval.profiles: Eq. 6 data profiles, the score, intervals and tables."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from tuner.eval.profiles import (
    DEFAULT_SCORE_BOUNDS_AU,
    data_profile,
    order_algorithms,
    profile_score,
    score_runs,
    success_interval,
    summary_table,
)


def _tiny() -> pd.DataFrame:
    """4 problems (2 scenarios x 2 seeds) x 2 algorithms in HS-H.

    cross:    steps 10, 20, 30, 40; solved, solved, failed, errored; time 1, 10, 100, 5 a.u.
    fix_grad: steps 5, 50, 15, 25;  solved, failed, solved, solved; time 2, 3, 4, 200 a.u.
    """
    spec = [
        ("cross", [10, 20, 30, 40], [True, True, False, True], ["", "", np.nan, "boom"],
         [1.0, 10.0, 100.0, 5.0]),
        ("fix_grad", [5, 50, 15, 25], [True, False, True, True], ["", np.nan, "", ""],
         [2.0, 3.0, 4.0, 200.0]),
    ]
    rows = []
    for algorithm, steps, success, error, time_au in spec:
        for i in range(4):
            rows.append(
                {
                    "algorithm": algorithm, "regime": "HS-H", "scenario_id": f"s{i // 2}",
                    "dataset": "d", "offset_x": 0, "offset_y": 0, "seed": i % 2,
                    "steps": steps[i], "motion_s": time_au[i] * 0.1, "compute_s": 0.0,
                    "time_s": time_au[i] * 0.1, "time_au": time_au[i],
                    "final_x": 0.0, "final_y": 0.0, "final_power_w": 1.0, "max_power_w": 1.0,
                    "accuracy": 0.99 if success[i] else 0.5, "success": success[i],
                    "error": error[i],
                }
            )
    return pd.DataFrame(rows)


def _fraction(profile: pd.DataFrame, algorithm: str, budget: float) -> float:
    row = profile[(profile["algorithm"] == algorithm) & (profile["budget"] == budget)]
    assert len(row) == 1
    return float(row["fraction"].iloc[0])


# ----------------------------------------------------------------------------- data profile


def test_data_profile_by_steps_matches_hand_count() -> None:
    profile = data_profile(_tiny(), by="steps", grid=[4, 5, 10, 19, 20, 25, 40, 1000])
    # cross solves at 10 and 20 only (30 failed, 40 errored).
    assert [_fraction(profile, "cross", k) for k in (4, 5, 10, 19, 20, 25, 40, 1000)] == [
        0, 0, 0.25, 0.25, 0.5, 0.5, 0.5, 0.5]
    # fix_grad solves at 5, 15, 25 (50 failed).
    assert [_fraction(profile, "fix_grad", k) for k in (4, 5, 10, 19, 20, 25, 40, 1000)] == [
        0, 0.25, 0.25, 0.5, 0.5, 0.75, 0.75, 0.75]


def test_data_profile_default_grid_is_the_solved_budgets() -> None:
    profile = data_profile(_tiny(), by="time_au")
    assert sorted(profile["budget"].unique()) == [1.0, 2.0, 4.0, 10.0, 200.0]
    assert _fraction(profile, "fix_grad", 4.0) == 0.5
    assert _fraction(profile, "cross", 200.0) == 0.5
    assert list(profile.columns) == ["regime", "algorithm", "budget", "fraction"]


def test_data_profile_counts_missing_problem_as_unsolved() -> None:
    results = _tiny()
    results = results[~((results["algorithm"] == "fix_grad") & (results["steps"] == 5))]
    profile = data_profile(results, by="steps", grid=[1000])
    assert _fraction(profile, "fix_grad", 1000) == 0.5  # |P| stays 4


def test_data_profile_log_grid_and_bad_by() -> None:
    profile = data_profile(_tiny(), by="steps", grid=5)
    budgets = np.sort(profile["budget"].unique())
    assert len(budgets) == 5
    assert budgets[0] == pytest.approx(5.0) and budgets[-1] == pytest.approx(25.0)
    with pytest.raises(ValueError, match="by='moves'"):
        data_profile(_tiny(), by="moves")  # type: ignore[arg-type]


def test_success_read_back_from_csv_text() -> None:
    results = _tiny().assign(success=lambda f: f["success"].map({True: "True", False: "False"}))
    profile = data_profile(results, by="steps", grid=[1000])
    assert _fraction(profile, "cross", 1000) == 0.5


# ----------------------------------------------------------------------------- score


def test_score_runs_hand_values() -> None:
    times = np.array([1.0, 10.0, 100.0, 3.0])
    solved = np.array([True, True, True, False])
    assert score_runs(times[:1], solved[:1], 1.0, 100.0) == pytest.approx(1.0)
    assert score_runs(times[1:2], solved[1:2], 1.0, 100.0) == pytest.approx(0.5)
    assert score_runs(times[2:3], solved[2:3], 1.0, 100.0) == pytest.approx(0.0)
    assert score_runs(times, solved, 1.0, 100.0) == pytest.approx(1.5 / 4)


def test_score_runs_clips_outside_bounds_and_ignores_unsolved_times() -> None:
    assert score_runs(np.array([0.01, 1e6]), np.array([True, True]), 1.0, 100.0) == 0.5
    assert score_runs(np.array([np.nan]), np.array([False]), 1.0, 100.0) == 0.0


def test_score_equals_area_under_log_time_profile() -> None:
    rng = np.random.default_rng(3)
    times = rng.lognormal(1.0, 1.5, 40)
    solved = rng.random(40) < 0.8
    log_t = np.linspace(np.log(0.5), np.log(50.0), 20001)
    rho = (solved[:, None] & (times[:, None] <= np.exp(log_t))).mean(axis=0)
    area = np.trapezoid(rho, log_t) / np.log(100.0)
    assert score_runs(times, solved, 0.5, 50.0) == pytest.approx(area, abs=1e-3)


@pytest.mark.parametrize("low, high", [(0.0, 10.0), (-1.0, 10.0), (5.0, 5.0), (5.0, 1.0)])
def test_score_bounds_are_validated(low: float, high: float) -> None:
    with pytest.raises(ValueError, match="low"):
        score_runs(np.array([1.0]), np.array([True]), low, high)
    with pytest.raises(ValueError, match="low"):
        profile_score(_tiny(), {"HS-H": (low, high)})


def test_profile_score_of_tiny_frame() -> None:
    scores = profile_score(_tiny(), {"HS-H": (1.0, 100.0)}).set_index("algorithm")
    assert scores.at["cross", "score"] == pytest.approx(1.5 / 4)
    expected = (math.log(50) + math.log(25)) / math.log(100) / 4
    assert scores.at["fix_grad", "score"] == pytest.approx(expected)
    assert scores.at["cross", "n_problems"] == 4


def test_profile_score_needs_bounds_for_every_regime() -> None:
    with pytest.raises(ValueError, match="HS-H"):
        profile_score(_tiny(), {"LS-H": (1.0, 10.0)})
    assert set(DEFAULT_SCORE_BOUNDS_AU) == {"HS-H", "HS-NH", "LS-H", "LS-NH", "HS-A", "LS-A"}


# ----------------------------------------------------------------------------- interval


def test_success_interval_contains_estimate() -> None:
    success = np.array([True] * 15 + [False] * 5)
    low, high = success_interval(success)
    assert low < 0.75 < high
    assert 0.0 <= low and high <= 1.0
    assert success_interval(success) == (low, high)


@pytest.mark.parametrize("value", [True, False])
def test_success_interval_is_open_at_0_and_100_percent(value: bool) -> None:
    """12 of 12 (or 0 of 12): the exact one-sided bound 0.025 ** (1 / 12) from the 100 % side."""
    low, high = success_interval(np.full(12, value))
    bound = 0.025 ** (1 / 12)
    assert (low, high) == pytest.approx((bound, 1.0) if value else (0.0, 1.0 - bound))


def test_success_interval_rejects_empty() -> None:
    with pytest.raises(ValueError, match="empty"):
        success_interval(np.array([], dtype=bool))


# ----------------------------------------------------------------------------- tables


def test_summary_table_of_tiny_frame() -> None:
    summary = summary_table(_tiny(), bounds_au={"HS-H": (1.0, 100.0)}).set_index("algorithm")
    cross, fix = summary.loc["cross"], summary.loc["fix_grad"]
    assert cross["n_runs"] == 4 and cross["n_errors"] == 1
    assert cross["mean_steps"] == pytest.approx(20.0)  # errored run (40 steps) excluded
    assert cross["mean_time_au"] == pytest.approx(37.0)
    assert cross["median_time_au"] == pytest.approx(10.0)
    assert cross["mean_time_s"] == pytest.approx(3.7)
    assert cross["mean_accuracy_pct"] == pytest.approx(100 * (0.99 + 0.99 + 0.5) / 3)
    assert cross["success_pct"] == pytest.approx(50.0)  # error counts as a failure
    assert cross["success_low_pct"] <= 50.0 <= cross["success_high_pct"]
    assert cross["score"] == pytest.approx(1.5 / 4)
    assert fix["mean_steps"] == pytest.approx(23.75)
    assert fix["median_time_au"] == pytest.approx(3.5)
    assert fix["success_pct"] == pytest.approx(75.0)


def test_summary_orders_algorithms_like_the_paper() -> None:
    assert order_algorithms(["zeta", "fix_grad", "ref_coarse", "alpha", "local_bo"]) == [
        "ref_coarse", "local_bo", "fix_grad", "alpha", "zeta"]
    results = pd.concat([_tiny().assign(algorithm="zzz"), _tiny()], ignore_index=True)
    assert list(summary_table(results)["algorithm"]) == ["cross", "fix_grad", "zzz"]
