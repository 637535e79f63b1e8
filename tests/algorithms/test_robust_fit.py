"""Robust-Fit: its own verdict, the recovery ladder's step bounds, the solver, the config."""

from __future__ import annotations

import math

import pytest

from algorithms.base import make_aligner
from algorithms.config import dump_config, parse_config
from algorithms.errors import ConfigError
from algorithms.robust_fit import (
    SECOND_HILL_STEPS,
    RobustFit,
    raster_search,
    ring_points_v,
    solver_search,
)
from algorithms.stage import Observation, TracingStage, sample
from tests.algorithms.conftest import GaussianStage, Lobe
from tests.algorithms.test_verdict import PlateauStage, dark_stage

#: Every rung and the lobe ring off: Robust-Fit walks Peak-Fit's path, point for point.
NO_LADDER = {"rung_solver_steps": 0, "rung_wide_steps": 0, "rung_raster_steps": 0,
             "lobe_probes": 0}


def test_a_clean_gaussian_is_ok_on_the_optimum(gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(55.0, 70.0)
    trace = make_aligner("robust_fit").run(stage, seed=0)
    assert trace.verdict.verdict == "ok"
    assert stage.accuracy() >= 0.99


def test_a_dark_card_is_no_light_without_climbing_the_ladder() -> None:
    trace = make_aligner("robust_fit").run(dark_stage(), seed=0)
    assert (trace.verdict.verdict, trace.verdict.rung) == ("no_light", "")


def test_without_rungs_the_path_is_peak_fits() -> None:
    stage_a, stage_b = PlateauStage(), PlateauStage()
    robust = make_aligner("robust_fit", {**NO_LADDER, "confirm_first": False}).run(stage_a)
    peak = make_aligner("peak_fit").run(stage_b)
    assert robust.moves_v == peak.moves_v
    assert robust.powers_w == peak.powers_w


@pytest.mark.parametrize("rungs", [
    {"rung_solver_steps": 6, "rung_wide_steps": 0, "rung_raster_steps": 0},
    {"rung_solver_steps": 0, "rung_wide_steps": 9, "rung_raster_steps": 0},
    {"rung_solver_steps": 0, "rung_wide_steps": 0, "rung_raster_steps": 10},
    {"rung_solver_steps": 5, "rung_wide_steps": 7, "rung_raster_steps": 16},
])
def test_the_ladder_takes_at_most_its_rungs_steps_on_a_plateau(rungs: dict) -> None:
    base = make_aligner("peak_fit").run(PlateauStage())
    aligner = make_aligner("robust_fit", {**rungs, "lobe_probes": 0})
    trace = aligner.run(PlateauStage())
    # The rungs, and one midpoint per second peak tested for another hill.
    bound = sum(aligner.params.rung_steps().values()) + SECOND_HILL_STEPS
    assert 0 < trace.steps - base.steps <= bound
    assert trace.steps <= aligner.max_steps()
    assert trace.verdict.verdict == "suspect"  # a plateau stays undetermined
    last = [name for name, steps in aligner.params.rung_steps().items() if steps][-1]
    assert trace.verdict.rung == last


def test_the_raster_rung_is_a_square_grid_bounded_by_its_steps() -> None:
    assert RobustFit.Params(rung_raster_steps=10).rung_steps()["raster"] == 9
    stage = TracingStage(GaussianStage([Lobe(60.0, 60.0)]))
    seen = [sample(stage, 60.0, 60.0)]
    assert raster_search(stage, seen, 5.0, 3) == 8  # the centre is already measured
    assert {(round(o[0]), round(o[1])) for o in seen} == {
        (x, y) for x in (55, 60, 65) for y in (55, 60, 65)}


@pytest.mark.parametrize("steps", [4, 9, 20])
def test_the_solver_measures_at_most_its_steps_inside_bounds(steps: int) -> None:
    stage = TracingStage(GaussianStage([Lobe(118.0, 3.0, sigma_v=15.0)]))
    seen = [sample(stage, 110.0, 10.0)]
    taken = solver_search(stage, seen, 6.0, 0.5, steps)
    assert 0 < taken <= steps and len(seen) == taken + 1
    assert all(0.0 <= o[0] <= 120.0 and 0.0 <= o[1] <= 120.0 for o in seen)
    assert max(o[2] for o in seen) > seen[0][2]  # it climbed


def test_the_solver_rung_recovers_a_stop_off_the_top() -> None:
    stage = TracingStage(GaussianStage([Lobe(64.0, 57.0, sigma_v=20.0)]))
    seen: list[Observation] = [sample(stage, 60.0, 60.0)]
    solver_search(stage, seen, 4.0, 0.25, 20)
    best = max(seen, key=lambda o: o[2])
    assert abs(best[0] - 64.0) < 1.0 and abs(best[1] - 57.0) < 1.0


def test_a_brighter_second_lobe_is_found_or_reported(gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(30.0, 60.0, sigma_v=12.0, peak_w=1e-5,
                                   lobes=(Lobe(95.0, 60.0, sigma_v=12.0, peak_w=5e-5),))
    trace = make_aligner("robust_fit").run(stage, seed=0)
    assert stage.accuracy() >= 0.95 or trace.verdict.verdict == "suspect"


def test_the_ladder_is_configurable_in_the_exported_yaml() -> None:
    params = {"rung_solver_steps": 8, "wide_radius_v": 20.0, "rung_raster_steps": 0}
    config = parse_config(dump_config("robust_fit", params))
    aligner = config.make_aligner()
    assert aligner.params == RobustFit.Params(**params)
    assert "rung_solver_steps: 8" in dump_config("robust_fit", params)


@pytest.mark.parametrize("bad", [{"rung_solver_steps": 2}, {"rung_wide_steps": 3},
                                 {"local_phase": "cobyqa", "max_fit_steps": 3}])
def test_solver_rungs_too_small_for_a_first_model_are_refused(bad: dict) -> None:
    with pytest.raises(ConfigError, match="must hold"):
        make_aligner("robust_fit", bad)


def test_the_cobyqa_local_phase_aligns_a_gaussian(gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(47.0, 71.0)
    trace = make_aligner("robust_fit", {"local_phase": "cobyqa"}).run(stage, seed=0)
    assert stage.accuracy() >= 0.99
    assert trace.verdict.verdict == "ok"


@pytest.mark.parametrize("steps", [4, 9])
def test_a_solver_started_off_the_readings_counts_its_start(steps: int) -> None:
    stage = TracingStage(GaussianStage([Lobe(70.0, 50.0, sigma_v=15.0)]))
    seen = [sample(stage, 60.0, 60.0)]
    taken = solver_search(stage, seen, 4.0, 0.5, steps, start=(72.0, 48.0))
    assert taken <= steps and len(seen) == taken + 1
    assert (round(seen[1][0]), round(seen[1][1])) == (72, 48)  # the start is measured first


def test_a_rippled_top_sends_the_solver_to_the_envelope_peak() -> None:
    class Rippled(GaussianStage):
        def true_power_w(self, x_v: float, y_v: float) -> float:
            ripple = 1.0 + 0.25 * math.cos(2.0 * math.pi * (x_v - 60.0) / 12.0)
            return super().true_power_w(x_v, y_v) * ripple

    stage = Rippled([Lobe(60.0, 60.0, sigma_v=25.0)])
    trace = make_aligner("robust_fit").run(stage, seed=0)
    assert stage.true_power_w(*trace.final_v) >= 0.95 * stage.true_power_w(60.0, 60.0)


def _wrong_lobe_stage() -> GaussianStage:
    """The cross lands on a dimmer lobe; the brighter one (60 V away, off the cross) is unseen."""
    return GaussianStage([Lobe(90.0, 95.0, sigma_v=17.0, peak_w=5e-5),
                          Lobe(45.0, 55.0, sigma_v=14.0, peak_w=3.5e-5)])


def test_peak_fit_and_robust_fit_without_the_ring_stay_on_the_dimmer_lobe() -> None:
    for name, params in (("peak_fit", {}), ("robust_fit", {"lobe_probes": 0})):
        stage = _wrong_lobe_stage()
        trace = make_aligner(name, params).run(stage, seed=0)
        assert stage.accuracy() < 0.75 and trace.verdict.verdict == "ok"  # undetected


def test_the_lobe_ring_reports_a_brighter_lobe_suspect_when_it_may_not_climb() -> None:
    stage = _wrong_lobe_stage()
    trace = make_aligner("robust_fit", {"rung_lobe_steps": 0}).run(stage, seed=0)
    assert (trace.verdict.verdict, trace.verdict.reason) == ("suspect", "second_lobe")
    assert stage.accuracy() < 0.95  # the best probe, on the brighter lobe's flank


def test_the_lobe_ring_finds_and_climbs_the_brighter_lobe() -> None:
    stage = _wrong_lobe_stage()
    trace = make_aligner("robust_fit").run(stage, seed=0)
    assert (trace.verdict.verdict, trace.verdict.rung) == ("ok", "lobe")
    assert stage.accuracy() >= 0.99


def test_the_flank_of_a_wide_peak_is_not_taken_for_a_lobe() -> None:
    stage = GaussianStage([Lobe(60.0, 60.0, sigma_v=40.0)])  # ring probes read ~46 %
    trace = make_aligner("robust_fit").run(stage, seed=0)
    assert (trace.verdict.verdict, trace.verdict.rung) == ("ok", "")
    assert stage.accuracy() >= 0.99


@pytest.mark.parametrize("params", [{}, {"lobe_probes": 12, "rung_lobe_steps": 5},
                                    {"lobe_probes": 5, "rung_lobe_steps": 0}])
def test_the_lobe_check_takes_at_most_its_steps(params: dict) -> None:
    without = make_aligner("robust_fit", {**params, "lobe_probes": 0})
    base = without.run(_wrong_lobe_stage())
    aligner = make_aligner("robust_fit", params)
    trace = aligner.run(_wrong_lobe_stage())
    assert 0 < trace.steps - base.steps <= aligner.params.lobe_steps()
    assert trace.steps <= aligner.max_steps()
    assert aligner.params.lobe_steps() == 2 * aligner.params.lobe_probes + (
        aligner.params.rung_lobe_steps)


def test_ring_points_are_in_bounds_and_skip_measured_directions() -> None:
    seen: list[Observation] = [(60.0, 60.0, 1.0), (110.0, 60.0, 0.5)]
    points = ring_points_v((60.0, 60.0), 50.0, 8, (0.0, 120.0), seen, 12.5)
    assert len(points) == 7  # the +x probe lies on a reading
    assert all(0.0 <= x <= 120.0 and 0.0 <= y <= 120.0 for x, y in points)
    assert (10.0, 60.0) in [(round(x, 6), round(y, 6)) for x, y in points]


def test_open_sides_are_measured_once_at_the_confirm_step() -> None:
    aligner = make_aligner("robust_fit")
    stage = TracingStage(GaussianStage([Lobe(60.0, 60.0)]))
    seen = [sample(stage, 60.0, 60.0), sample(stage, 64.0, 60.0)]
    assert aligner._close_sides(stage, seen) == 3  # +x is covered
    assert {(round(o[0]), round(o[1])) for o in seen[2:]} == {(56, 60), (60, 64), (60, 56)}
    assert aligner._close_sides(stage, seen) == 0


def test_a_second_peak_is_another_hill_only_past_a_dimmer_midpoint() -> None:
    two = TracingStage(GaussianStage([Lobe(30.0, 60.0, sigma_v=10.0),
                                      Lobe(90.0, 60.0, sigma_v=10.0, peak_w=4e-5)]))
    seen = [sample(two, 30.0, 60.0)]
    assert RobustFit._other_hill(two, seen, (30.0, 60.0), sample(two, 90.0, 60.0))
    assert len(seen) == 2  # the midpoint was measured once
    wide = TracingStage(GaussianStage([Lobe(30.0, 60.0, sigma_v=40.0)]))
    seen = [sample(wide, 30.0, 60.0)]
    assert not RobustFit._other_hill(wide, seen, (30.0, 60.0), sample(wide, 90.0, 60.0))


def test_a_ring_midpoint_brighter_than_the_peak_found_is_returned_for_a_climb() -> None:
    stage = TracingStage(GaussianStage([Lobe(86.5, 60.0, sigma_v=12.0)]))
    seen: list[Observation] = [(60.0, 60.0, 1e-5)]  # the peak found, dimmer than the lobe
    probe = make_aligner("robust_fit")._lobe_probe(stage, seen)
    assert probe is not None and probe[2] > 1e-5
    assert abs(probe[0] - 86.5) < 0.2 and abs(probe[1] - 60.0) < 0.2  # the +x midpoint
