"""The motion model: Eq. 2-3 and the approach strategy against hand-computed moves."""

from __future__ import annotations

import numpy as np
import pytest

from algorithms.errors import ConfigError
from algorithms.motion import MotionModel

SLEW = 100.0  # V/s
SETTLE = 0.1  # s


def test_compensated_move_is_distance_over_slew_plus_one_settle() -> None:
    model = MotionModel(SLEW, SETTLE, "compensated")
    # (0,0) -> (30,40): 50 V; (30,40) -> (0,0): 50 V, no penalty for lowering.
    times = model.move_times_s([(30.0, 40.0), (0.0, 0.0)], (0.0, 0.0))
    assert times == pytest.approx([0.5 + 0.1, 0.5 + 0.1])


def test_reset_charges_origin_round_trip_and_two_settles() -> None:
    model = MotionModel(SLEW, SETTLE, "reset")
    # (30,40) -> (60,0) lowers y: |c| = 50, |t| = 60 -> 110 V / 100 V/s + 0.2 s.
    times = model.move_times_s([(60.0, 0.0)], (30.0, 40.0))
    assert times == pytest.approx([1.1 + 0.2])
    # A forward move costs what it costs without hysteresis.
    assert model.move_times_s([(33.0, 44.0)], (30.0, 40.0)) == pytest.approx([0.05 + 0.1])


def test_approach_goes_below_the_lowered_axis_then_forward_with_one_settle() -> None:
    model = MotionModel(SLEW, SETTLE, "approach", margin_v=5.0)
    # (50,50) -> (40,60): x lowers; approach point (35,60).
    # |(35,60)-(50,50)| = hypot(15,10); then 5 V forward.
    expected = (np.hypot(15.0, 10.0) + 5.0) / SLEW + SETTLE
    assert model.move_times_s([(40.0, 60.0)], (50.0, 50.0)) == pytest.approx([expected])


def test_approach_point_is_clamped_at_zero_volts() -> None:
    model = MotionModel(SLEW, SETTLE, "approach", margin_v=5.0)
    # (10,10) -> (2,2): approach point (0,0) (not -3), then hypot(2,2) forward.
    expected = (np.hypot(10.0, 10.0) + np.hypot(2.0, 2.0)) / SLEW + SETTLE
    assert model.move_times_s([(2.0, 2.0)], (10.0, 10.0)) == pytest.approx([expected])


def test_costs_from_match_single_moves() -> None:
    model = MotionModel(SLEW, SETTLE, "reset")
    targets = np.array([[10.0, 10.0], [5.0, 30.0], [20.0, 20.0]])
    costs = model.costs_from_s((10.0, 20.0), targets)
    for target, cost in zip(targets, costs):
        assert cost == pytest.approx(model.move_times_s([target], (10.0, 20.0))[0])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"slew_v_per_s": 0.0, "settle_s": 0.1},
        {"slew_v_per_s": 100.0, "settle_s": -1.0},
        {"slew_v_per_s": 100.0, "settle_s": 0.1, "hysteresis": "magic"},
        {"slew_v_per_s": 100.0, "settle_s": 0.1, "hysteresis": "approach", "margin_v": -1.0},
    ],
)
def test_bad_constants_are_refused_with_the_value(kwargs: dict) -> None:
    with pytest.raises(ConfigError, match="got|not one of"):
        MotionModel(**kwargs)


def test_three_actuators_reset_when_any_of_them_lowers() -> None:
    model = MotionModel(SLEW, SETTLE, "reset")
    # (10,20,20) -> (12,20,18): Y2 lowers: |c| = 30, |t| = hypot(12,20,18).
    expected = (30.0 + np.sqrt(12.0**2 + 20.0**2 + 18.0**2)) / SLEW + 2 * SETTLE
    assert model.move_times_s([(12.0, 20.0, 18.0)], (10.0, 20.0, 20.0)) == pytest.approx(
        [expected]
    )
    forward = model.move_times_s([(12.0, 22.0, 21.0)], (10.0, 20.0, 20.0))
    assert forward == pytest.approx([np.sqrt(4.0 + 4.0 + 1.0) / SLEW + SETTLE])
