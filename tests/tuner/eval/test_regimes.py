"""The hardware timing model (paper Eq. 2-3) against hand-computed traces."""

from __future__ import annotations

import json
import math

import pytest

from algorithms.stage import Trace
from tuner.errors import UnknownRegimeError
from tuner.eval.regimes import (
    APPROACH_MARGIN_V,
    PAPER_REGIMES,
    REGIMES,
    SECONDS_PER_AU,
    Regime,
    get_regime,
    move_times_s,
    regimes_json,
    time_trace,
)

SLOW_NH = Regime("T-NH", slew_v_per_s=10.0, settle_s=0.5, hysteresis="compensated")
SLOW_H = Regime("T-H", slew_v_per_s=10.0, settle_s=0.5, hysteresis="reset")
SLOW_A = Regime("T-A", slew_v_per_s=10.0, settle_s=0.5, hysteresis="approach", margin_v=5.0)

# From the origin: (30, 40) rises on both axes; (30, 10) lowers y; (20, 10) lowers x;
# (20, 10) again stays; (50, 50) rises on both.
MOVES_V = [(30.0, 40.0), (30.0, 10.0), (20.0, 10.0), (20.0, 10.0), (50.0, 50.0)]
# Hand computed with v = 10 V/s, t_settle = 0.5 s.
EXPECTED_NH_S = [50 / 10 + 0.5, 30 / 10 + 0.5, 10 / 10 + 0.5, 0.5, 50 / 10 + 0.5]
EXPECTED_H_S = [
    50 / 10 + 0.5,  # first move from the origin, forward: direct
    (50 + math.sqrt(30**2 + 10**2)) / 10 + 2 * 0.5,  # y lowers: reset, then forward
    (math.sqrt(30**2 + 10**2) + math.sqrt(20**2 + 10**2)) / 10 + 2 * 0.5,  # x lowers
    0.5,  # no coordinate lowers: direct, zero distance, one settle
    50 / 10 + 0.5,
]


def test_no_hysteresis_moves_cost_distance_over_slew_plus_settle() -> None:
    assert move_times_s(MOVES_V, (0.0, 0.0), SLOW_NH) == pytest.approx(EXPECTED_NH_S)


def test_hysteresis_resets_to_origin_when_either_axis_lowers() -> None:
    assert move_times_s(MOVES_V, (0.0, 0.0), SLOW_H) == pytest.approx(EXPECTED_H_S)


def test_first_move_starts_from_the_trace_start() -> None:
    # From (40, 0) to (30, 40): x lowers, so the H regime resets from (40, 0).
    times = move_times_s([(30.0, 40.0)], (40.0, 0.0), SLOW_H)
    assert times == pytest.approx([(40 + 50) / 10 + 1.0])


def test_empty_trace_costs_nothing() -> None:
    assert move_times_s([], (0.0, 0.0), SLOW_H).size == 0
    assert time_trace(Trace(), SLOW_H).time_s == 0.0


def test_time_trace_adds_compute_by_mode() -> None:
    trace = Trace(moves_v=list(MOVES_V), compute_s=[0.1] * 5, tail_compute_s=0.05)
    measured = time_trace(trace, SLOW_NH)
    assert measured.motion_s == pytest.approx(sum(EXPECTED_NH_S))
    assert measured.compute_s == pytest.approx(0.55)
    assert measured.time_s == pytest.approx(16.5 + 0.55)
    assert measured.time_au == pytest.approx((16.5 + 0.55) / SECONDS_PER_AU)
    assert time_trace(trace, SLOW_NH, compute="excluded").time_s == pytest.approx(16.5)
    fixed = time_trace(trace, SLOW_NH, compute="fixed", compute_s_per_move=0.2)
    assert fixed.compute_s == pytest.approx(1.0)
    with pytest.raises(ValueError, match="'sometimes'"):
        time_trace(trace, SLOW_NH, compute="sometimes")  # type: ignore[arg-type]


def test_six_regimes_and_their_contract() -> None:
    assert list(REGIMES) == ["HS-H", "HS-NH", "LS-H", "LS-NH", "HS-A", "LS-A"]
    assert PAPER_REGIMES == ("HS-H", "HS-NH", "LS-H", "LS-NH")
    strategies = {"H": "reset", "NH": "compensated", "A": "approach"}
    for name, regime in REGIMES.items():
        assert regime.hysteresis == strategies[name.split("-")[1]]
        assert regime.slew_v_per_s > 0 and regime.settle_s >= 0
        assert (regime.margin_v > 0) == (regime.hysteresis == "approach")
        motion = regime.motion
        assert (motion.hysteresis, motion.margin_v) == (regime.hysteresis, regime.margin_v)
    # The paper's numbers are unchanged; the A regimes share them.
    assert (REGIMES["HS-H"].slew_v_per_s, REGIMES["HS-H"].settle_s) == (3317.0, 0.01503)
    assert (REGIMES["LS-NH"].slew_v_per_s, REGIMES["LS-NH"].settle_s) == (100.0, 0.1071)
    for speed in ("HS", "LS"):
        a, nh = REGIMES[f"{speed}-A"], REGIMES[f"{speed}-NH"]
        assert (a.slew_v_per_s, a.settle_s) == (nh.slew_v_per_s, nh.settle_s)
    assert REGIMES["HS-A"].margin_v == APPROACH_MARGIN_V
    assert REGIMES["LS-H"].slew_v_per_s < REGIMES["HS-H"].slew_v_per_s
    payload = json.loads(regimes_json())
    assert payload["seconds_per_au"] == SECONDS_PER_AU
    assert payload["regimes"]["HS-H"]["hysteresis"] == "reset"
    assert payload["regimes"]["HS-A"]["hysteresis"] == "approach"
    assert payload["regimes"]["HS-A"]["margin_v"] == APPROACH_MARGIN_V
    assert set(payload["regimes"]["HS-H"]) >= {"slew_v_per_s", "settle_s", "hysteresis", "margin_v"}


def test_approach_timing_against_a_hand_computed_trace() -> None:
    # v = 10 V/s, settle 0.5 s, margin 5 V; from the origin:
    moves = [(30.0, 40.0), (30.0, 10.0), (20.0, 12.0), (2.0, 12.0), (50.0, 50.0)]
    expected_s = [
        50 / 10 + 0.5,  # forward: direct
        # y lowers: (30, 40) -> (30, 5) -> (30, 10), one settle
        (35 + 5) / 10 + 0.5,
        # x lowers, y rises: (30, 10) -> (15, 12) -> (20, 12)
        (math.hypot(15, 2) + 5) / 10 + 0.5,
        # x lowers to 2 V: the approach point clamps at 0 V: (20, 12) -> (0, 12) -> (2, 12)
        (20 + 2) / 10 + 0.5,
        math.hypot(48, 38) / 10 + 0.5,
    ]
    trace = Trace(moves_v=moves, compute_s=[0.0] * 5)
    assert move_times_s(moves, (0.0, 0.0), SLOW_A) == pytest.approx(expected_s)
    assert time_trace(trace, SLOW_A).motion_s == pytest.approx(sum(expected_s))
    # Cheaper than the reset on the same trace, dearer than compensation.
    reset_s = time_trace(trace, SLOW_H).motion_s
    assert time_trace(trace, SLOW_NH).motion_s < sum(expected_s) < reset_s


def test_a_bad_strategy_names_the_value() -> None:
    with pytest.raises(UnknownRegimeError, match=r"True.*reset, compensated, approach"):
        Regime("X", 1.0, 0.0, hysteresis=True)  # type: ignore[arg-type]


def test_unknown_regime_names_the_value_and_the_choices() -> None:
    with pytest.raises(UnknownRegimeError, match=r"'HS'.*HS-H, HS-NH, LS-H, LS-NH, HS-A, LS-A"):
        get_regime("HS")
