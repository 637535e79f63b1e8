"""The Cross aligner follows paper Algorithm 3; the seed cross-scan keeps its contract."""

from __future__ import annotations

import numpy as np
import pytest

from algorithms.base import make_aligner
from algorithms.cross import (
    PAPER_SEED_GRID_V,
    CrossSeedParams,
    seed_cross_scan,
    set_display_order,
)
from algorithms.errors import ConfigError
from algorithms.stage import RESOLUTION_V, best_of

GRID_4V = [4.0 * i for i in range(31)]


def _close(moves: list[tuple[float, float]], expected: list[tuple[float, float]]) -> bool:
    """Whether two move lists agree to the stage resolution."""
    return len(moves) == len(expected) and np.allclose(
        np.asarray(moves), np.asarray(expected), rtol=0.0, atol=RESOLUTION_V
    )


def test_cross_coarse_sweeps_then_fine_sweeps(gaussian_stage_factory) -> None:
    aligner = make_aligner("cross")
    trace = aligner.run(gaussian_stage_factory(x0_v=37.0, y0_v=83.0))
    moves = trace.moves_v
    assert trace.steps == 80 == aligner.max_steps()
    assert _close(moves[:31], [(x, 60.0) for x in GRID_4V])
    assert _close(moves[31:62], [(36.0, y) for y in GRID_4V])  # x_max = 36
    # fine X around x_max at y_max = 84, then fine Y around y_max at x_fine = 37
    assert _close(moves[62:71], [(36.0 + d, 84.0) for d in range(-4, 5)])
    assert _close(moves[71:80], [(37.0, 84.0 + d) for d in range(-4, 5)])
    assert trace.final_v == pytest.approx((37.0, 83.0))


def test_cross_corner_peak_skips_out_of_bounds_fine_points(gaussian_stage_factory) -> None:
    # coarse maximum (0, 120): fine X keeps 0..4 V, fine Y keeps 116..120 V
    trace = make_aligner("cross").run(gaussian_stage_factory(x0_v=1.0, y0_v=119.0))
    assert trace.steps == 31 + 31 + 5 + 5
    assert trace.final_v == pytest.approx((1.0, 119.0))


@pytest.mark.parametrize("peak_v", [(0.0, 0.0), (120.0, 3.0), (60.0, 60.0), (118.5, 117.0)])
def test_cross_never_exceeds_80_steps(gaussian_stage_factory, peak_v) -> None:
    trace = make_aligner("cross").run(gaussian_stage_factory(*peak_v))
    assert trace.steps <= 80
    assert max(trace.powers_w) == trace.powers_w[trace.moves_v.index(trace.final_v)]


def test_cross_answer_is_the_best_of_all_measurements(gaussian_stage_factory) -> None:
    # a narrow peak off the Y=60 line: the fine Y sweep must not lose the coarse best
    stage = gaussian_stage_factory(x0_v=61.0, y0_v=61.0, sigma_v=1.5)
    trace = make_aligner("cross").run(stage)
    best = max(range(trace.steps), key=lambda i: trace.powers_w[i])
    assert trace.final_v == trace.moves_v[trace.measured_at[best]]


def test_cross_parameters_shape_the_scan(gaussian_stage_factory) -> None:
    aligner = make_aligner(
        "cross", {"coarse_step_v": 20.0, "line_y_v": 40.0, "fine_half_range_v": 2.0}
    )
    trace = aligner.run(gaussian_stage_factory(x0_v=60.0, y0_v=60.0))
    assert aligner.max_steps() == 7 + 7 + 5 + 5 == trace.steps
    assert _close(trace.moves_v[:7], [(x, 40.0) for x in PAPER_SEED_GRID_V])


def test_cross_rejects_bad_values() -> None:
    with pytest.raises(ConfigError, match=r"line_y_v=130"):
        make_aligner("cross", {"line_y_v": 130})
    with pytest.raises(ConfigError, match=r"fine_stride_v"):
        make_aligner("cross", {"fine_stride_v": 1.0})


def test_seed_cross_scan_is_13_points(gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(x0_v=80.0, y0_v=100.0)
    observations = seed_cross_scan(stage, CrossSeedParams())
    assert CrossSeedParams().seed_steps() == 13 == len(observations)
    assert [o[:2] for o in observations[:7]] == [(x, 60.0) for x in PAPER_SEED_GRID_V]
    assert [o[:2] for o in observations[7:]] == [
        (80.0, y) for y in PAPER_SEED_GRID_V if y != 60.0
    ]


def test_set_display_order_is_pythons_order_of_the_paper_set() -> None:
    assert set_display_order(PAPER_SEED_GRID_V) == (0.0, 80.0, 100.0, 20.0, 40.0, 120.0, 60.0)
    assert set_display_order(PAPER_SEED_GRID_V) == tuple({0.0, 20.0, 40.0, 60.0, 80.0, 100.0,
                                                           120.0})


def test_seed_x_sweep_in_set_display_order_keeps_the_y_sweep_ascending(
        gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(x0_v=80.0, y0_v=100.0)
    params = CrossSeedParams(seed_x_order="set_display")
    observations = seed_cross_scan(stage, params)
    assert [o[:2] for o in observations[:7]] == [
        (x, 60.0) for x in (0.0, 80.0, 100.0, 20.0, 40.0, 120.0, 60.0)]
    assert [o[:2] for o in observations[7:]] == [
        (80.0, y) for y in PAPER_SEED_GRID_V if y != 60.0
    ]
    assert best_of(observations)[:2] == (80.0, 100.0)


@pytest.mark.parametrize(("name", "order"), [
    ("local_bo", "set_display"), ("var_grad", "set_display"), ("fix_grad", "set_display"),
    ("cost_aware_bo", "listed"), ("peak_fit", "listed"),
])
def test_the_paper_seeded_aligners_default_to_the_set_display_order(name, order) -> None:
    assert make_aligner(name).params.seed_x_order == order


def test_seed_y_sweep_in_set_difference_order(gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(x0_v=80.0, y0_v=100.0)
    params = CrossSeedParams(seed_y_order="set_difference")
    observations = seed_cross_scan(stage, params)
    assert [o[:2] for o in observations[:7]] == [(x, 60.0) for x in PAPER_SEED_GRID_V]
    assert [o[:2] for o in observations[7:]] == [
        (80.0, y) for y in (0.0, 100.0, 40.0, 80.0, 20.0, 120.0)]
    assert len(observations) == params.seed_steps()


def test_local_bo_defaults_to_the_set_difference_y_sweep_the_gradients_do_not() -> None:
    assert make_aligner("local_bo").params.seed_y_order == "set_difference"
    for name in ("var_grad", "fix_grad", "cost_aware_bo", "peak_fit"):
        assert make_aligner(name).params.seed_y_order == "listed"
