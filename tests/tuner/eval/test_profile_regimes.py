"""Data profiles, scores and summaries of a frame with two regimes of different sizes.

|P| is counted per regime (paper Eq. 6): HS-H holds 4 problems, LS-H 2. One
aligner solves 2 problems in each, so its final fraction is 2/4 in HS-H and
2/2 in LS-H; a |P| pooled over the regimes (4 or 6) gives LS-H 0.5 or 1/3.
The success interval of a known binomial case is checked against scipy's
exact (Clopper-Pearson) interval.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from tuner.eval.profiles import (
    data_profile,
    problem_counts,
    profile_score,
    success_interval,
    summary_table,
)


def _row(regime: str, scenario: str, steps: int, time_au: float, success: bool) -> dict:
    return {
        "algorithm": "cross", "regime": regime, "scenario_id": scenario, "seed": 0,
        "steps": steps, "time_s": 0.5 * time_au, "time_au": time_au,
        "accuracy": 0.99 if success else 0.3, "success": success, "error": "",
    }


def _two_regimes() -> pd.DataFrame:
    rows = [
        _row("HS-H", "s0", 10, 1.0, True), _row("HS-H", "s1", 20, 5.0, True),
        _row("HS-H", "s2", 30, 2.0, False), _row("HS-H", "s3", 40, 2.0, False),
        _row("LS-H", "s0", 15, 50.0, True), _row("LS-H", "s1", 25, 100.0, True),
    ]
    return pd.DataFrame(rows)


def test_problem_counts_are_per_regime() -> None:
    assert problem_counts(_two_regimes()).to_dict() == {"HS-H": 4, "LS-H": 2}


def test_data_profile_divides_by_each_regimes_own_problem_count() -> None:
    profile = data_profile(_two_regimes(), by="steps", grid=[5, 10, 15, 20, 25, 100])
    fraction = {
        (r, b): f for r, b, f in profile[["regime", "budget", "fraction"]].itertuples(index=False)
    }
    # HS-H: solved at 10 and 20 steps out of 4 problems.
    assert [fraction[("HS-H", b)] for b in (5, 10, 15, 20, 25, 100)] == [0, .25, .25, .5, .5, .5]
    # LS-H: solved at 15 and 25 steps out of 2 problems.
    assert [fraction[("LS-H", b)] for b in (5, 10, 15, 20, 25, 100)] == [0, 0, .5, .5, 1.0, 1.0]


def test_profile_score_uses_each_regimes_problem_count() -> None:
    score = profile_score(_two_regimes()).set_index("regime")
    assert score.loc["HS-H", "n_problems"] == 4
    assert score.loc["LS-H", "n_problems"] == 2
    # HS-H bounds (0.5, 50): per problem ln(50 / max(t, 0.5)) / ln(100).
    hs = (math.log(50 / 1.0) + math.log(50 / 5.0)) / math.log(100) / 4
    # LS-H bounds (5, 500).
    ls = (math.log(500 / 50.0) + math.log(500 / 100.0)) / math.log(100) / 2
    assert score.loc["HS-H", "score"] == pytest.approx(hs, rel=1e-12)
    assert score.loc["LS-H", "score"] == pytest.approx(ls, rel=1e-12)


def test_summary_per_regime() -> None:
    table = summary_table(_two_regimes()).set_index("regime")
    assert table.loc["HS-H", "success_pct"] == 50.0
    assert table.loc["LS-H", "success_pct"] == 100.0
    assert table.loc["HS-H", "mean_steps"] == 25.0
    assert table.loc["LS-H", "mean_time_au"] == 75.0
    assert table.loc["LS-H", "n_runs"] == 2


def test_success_interval_of_80_in_100_is_scipys_exact_interval() -> None:
    """Independent runs (no clusters): the Clopper-Pearson interval of scipy's binomtest."""
    success = np.array([True] * 80 + [False] * 20)
    low, high = success_interval(success, confidence=0.95)
    exact = stats.binomtest(80, 100).proportion_ci(0.95, method="exact")
    assert (low, high) == pytest.approx((exact.low, exact.high), rel=1e-12)
    low90, high90 = success_interval(success, confidence=0.90)
    exact90 = stats.binomtest(80, 100).proportion_ci(0.90, method="exact")
    assert (low90, high90) == pytest.approx((exact90.low, exact90.high), rel=1e-12)
    assert low < low90 < 0.8 < high90 < high
