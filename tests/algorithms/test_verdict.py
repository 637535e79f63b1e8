"""Verdicts from an aligner's own readings: constructed stages and hand-made traces."""

from __future__ import annotations

import math

import pytest

from algorithms.base import REGISTRY, make_aligner
from algorithms.stage import Trace
from algorithms.verdict import Verdict, assess, measured_positions_v, stroke_edge
from tests.algorithms.conftest import GaussianStage, Lobe

BOUNDS_V = (0.0, 120.0)
SINGLE = [name for name in REGISTRY.of_kind("single") if not REGISTRY[name].expensive]


class PlateauStage(GaussianStage):
    """A Gaussian whose top is cut flat at ``cap`` of its peak (a saturated detector)."""

    def __init__(self, cap: float = 0.5) -> None:
        super().__init__([Lobe(60.0, 60.0, sigma_v=25.0)])
        self.cap_w = cap * self.lobes[0].peak_w

    def true_power_w(self, x_v: float, y_v: float) -> float:
        return min(super().true_power_w(x_v, y_v), self.cap_w)


def dark_stage(seed: int = 0) -> GaussianStage:
    """No light in the stroke: a 1 nW floor (a lobe wider than the window) scattering by 20 %."""
    return GaussianStage([Lobe(60.0, 60.0, sigma_v=1e6, peak_w=1e-9),
                          Lobe(400.0, 400.0, sigma_v=10.0)], noise_w=2e-10, seed=seed)


def trace_of(points: list[tuple[float, float, float]], final_v: tuple[float, float]) -> Trace:
    """A trace measuring each ``(x, y, power)`` after a move there, ending at ``final_v``."""
    trace = Trace()
    for i, (x, y, p) in enumerate(points):
        trace.moves_v.append((x, y))
        trace.powers_w.append(p)
        trace.measured_at.append(i)
    trace.moves_v.append(final_v)
    return trace


@pytest.mark.parametrize("name", SINGLE)
def test_a_clean_gaussian_gives_ok(name: str, gaussian_stage_factory) -> None:
    trace = make_aligner(name).run(gaussian_stage_factory(55.0, 70.0), seed=0)
    assert trace.verdict is not None
    assert trace.verdict.verdict == "ok", trace.verdict
    assert not trace.verdict.at_stroke_edge


@pytest.mark.parametrize("name", SINGLE)
def test_a_dark_card_gives_no_light(name: str) -> None:
    trace = make_aligner(name).run(dark_stage(), seed=0)
    assert trace.verdict.verdict == "no_light"


@pytest.mark.parametrize("name", ["fix_grad", "peak_fit", "ref_coarse_fine"])
def test_a_plateau_gives_suspect(name: str) -> None:
    trace = make_aligner(name).run(PlateauStage(), seed=0)
    assert trace.verdict.verdict == "suspect"
    assert trace.verdict.reason == "flat_top"


def test_a_brighter_lobe_elsewhere_gives_suspect() -> None:
    points = [(20.0, 20.0, 5e-5), (90.0, 90.0, 1e-5), (92.0, 90.0, 0.9e-5), (88.0, 90.0, 0.9e-5)]
    verdict = assess(trace_of(points, (90.0, 90.0)), BOUNDS_V)
    assert verdict == Verdict("suspect", "brighter_reading_elsewhere")


def test_a_brighter_neighbour_gives_not_local_max() -> None:
    points = [(20.0, 20.0, 1e-7), (60.0, 60.0, 4e-5), (64.0, 60.0, 5e-5)]
    assert assess(trace_of(points, (60.0, 60.0)), BOUNDS_V).reason == "not_local_max"


def test_readings_within_tolerance_of_the_final_one_are_ok() -> None:
    points = [(20.0, 20.0, 1e-7), (60.0, 60.0, 4.9e-5), (64.0, 60.0, 5e-5), (56.0, 60.0, 4e-5)]
    assert assess(trace_of(points, (60.0, 60.0)), BOUNDS_V).verdict == "ok"


def test_a_caller_reason_makes_a_lit_run_suspect() -> None:
    points = [(20.0, 20.0, 1e-7), (60.0, 60.0, 5e-5)]
    verdict = assess(trace_of(points, (60.0, 60.0)), BOUNDS_V, reason="budget_exhausted")
    assert (verdict.verdict, verdict.reason) == ("suspect", "budget_exhausted")


def test_no_reading_or_all_equal_readings_are_no_light() -> None:
    assert assess(Trace(), BOUNDS_V).verdict == "no_light"
    flat = [(x, 10.0, 2e-9) for x in (0.0, 40.0, 80.0, 120.0)]
    assert assess(trace_of(flat, (40.0, 10.0)), BOUNDS_V).verdict == "no_light"


def test_stroke_edge_suggests_the_recentring_coarse_move() -> None:
    assert stroke_edge((120.0, 60.0), BOUNDS_V) == (True, 7.5, 0.0)
    assert stroke_edge((0.2, 119.8), BOUNDS_V) == (
        True, pytest.approx(-7.475), pytest.approx(7.475)
    )
    assert stroke_edge((60.0, 1.0), BOUNDS_V) == (False, 0.0, 0.0)


def test_an_optimum_beyond_the_stroke_is_flagged_on_the_edge(gaussian_stage_factory) -> None:
    trace = make_aligner("fix_grad").run(gaussian_stage_factory(140.0, 60.0, sigma_v=30.0))
    assert trace.verdict.at_stroke_edge
    assert trace.verdict.coarse_move_x_um == pytest.approx(7.5, abs=0.1)
    assert trace.verdict.coarse_move_y_um == pytest.approx(0.0)


def test_measured_positions_follow_measured_at() -> None:
    trace = Trace(moves_v=[(1.0, 2.0), (3.0, 4.0)], powers_w=[1.0, 2.0, 3.0],
                  measured_at=[-1, 0, 1], start_v=(0.0, 0.0))
    positions = measured_positions_v(trace.moves_v, trace.measured_at, trace.start_v)
    assert positions.tolist() == [[0.0, 0.0], [1.0, 2.0], [3.0, 4.0]]
    assert math.isclose(float(positions.sum()), 10.0)


@pytest.mark.parametrize("name", ["fix_grad", "peak_fit", "robust_fit"])
def test_a_dim_die_four_times_its_floor_is_light(name: str) -> None:
    stage = GaussianStage([Lobe(60.0, 60.0, sigma_v=1e6, peak_w=1e-9),
                           Lobe(70.0, 50.0, sigma_v=20.0, peak_w=3e-9)])
    assert make_aligner(name).run(stage, seed=0).verdict.verdict != "no_light"
