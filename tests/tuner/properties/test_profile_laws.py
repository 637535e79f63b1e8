"""Laws of the data profile (Eq. 6) and the score for every results frame.

Frames are drawn with 1-3 regimes, 1-3 algorithms and a few problems each, some
runs failed, errored or missing. For each regime and algorithm the profile is
non-decreasing in the budget, lies in [0, 1], never exceeds the fraction of
the regime's problems the algorithm solved, and reaches it at the largest
budget; the score lies in [0, 1] and never exceeds the same fraction.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tuner.eval.profiles import data_profile, profile_score

LAWS = settings(derandomize=True, max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])

run = st.tuples(
    st.integers(1, 500),                      # steps
    st.floats(0.01, 1000.0),                  # time_au
    st.booleans(),                            # success
    st.sampled_from(["", "", "", "boom"]),    # error
    st.booleans(),                            # present (False: the row is missing)
)


@st.composite
def frames(draw) -> pd.DataFrame:
    regimes = draw(st.lists(st.sampled_from(["HS-H", "HS-NH", "LS-H", "LS-NH"]),
                            min_size=1, max_size=3, unique=True))
    algorithms = draw(st.lists(st.sampled_from(["cross", "fix_grad", "var_grad"]),
                               min_size=1, max_size=3, unique=True))
    rows = []
    for regime in regimes:
        n_problems = draw(st.integers(1, 6))
        for algorithm in algorithms:
            for p in range(n_problems):
                steps, time_au, success, error, present = draw(run)
                if present or (algorithm == algorithms[0]):
                    rows.append({"algorithm": algorithm, "regime": regime,
                                 "scenario_id": f"s{p}", "seed": 0, "steps": steps,
                                 "time_s": 0.5 * time_au, "time_au": time_au,
                                 "accuracy": 0.99 if success else 0.1, "success": success,
                                 "error": error})
    return pd.DataFrame(rows)


def _solved_fraction(frame: pd.DataFrame, regime: str, algorithm: str) -> float:
    in_regime = frame[frame["regime"] == regime]
    n_problems = len(in_regime.drop_duplicates(["scenario_id", "seed"]))
    mine = in_regime[(in_regime["algorithm"] == algorithm) & in_regime["success"]
                     & (in_regime["error"] == "")]
    return len(mine.drop_duplicates(["scenario_id", "seed"])) / n_problems


@LAWS
@given(frames(), st.sampled_from(["steps", "time_au"]))
def test_profile_is_monotone_and_bounded_by_the_success_rate(frame, by) -> None:
    profile = data_profile(frame, by=by)
    for (regime, algorithm), curve in profile.groupby(["regime", "algorithm"]):
        curve = curve.sort_values("budget")
        fraction = curve["fraction"].to_numpy()
        assert np.all(np.diff(fraction) >= 0)
        assert np.all((0 <= fraction) & (fraction <= 1))
        rate = _solved_fraction(frame, regime, algorithm)
        assert np.all(fraction <= rate + 1e-12)
        if len(fraction):
            assert np.isclose(fraction[-1], rate)


@LAWS
@given(frames())
def test_score_is_bounded_by_the_solved_fraction(frame) -> None:
    for row in profile_score(frame).to_dict("records"):
        rate = _solved_fraction(frame, row["regime"], row["algorithm"])
        assert 0.0 <= row["score"] <= rate + 1e-12


@LAWS
@given(frames(), st.floats(1.0, 10.0))
def test_profile_on_an_explicit_grid_grows_with_the_budget(frame, scale) -> None:
    grid = np.geomspace(1.0, 1000.0, 7)
    low = data_profile(frame, by="steps", grid=grid)
    high = data_profile(frame, by="steps", grid=grid * scale)
    assert np.all(high["fraction"].to_numpy() >= low["fraction"].to_numpy() - 1e-12)
