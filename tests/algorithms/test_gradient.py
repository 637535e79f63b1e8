"""Var-Grad and Fix-Grad follow paper Algorithms 6 and 7 on hand-checkable cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from algorithms.base import make_aligner
from algorithms.cross import PAPER_SEED_GRID_V
from algorithms.errors import ConfigError
from algorithms.stage import RESOLUTION_V

#: The paper's X sweep order: Python's iteration order of the set {0, 20, ..., 120}.
PAPER_X_SWEEP_V = (0.0, 80.0, 100.0, 20.0, 40.0, 120.0, 60.0)
SEED_MOVES = [(x, 60.0) for x in PAPER_X_SWEEP_V] + [
    (60.0, y) for y in PAPER_SEED_GRID_V if y != 60.0
]


def _close(moves: list[tuple[float, float]], expected: list[tuple[float, float]]) -> bool:
    """Whether two move lists agree to the stage resolution."""
    return len(moves) == len(expected) and np.allclose(
        np.asarray(moves), np.asarray(expected), rtol=0.0, atol=RESOLUTION_V
    )


def _cardinal(x: float, y: float, d: float) -> list[tuple[float, float]]:
    return [(x + d, y), (x - d, y), (x, y + d), (x, y - d)]


# ---------------------------------------------------------------- Var-Grad


def test_var_grad_on_the_peak_converges_in_one_iteration(gaussian_stage) -> None:
    aligner = make_aligner("var_grad")
    trace = aligner.run(gaussian_stage)
    assert trace.steps == 13 + 1 + 4
    assert _close(trace.moves_v[:13], SEED_MOVES)
    assert _close(trace.moves_v[13:18], [(60.0, 60.0), *_cardinal(60.0, 60.0, 2.0)])
    assert trace.final_v == pytest.approx((60.0, 60.0))
    assert aligner.max_steps() == 13 + 1 + 40


def test_var_grad_first_update_is_alpha_times_the_central_difference(
    gaussian_stage_factory,
) -> None:
    stage = gaussian_stage_factory(x0_v=64.0, y0_v=60.0)
    trace = make_aligner("var_grad").run(stage)
    p0 = stage.true_power_w(60.0, 60.0)
    slope = (stage.true_power_w(62.0, 60.0) - stage.true_power_w(58.0, 60.0)) / 4.0
    x1 = 60.0 + 250.0 / p0 * slope  # dy = 0 by symmetry
    assert x1 - 60.0 > 0.5  # not converged after iteration 1
    assert _close(trace.moves_v[18:22], _cardinal(x1, 60.0, 2.0))
    assert stage.accuracy() >= 0.999


def test_var_grad_adapt_alpha_uses_the_neighbour_mean(gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(x0_v=64.0, y0_v=60.0)
    trace = make_aligner("var_grad", {"adapt_alpha": True}).run(stage)
    powers = [stage.true_power_w(x, y) for x, y in _cardinal(60.0, 60.0, 2.0)]
    slope = (powers[0] - powers[1]) / 4.0
    x1 = 60.0 + 250.0 / (sum(powers) / 4.0) * slope
    assert _close(trace.moves_v[18:22], _cardinal(x1, 60.0, 2.0))


def test_var_grad_iteration_cap_and_start_remeasure(gaussian_stage_factory) -> None:
    stage_params = {"x0_v": 70.0, "y0_v": 50.0}
    capped = make_aligner("var_grad", {"max_iterations": 3, "converge_tol_v": 1e-9})
    assert capped.run(gaussian_stage_factory(**stage_params)).steps == 13 + 1 + 12
    no_remeasure = make_aligner(
        "var_grad", {"max_iterations": 3, "converge_tol_v": 1e-9, "remeasure_start": False}
    )
    trace = no_remeasure.run(gaussian_stage_factory(**stage_params))
    assert trace.steps == 13 + 12 == no_remeasure.max_steps()


def test_var_grad_ends_at_the_best_observation(gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(x0_v=47.0, y0_v=71.0)
    trace = make_aligner("var_grad").run(stage)
    best = max(range(trace.steps), key=lambda i: trace.powers_w[i])
    assert trace.final_v == trace.moves_v[trace.measured_at[best]]


def test_var_grad_stops_when_pushed_against_a_bound(gaussian_stage_factory) -> None:
    # the peak lies beyond the window: the update is clipped, the climb stops
    trace = make_aligner("var_grad").run(gaussian_stage_factory(x0_v=130.0, y0_v=60.0))
    assert trace.steps < make_aligner("var_grad").max_steps()
    assert trace.final_v[0] == pytest.approx(120.0)


def test_var_grad_reuse_skips_the_start_remeasure(gaussian_stage) -> None:
    trace = make_aligner("var_grad", {"reuse_measurements": True}).run(gaussian_stage)
    assert trace.steps == 13 + 4


# ---------------------------------------------------------------- Fix-Grad


def test_fix_grad_on_the_peak_halves_three_times(gaussian_stage) -> None:
    trace = make_aligner("fix_grad").run(gaussian_stage)
    expected = [*SEED_MOVES, (60.0, 60.0)]
    for d in (4.0, 2.0, 1.0):
        expected += _cardinal(60.0, 60.0, d)
    assert trace.steps == 13 + 1 + 12
    assert _close(trace.moves_v[:-1], expected)
    assert trace.final_v == pytest.approx((60.0, 60.0))


def test_fix_grad_moves_to_an_improving_neighbour(gaussian_stage_factory) -> None:
    trace = make_aligner("fix_grad").run(gaussian_stage_factory(x0_v=64.0, y0_v=60.0))
    expected = [*SEED_MOVES, (60.0, 60.0), *_cardinal(60.0, 60.0, 4.0)]
    for d in (4.0, 2.0, 1.0):
        expected += _cardinal(64.0, 60.0, d)
    assert _close(trace.moves_v[:-1], expected)
    assert trace.steps == 13 + 1 + 16
    assert trace.final_v == pytest.approx((64.0, 60.0))


@pytest.mark.parametrize(("mode", "per_iteration"), [("skip", 2), ("clip", 4)])
def test_fix_grad_out_of_bounds_neighbours(gaussian_stage_factory, mode, per_iteration) -> None:
    stage = gaussian_stage_factory(x0_v=120.0, y0_v=120.0)
    trace = make_aligner("fix_grad", {"out_of_bounds": mode}).run(stage)
    assert trace.steps == 13 + 1 + 3 * per_iteration
    assert all(0.0 <= x <= 120.0 and 0.0 <= y <= 120.0 for x, y in trace.moves_v)
    assert trace.final_v == pytest.approx((120.0, 120.0))


def test_fix_grad_step_reduction_and_minimum_are_parameters(gaussian_stage) -> None:
    aligner = make_aligner(
        "fix_grad", {"initial_step_v": 9.0, "min_step_v": 1.0, "step_reduction": 1.0 / 3.0}
    )
    trace = aligner.run(gaussian_stage)
    tried = [trace.moves_v[i][0] - 60.0 for i in (14, 18, 22)]
    assert tried == pytest.approx([9.0, 3.0, 1.0])
    assert trace.steps == 13 + 1 + 12


def test_fix_grad_reuse_measurements_saves_revisits(gaussian_stage_factory) -> None:
    paper = make_aligner("fix_grad").run(gaussian_stage_factory(x0_v=71.0, y0_v=45.0))
    reuse = make_aligner("fix_grad", {"reuse_measurements": True}).run(
        gaussian_stage_factory(x0_v=71.0, y0_v=45.0)
    )
    assert reuse.final_v == paper.final_v
    assert reuse.steps < paper.steps
    assert len(set(reuse.moves_v[:-1])) == len(reuse.moves_v) - 1  # no point twice


def test_fix_grad_max_steps_bounds_the_iteration_cap(gaussian_stage_factory) -> None:
    aligner = make_aligner("fix_grad", {"max_iterations": 2})
    trace = aligner.run(gaussian_stage_factory(x0_v=71.0, y0_v=45.0))
    assert trace.steps == aligner.max_steps() == 13 + 1 + 8


# ---------------------------------------------------------------- validation


def test_min_step_above_initial_step_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"min_step_v=8\.0, initial_step_v=4\.0"):
        make_aligner("fix_grad", {"min_step_v": 8, "initial_step_v": 4})


@pytest.mark.parametrize(
    ("name", "params", "pattern"),
    [
        ("var_grad", {"h_v": -1.0}, r"h_v=-1\.0"),
        ("var_grad", {"k_v2": 0}, r"k_v2=0"),
        ("var_grad", {"max_iterations": 0}, r"max_iterations=0"),
        ("fix_grad", {"step_reduction": 1.5}, r"step_reduction=1\.5"),
        ("fix_grad", {"out_of_bounds": "wrap"}, r"out_of_bounds='wrap'"),
        ("fix_grad", {"seed_grid_v": (0.0, 150.0)}, r"seed_grid_v"),
        ("var_grad", {"alpha": 3.0}, r"alpha=3\.0"),
    ],
)
def test_bad_parameters_name_field_and_value(name, params, pattern) -> None:
    with pytest.raises(ConfigError, match=pattern):
        make_aligner(name, params)


def test_gradient_defaults_are_the_papers() -> None:
    var, fix = make_aligner("var_grad").params, make_aligner("fix_grad").params
    assert (var.k_v2, var.h_v, var.max_iterations, var.converge_tol_v) == (250.0, 2.0, 10, 0.5)
    assert math.isclose(var.power_floor_w, 1e-12)
    assert (fix.initial_step_v, fix.min_step_v, fix.step_reduction) == (4.0, 1.0, 0.5)
    assert var.seed_grid_v == fix.seed_grid_v == PAPER_SEED_GRID_V
