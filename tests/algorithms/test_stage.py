"""TracingStage records moves, measurements and compute time; faults are caught."""

from __future__ import annotations

import math
import time

import pytest

from algorithms.errors import StageFaultError
from algorithms.stage import TracingStage, best_of, clip_v, sample


class _ListStage:
    """A stage that returns scripted powers and never refuses a move."""

    bounds_v = (0.0, 120.0)

    def __init__(self, powers_w: list[float]) -> None:
        self._powers = list(powers_w)
        self.position_v = (0.0, 0.0)

    def move_to(self, x_v: float, y_v: float) -> None:
        self.position_v = (x_v, y_v)

    def measure(self) -> float:
        return self._powers.pop(0)


def test_trace_records_moves_measurements_and_their_order() -> None:
    stage = TracingStage(_ListStage([1e-6, 3e-6, 2e-6]))
    stage.measure()  # at the start position
    observations = [sample(stage, 10.0, 20.0), sample(stage, 130.0, -5.0)]
    stage.move_to(*best_of(observations)[:2])
    trace = stage.finish()
    assert trace.moves_v == [(10.0, 20.0), (120.0, 0.0), (10.0, 20.0)]
    assert trace.powers_w == [1e-6, 3e-6, 2e-6]
    assert trace.measured_at == [-1, 0, 1]
    assert trace.steps == 3
    assert trace.final_v == (10.0, 20.0)
    assert len(trace.compute_s) == len(trace.moves_v)


def test_compute_time_between_calls_is_charged_to_the_next_move() -> None:
    stage = TracingStage(_ListStage([1e-6]))
    stage.move_to(1.0, 1.0)
    stage.measure()
    deadline = time.process_time() + 0.05
    while time.process_time() < deadline:  # burn CPU: "deciding"
        pass
    stage.move_to(2.0, 2.0)
    trace = stage.finish()
    assert trace.compute_s[1] >= 0.04
    assert trace.compute_s[0] < trace.compute_s[1]
    assert trace.total_compute_s >= trace.compute_s[1]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -1e-9])
def test_impossible_power_is_a_stage_fault(bad: float) -> None:
    stage = TracingStage(_ListStage([bad]))
    with pytest.raises(StageFaultError, match="expected a finite value >= 0"):
        stage.measure()


def test_clip_v() -> None:
    assert clip_v(-3.0, (0.0, 120.0)) == 0.0
    assert clip_v(121.0, (0.0, 120.0)) == 120.0
    assert clip_v(60.5, (0.0, 120.0)) == 60.5
