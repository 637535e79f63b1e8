"""The fiber-array stage contract: rigid-pose geometry, the trace, three-actuator timing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from algorithms.array_stage import (
    ArrayGeometry,
    ArrayTrace,
    ChannelView,
    TracingArrayStage,
    actuators_to_pose,
    array_move_times_s,
    channel_displacements_v,
    channel_u_um,
    feasible_pose_d,
    pose_to_actuators,
)
from algorithms.errors import StageFaultError
from algorithms.motion import MotionModel

GEOMETRY = ArrayGeometry.centred(8)  # 127 um pitch, 1000 um baseline, 8 V/um


class ListStage:
    """An array stage replaying fixed readings (one tuple per measure)."""

    bounds_v = (0.0, 120.0)

    def __init__(self, readings: list[tuple[float, ...]], channels: int = 2) -> None:
        self.channels = channels
        self.geometry = ArrayGeometry.centred(channels)
        self._readings = list(readings)
        self.position_v = (0.0, 0.0, 0.0)

    def move_to(self, x_v: float, y1_v: float, y2_v: float) -> None:
        self.position_v = (x_v, y1_v, y2_v)

    def measure(self) -> tuple[float, ...]:
        return self._readings.pop(0)


def test_channel_positions_are_centred_at_the_pitch() -> None:
    u = channel_u_um(8)
    assert u[0] == -3.5 * 127.0 and u[-1] == 3.5 * 127.0
    assert np.allclose(np.diff(u), 127.0)
    assert channel_u_um(1) == (0.0,)


def test_pose_and_actuators_round_trip() -> None:
    # 1 mrad on a 1000 um baseline is 1 um of Y2 - Y1 = 8 V
    x, y1, y2 = pose_to_actuators(30.0, 60.0, 1e-3, GEOMETRY)
    assert (x, y1, y2) == pytest.approx((30.0, 56.0, 64.0))
    assert actuators_to_pose(x, y1, y2, GEOMETRY) == pytest.approx((30.0, 60.0, 1e-3))
    assert GEOMETRY.d_v(GEOMETRY.tilt_rad(13.0)) == pytest.approx(13.0)


def test_a_known_die_rotation_gives_the_known_channel_shifts() -> None:
    theta = 2e-3  # die rotated 2 mrad, array not tilted
    rows = channel_displacements_v(50.0, 60.0, 0.0, GEOMETRY, die_rotation_rad=theta)
    # channel k: y = 60 - u_k * theta * 8 V/um; outer channel u = 444.5 um -> 7.112 V
    expected = [60.0 - (k - 3.5) * 127.0 * theta * 8.0 for k in range(8)]
    assert rows[:, 1] == pytest.approx(expected)
    assert rows[-1, 1] == pytest.approx(60.0 - 7.112)
    assert np.all(rows[:, 0] == 50.0)  # no shift along the array axis
    # tilting the array by the die rotation puts every channel back on its coupler
    aligned = channel_displacements_v(50.0, 60.0, theta, GEOMETRY, die_rotation_rad=theta)
    assert aligned[:, 1] == pytest.approx(np.full(8, 60.0))


def test_levers_move_each_channel_by_its_share_of_d() -> None:
    # d = y2 - y1 = 8 V (1 mrad): channel 7 rises by 444.5 um * 1 mrad = 0.4445 um = 3.556 V
    x, y, tilt = actuators_to_pose(10.0, 56.0, 64.0, GEOMETRY)
    rows = channel_displacements_v(x, y, tilt, GEOMETRY)
    assert rows[:, 1] == pytest.approx(60.0 + GEOMETRY.levers() * 8.0)
    assert rows[-1, 1] == pytest.approx(63.556)


def test_feasible_pose_keeps_every_actuator_in_travel() -> None:
    assert feasible_pose_d(130.0, 10.0, 40.0, (0.0, 120.0)) == (120.0, 10.0, 20.0)
    assert feasible_pose_d(-1.0, 115.0, -30.0, (0.0, 120.0)) == (0.0, 115.0, -10.0)
    assert feasible_pose_d(60.0, 60.0, 30.0, (0.0, 120.0)) == (60.0, 60.0, 30.0)


def test_tracing_records_moves_readings_and_where_they_were_taken() -> None:
    stage = TracingArrayStage(ListStage([(1.0, 2.0), (3.0, 4.0)]))
    stage.measure()
    stage.move_to(1.0, 2.0, 3.0)
    stage.measure()
    stage.move_to(4.0, 5.0, 6.0)
    trace = stage.finish()
    assert trace.moves_v == [(1.0, 2.0, 3.0), (4.0, 5.0, 6.0)]
    assert trace.powers_w == [(1.0, 2.0), (3.0, 4.0)]
    assert trace.measured_at == [-1, 0]
    assert trace.steps == 2 and trace.final_v == (4.0, 5.0, 6.0)
    assert trace.powers_array_w().shape == (2, 2) and trace.moves_array_v().shape == (2, 3)
    assert len(trace.compute_s) == 2 and trace.total_compute_s >= 0.0


@pytest.mark.parametrize("bad", [(1.0, math.nan), (1.0, -1e-9), (1.0,)])
def test_tracing_rejects_impossible_readings(bad: tuple[float, ...]) -> None:
    stage = TracingArrayStage(ListStage([bad]))
    with pytest.raises(StageFaultError, match="expected 2 finite values"):
        stage.measure()


def test_channel_view_is_a_single_channel_stage() -> None:
    inner = ListStage([(1.0, 2.0)])
    view = ChannelView(inner, channel=1, d_v=10.0)
    assert view.bounds_v == (5.0, 115.0)
    view.move_to(20.0, 50.0)
    assert inner.position_v == (20.0, 45.0, 55.0)
    assert view.position_v == (20.0, 50.0)
    assert view.measure() == 2.0 and view.last_powers_w == (1.0, 2.0)
    with pytest.raises(ValueError, match="channel 2"):
        ChannelView(inner, channel=2)


def test_three_actuator_timing_matches_the_hand_computation() -> None:
    slew, settle = 3317.0, 0.01503
    trace = ArrayTrace(moves_v=[(10.0, 20.0, 30.0), (10.0, 25.0, 25.0), (0.0, 25.0, 25.0)])
    nh = array_move_times_s(MotionModel(slew, settle, "compensated"), trace)
    expected_nh = [
        math.sqrt(10**2 + 20**2 + 30**2) / slew + settle,
        math.sqrt(0 + 5**2 + 5**2) / slew + settle,
        10.0 / slew + settle,
    ]
    assert nh == pytest.approx(expected_nh, rel=1e-12)
    h = array_move_times_s(MotionModel(slew, settle, "reset"), trace)
    # move 2 lowers Y2 (30 -> 25), move 3 lowers X: each resets through the origin
    norm_1, norm_2, norm_3 = math.sqrt(1400.0), math.sqrt(1350.0), math.sqrt(1250.0)
    expected_h = [
        norm_1 / slew + settle,
        (norm_1 + norm_2) / slew + 2 * settle,
        (norm_2 + norm_3) / slew + 2 * settle,
    ]
    assert h == pytest.approx(expected_h, rel=1e-12)
