"""Ref-Coarse and Ref-Coarse+Fine follow paper Algorithms 1 and 2."""

from __future__ import annotations

import numpy as np
import pytest

from algorithms.base import make_aligner
from algorithms.errors import ConfigError
from algorithms.raster import axis_grid_v, in_bounds, symmetric_offsets_v
from algorithms.stage import RESOLUTION_V

PAPER_GRID_4V = [4.0 * i for i in range(31)]


def _close(moves: list[tuple[float, float]], expected: list[tuple[float, float]]) -> bool:
    """Whether two move lists agree to the stage resolution."""
    return len(moves) == len(expected) and np.allclose(
        np.asarray(moves), np.asarray(expected), rtol=0.0, atol=RESOLUTION_V
    )


def test_axis_grid_includes_both_ends_without_drift() -> None:
    assert axis_grid_v(0.0, 120.0, 4.0) == PAPER_GRID_4V
    assert len(axis_grid_v(0.0, 120.0, 6.0)) == 21
    assert axis_grid_v(0.0, 10.0, 4.0) == [0.0, 4.0, 8.0]
    assert symmetric_offsets_v(6.0, 1.0) == [float(i) for i in range(-6, 7)]
    assert symmetric_offsets_v(4.5, 2.0) == [-4.0, -2.0, 0.0, 2.0, 4.0]


def test_in_bounds_tolerates_rounding_past_the_end_only() -> None:
    assert in_bounds(116.00000000000001 + 4.0, (0.0, 120.0))
    assert not in_bounds(120.01, (0.0, 120.0))
    assert not in_bounds(-1.0, (0.0, 120.0))


def test_ref_coarse_measures_961_points_x_outer_y_inner(gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(x0_v=37.0, y0_v=83.0)
    aligner = make_aligner("ref_coarse")
    trace = aligner.run(stage)
    assert trace.steps == 961 == aligner.max_steps()
    expected = [(x, y) for x in PAPER_GRID_4V for y in PAPER_GRID_4V]
    assert _close(trace.moves_v[:-1], expected)
    assert trace.final_v == pytest.approx((36.0, 84.0))  # the best grid point
    best = max(range(961), key=lambda i: trace.powers_w[i])
    assert trace.final_v == trace.moves_v[best]


def test_ref_coarse_step_is_a_parameter(gaussian_stage_factory) -> None:
    aligner = make_aligner("ref_coarse", {"step_v": 40.0})
    trace = aligner.run(gaussian_stage_factory(x0_v=80.0, y0_v=40.0))
    assert trace.steps == 16 == aligner.max_steps()
    assert trace.final_v == pytest.approx((80.0, 40.0))


def test_ref_coarse_fine_full_fine_grid_inside_the_window(gaussian_stage_factory) -> None:
    aligner = make_aligner("ref_coarse_fine")
    trace = aligner.run(gaussian_stage_factory(x0_v=35.0, y0_v=80.0))
    assert trace.steps == 441 + 169 == aligner.max_steps()
    # coarse maximum on the 6 V grid is (36, 78); the fine grid is +-6 V at 1 V
    fine = [(36.0 + dx, 78.0 + dy) for dx in range(-6, 7) for dy in range(-6, 7)]
    assert _close(trace.moves_v[441:-1], fine)
    assert trace.final_v == pytest.approx((35.0, 80.0))


@pytest.mark.parametrize(
    ("peak_v", "coarse_v"),
    [((1.0, 119.0), (0.0, 120.0)), ((119.0, 1.0), (120.0, 0.0)), ((2.0, 60.0), (0.0, 60.0))],
)
def test_ref_coarse_fine_skips_out_of_bounds_fine_points(
    gaussian_stage_factory, peak_v, coarse_v
) -> None:
    trace = make_aligner("ref_coarse_fine").run(gaussian_stage_factory(*peak_v))
    in_x = sum(0.0 <= coarse_v[0] + d <= 120.0 for d in range(-6, 7))
    in_y = sum(0.0 <= coarse_v[1] + d <= 120.0 for d in range(-6, 7))
    assert trace.steps == 441 + in_x * in_y
    assert all(0.0 <= x <= 120.0 and 0.0 <= y <= 120.0 for x, y in trace.moves_v)
    assert trace.final_v == pytest.approx(peak_v)


def test_corner_peak_costs_exactly_490_steps(gaussian_stage_factory) -> None:
    trace = make_aligner("ref_coarse_fine").run(gaussian_stage_factory(0.0, 0.0))
    assert trace.steps == 441 + 7 * 7


def test_scan_range_must_be_ordered() -> None:
    with pytest.raises(ConfigError, match=r"scan_min_v=80\.0, scan_max_v=40\.0"):
        make_aligner("ref_coarse", {"scan_min_v": 80.0, "scan_max_v": 40.0})


@pytest.mark.parametrize(
    ("name", "field"), [("ref_coarse", "step_v"), ("ref_coarse_fine", "fine_step_v")]
)
def test_non_positive_step_is_refused(name: str, field: str) -> None:
    with pytest.raises(ConfigError, match=rf"{field}=0"):
        make_aligner(name, {field: 0})
