"""Tests of tuner.sim.probe_card.SimulatedStage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from algorithms.errors import StageLimitError
from algorithms.stage import RESOLUTION_V, Stage, TracingStage, best_of, sample
from tuner.sim.probe_card import MeterNoise, SimulatedStage
from tuner.sim.scenarios import Scenario


def plane_scenario() -> Scenario:
    """Ground truth p(ix, iy) = 1 + 2 ix + 3 iy + ix*iy (bilinear, so exact), in uW."""
    ix, iy = np.meshgrid(np.arange(121.0), np.arange(121.0), indexing="ij")
    grid_w = (1.0 + 2.0 * ix + 3.0 * iy + ix * iy) * 1e-6
    return Scenario("plane_x000_y000", "plane", 0, 0, grid_w, float(grid_w.max()), 120.0, 120.0)


def bump_scenario() -> Scenario:
    ix, iy = np.meshgrid(np.arange(121.0), np.arange(121.0), indexing="ij")
    grid_w = 1e-3 * np.exp(-((ix - 80) ** 2 + (iy - 40) ** 2) / (2 * 15.0**2))
    return Scenario("bump_x000_y000", "bump", 0, 0, grid_w, float(grid_w.max()), 80.0, 40.0)


def truth(x_v: float, y_v: float) -> float:
    return (1.0 + 2.0 * x_v + 3.0 * y_v + x_v * y_v) * 1e-6


def test_is_a_stage_and_starts_at_the_origin() -> None:
    stage = SimulatedStage(plane_scenario())
    assert isinstance(stage, Stage)
    assert stage.bounds_v == (0.0, 120.0)
    assert stage.position_v == (0.0, 0.0)
    assert stage.measure() == pytest.approx(1e-6)
    assert (stage.moves, stage.measurements) == (0, 1)


def test_positions_are_quantised_to_one_nanometre() -> None:
    stage = SimulatedStage(plane_scenario())
    stage.move_to(10.0037, 5.0)
    x_v, y_v = stage.position_v
    assert x_v == pytest.approx(10.0)  # 10.0037 V is 0.46 steps above 1250 * 0.008 V
    stage.move_to(10.0041, 59.9999)
    x_v, y_v = stage.position_v
    for value_v in (x_v, y_v):
        steps = value_v / RESOLUTION_V
        assert abs(steps - round(steps)) < 1e-9
    assert x_v == pytest.approx(10.008)
    assert y_v == pytest.approx(60.0)


@pytest.mark.parametrize(
    "target", [(120.0, 0.0), (0.0, 120.0), (120.0 + 5e-10, 0.0), (-5e-10, 0.0)]
)
def test_limits_are_inclusive(target) -> None:
    stage = SimulatedStage(plane_scenario())
    stage.move_to(*target)
    assert all(0.0 <= v <= 120.0 for v in stage.position_v)
    assert stage.measure() >= 0.0


@pytest.mark.parametrize(
    ("target", "text"),
    [((120.01, 0.0), "x=120.01"), ((0.0, -0.01), "y=-0.01"), ((math.nan, 1.0), "x=nan")],
)
def test_targets_outside_the_range_raise_and_do_not_move(target, text) -> None:
    stage = SimulatedStage(plane_scenario())
    stage.move_to(30.0, 40.0)
    with pytest.raises(StageLimitError, match=text) as info:
        stage.move_to(*target)
    assert "0.0-120.0 V" in str(info.value)
    assert stage.position_v == (30.0, 40.0)
    assert stage.moves == 1


@pytest.mark.parametrize(
    ("x_v", "y_v"),
    [(0.0, 0.0), (0.5, 0.25), (10.3, 7.9), (119.5, 119.75), (120.0, 120.0), (120.0, 3.2)],
)
def test_true_power_is_bilinear_in_each_cell(x_v, y_v) -> None:
    stage = SimulatedStage(plane_scenario())
    assert stage.true_power_w(x_v, y_v) == pytest.approx(truth(x_v, y_v), rel=1e-12)


def test_bilinear_against_hand_computed_corner_weights() -> None:
    grid_w = np.zeros((121, 121))
    grid_w[3, 4], grid_w[4, 4], grid_w[3, 5], grid_w[4, 5] = 1.0, 2.0, 4.0, 8.0
    stage = SimulatedStage(Scenario("hand", "hand", 0, 0, grid_w, 8.0, 4.0, 5.0))
    # (3.25, 4.5): 0.75*0.5*1 + 0.25*0.5*2 + 0.75*0.5*4 + 0.25*0.5*8 = 3.125
    assert stage.true_power_w(3.25, 4.5) == pytest.approx(3.125)
    assert stage.true_power_w(4.0, 5.0) == 8.0
    with pytest.raises(ValueError, match="120.5"):
        stage.true_power_w(120.5, 0.0)


def test_noise_only_in_measurements_and_reproducible_per_seed() -> None:
    noise = MeterNoise(relative=0.05, absolute_w=1e-6)

    def readings(seed: int) -> tuple[list[float], list[float]]:
        stage = SimulatedStage(bump_scenario(), noise=noise, seed=seed)
        measured, true = [], []
        for x_v in np.linspace(0, 120, 25):
            stage.move_to(x_v, 40.0)
            measured.append(stage.measure())
            true.append(stage.true_power_w(*stage.position_v))
        return measured, true

    first, true = readings(1)
    again, true_again = readings(1)
    other, _ = readings(2)
    assert first == again and true == true_again
    assert first != other
    assert all(m >= 0.0 for m in first)
    assert first != true
    clean = SimulatedStage(bump_scenario())
    clean.move_to(80.0, 40.0)
    assert clean.measure() == clean.true_power_w(80.0, 40.0) == pytest.approx(1e-3)


def test_noise_is_clipped_at_zero_and_validated() -> None:
    stage = SimulatedStage(bump_scenario(), noise=MeterNoise(absolute_w=1e-3), seed=0)
    readings = [stage.measure() for _ in range(200)]  # truth ~0 W at the origin
    assert min(readings) == 0.0 and max(readings) > 0.0
    with pytest.raises(ValueError, match="-0.1"):
        MeterNoise(relative=-0.1)


def test_tracing_stage_records_an_aligner_like_run() -> None:
    stage = TracingStage(SimulatedStage(bump_scenario()))
    observations = [sample(stage, x, 40.0) for x in (0.0, 40.0, 80.0, 120.0, 130.0)]
    best = best_of(observations)
    stage.move_to(best.x_v, best.y_v)
    trace = stage.finish()
    assert trace.steps == 5
    assert trace.moves_v[-1] == (80.0, 40.0)
    assert trace.moves_v[-2] == (120.0, 40.0)  # 130 V was clipped into range by sample()
    assert trace.start_v == (0.0, 0.0)
    assert trace.powers_w[2] == pytest.approx(1e-3)
    assert trace.measured_at == [0, 1, 2, 3, 4]
