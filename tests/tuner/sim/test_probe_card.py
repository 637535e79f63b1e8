"""Tests of tuner.sim.probe_card.SimulatedStage."""

from __future__ import annotations

import math
from dataclasses import replace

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


# --- piezo physics ----------------------------------------------------------

SCRIPT_V = [(10.0, 20.0), (80.0, 40.0), (79.5, 40.0), (80.0, 39.992), (0.0, 120.0), (55.5, 33.3)]


def test_ideal_physics_is_bit_identical_to_no_physics() -> None:
    from algorithms.base import make_aligner
    from tuner.eval.regimes import REGIMES

    noise = MeterNoise(relative=0.02, absolute_w=1e-7)
    plain = SimulatedStage(bump_scenario(), noise=noise, seed=3)
    ideal = SimulatedStage(bump_scenario(), noise=noise, seed=3, physics="ideal",
                           motion=REGIMES["HS-H"].motion)
    assert ideal.card is None and type(ideal).measure is SimulatedStage.measure
    assert "measure" not in vars(ideal) and "move_to" not in vars(ideal)
    for x_v, y_v in SCRIPT_V:
        plain.move_to(x_v, y_v)
        ideal.move_to(x_v, y_v)
        assert plain.measure() == ideal.measure()
        assert plain.position_v == ideal.position_v == ideal.actual_position_v
        assert ideal.true_power_at_actual_w() == plain.true_power_w(*plain.position_v)
    for name in ("fix_grad", "cross"):
        runs = [make_aligner(name).run(SimulatedStage(bump_scenario(), physics=p), seed=0)
                for p in (None, "ideal")]
        assert runs[0].moves_v == runs[1].moves_v and runs[0].powers_w == runs[1].powers_w


def test_physical_stage_reads_power_where_the_flexure_is() -> None:
    from algorithms.motion import MotionModel
    from tuner.sim.physics import IDEAL

    creep = IDEAL.model_copy(update={"name": "creep", "creep_gamma": 0.02})
    with pytest.raises(ValueError, match="motion model"):
        SimulatedStage(plane_scenario(), physics=creep)
    stage = SimulatedStage(plane_scenario(), physics=creep, motion=MotionModel(10.0, 0.01))
    traced = TracingStage(stage)
    sample(traced, 50.0, 50.0)  # read 0.01 s after the step: factor 0.98
    assert stage.position_v == (50.0, 50.0)
    assert stage.actual_position_v == pytest.approx((49.0, 49.0))
    assert traced.finish().moves_v == [(50.0, 50.0)]  # the trace keeps the commanded move
    assert stage.measure() == pytest.approx(truth(49.0, 49.0))
    assert stage.true_power_at_actual_w() == pytest.approx(truth(49.0, 49.0))


def test_realistic_physics_distorts_an_aligner_run_per_strategy() -> None:
    from algorithms.base import make_aligner
    from tuner.eval.regimes import REGIMES

    finals = {}
    for name in ("HS-H", "HS-NH", "HS-A"):
        stage = SimulatedStage(bump_scenario(), physics="realistic", motion=REGIMES[name].motion)
        trace = make_aligner("fix_grad").run(stage, seed=0)
        assert trace.final_v == stage.position_v
        finals[name] = stage.actual_position_v
        assert finals[name] != stage.position_v  # creep, model error: never exact
        assert math.dist(finals[name], stage.position_v) < 1.0
    assert len(set(finals.values())) == 3
    # A short approach leaves the memory of the scan's descent from 120 V: volts off.
    short = replace(REGIMES["HS-A"], margin_v=12.0)
    stage = SimulatedStage(bump_scenario(), physics="realistic", motion=short.motion)
    make_aligner("fix_grad").run(stage, seed=0)
    assert math.dist(stage.actual_position_v, stage.position_v) > 5.0
