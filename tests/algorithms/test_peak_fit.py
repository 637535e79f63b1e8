"""Peak-Fit: the log-quadratic fit, its trust checks, first light, planning, the harness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from algorithms.base import make_aligner
from algorithms.errors import ConfigError
from algorithms.motion import MotionModel
from algorithms.peak_fit import (
    PeakFit,
    centre_out,
    fit_is_trusted,
    fit_log_quadratic,
    grid_points_v,
    maximise_in_box,
)
from algorithms.planning import lowering_moves
from algorithms.stage import Observation
from tests.algorithms.conftest import GaussianStage, Lobe

RESET = MotionModel(slew_v_per_s=3317.0, settle_s=0.01503, hysteresis="reset")
BOUNDS = (0.0, 120.0)


def _rotated_gaussian_w(x, y, centre=(53.0, 67.0), sx=14.0, sy=8.0, angle_deg=30.0, peak=4e-5):
    t = math.radians(angle_deg)
    dx, dy = x - centre[0], y - centre[1]
    u, v = math.cos(t) * dx + math.sin(t) * dy, -math.sin(t) * dx + math.cos(t) * dy
    return peak * np.exp(-0.5 * (u**2 / sx**2 + v**2 / sy**2))


def test_the_fit_recovers_a_rotated_gaussians_centre_from_noisy_points() -> None:
    rng = np.random.default_rng(3)
    x = rng.uniform(35.0, 75.0, 40)
    y = rng.uniform(50.0, 85.0, 40)
    clean = _rotated_gaussian_w(x, y)
    noisy = clean * (1.0 + 0.01 * rng.standard_normal(40)) + 1e-9 * rng.standard_normal(40)
    observations = [Observation(a, b, max(p, 0.0)) for a, b, p in zip(x, y, noisy)]
    fit = fit_log_quadratic(observations, keep_fraction=0.05, scale_v=96.0)
    assert fit is not None
    assert fit_is_trusted(fit, max_cond=200.0, max_sigma_per_mode=4.0)
    assert np.hypot(*(fit.peak_v() - (53.0, 67.0))) < 0.2
    # Curvatures: -1/sigma^2 along the principal axes, in (1/96 V)^2 units.
    eig = np.sort(np.linalg.eigvalsh(fit.h))
    assert eig == pytest.approx(sorted([-(96.0 / 8.0) ** 2, -(96.0 / 14.0) ** 2]), rel=0.1)


def test_points_far_down_the_tails_do_not_move_the_fit() -> None:
    # A Gaussian core plus a heavy (non-Gaussian) pedestal far out: dropped by keep_fraction.
    xs, ys = np.meshgrid(np.linspace(40, 70, 5), np.linspace(50, 80, 5))
    core = [(a, b, float(_rotated_gaussian_w(a, b))) for a, b in zip(xs.ravel(), ys.ravel())]
    tails = [(a, 5.0, 3e-7) for a in (0.0, 30.0, 60.0, 90.0, 120.0)]
    obs = [Observation(*o) for o in core + tails]
    fit = fit_log_quadratic(obs, keep_fraction=0.05, scale_v=96.0)
    assert np.hypot(*(fit.peak_v() - (53.0, 67.0))) < 0.05


def test_a_collinear_set_gives_no_fit() -> None:
    # All points on one line: the design is rank deficient even without the cross term.
    obs = [Observation(x, 60.0, float(_rotated_gaussian_w(x, 60.0))) for x in range(30, 80, 5)]
    assert fit_log_quadratic(obs, keep_fraction=0.01, scale_v=96.0) is None


def test_a_bowl_or_a_flat_set_is_not_trusted() -> None:
    grid = [(x, y) for x in (40.0, 50.0, 60.0, 70.0) for y in (40.0, 50.0, 60.0, 70.0)]
    bowl = [Observation(x, y, 1e-6 * math.exp(((x - 55) ** 2 + (y - 55) ** 2) / 800.0))
            for x, y in grid]
    fit = fit_log_quadratic(bowl, keep_fraction=0.01, scale_v=96.0)
    assert fit is not None and not fit_is_trusted(fit, 200.0, 4.0)  # not negative definite
    flat = [Observation(x, y, 1e-6 * math.exp(-((x - 55) ** 2 + (y - 55) ** 2) / 2e7))
            for x, y in grid]
    fit = fit_log_quadratic(flat, keep_fraction=0.01, scale_v=96.0)
    assert fit is not None and not fit_is_trusted(fit, 200.0, 4.0)  # sigma far too wide
    ridge = [Observation(x, y, 1e-6 * math.exp(-(x - 55) ** 2 / 200.0 - (y - 55) ** 2 / 2e5))
             for x, y in grid]
    fit = fit_log_quadratic(ridge, keep_fraction=0.01, scale_v=96.0)
    assert fit is not None and not fit_is_trusted(fit, 200.0, 40.0)  # condition number 1000


def test_the_aligner_falls_back_to_the_compass_when_the_fit_is_ill_conditioned() -> None:
    # A saddle: a ridge along x = 70 V that rises (positive curvature) towards y = 0
    # and y = 120 V. The fit is not negative definite, so compass steps (axis moves of
    # stencil_per_mode * mode_diameter_v = 14.4 V, halving) walk onto the ridge.
    class Saddle(GaussianStage):
        def true_power_w(self, x_v: float, y_v: float) -> float:
            return 1e-5 * math.exp(-((x_v - 70.0) ** 2) / 200.0 + (y_v - 60.0) ** 2 / 5000.0)

        def max_power_w(self, grid_step_v: float = 0.25) -> float:
            return self.true_power_w(70.0, 120.0)

    stage = Saddle([])
    aligner = make_aligner("peak_fit")
    trace = aligner.run(stage)
    assert stage.accuracy() >= 0.95
    step_v = aligner.params.stencil_per_mode * aligner.params.mode_diameter_v
    moves = np.array(trace.moves_v)
    jumps = np.abs(np.diff(moves, axis=0))
    axis_moves = (jumps.min(axis=1) < 1e-6) & np.isclose(jumps.max(axis=1), step_v, atol=1e-3)
    assert axis_moves[13:].any()  # compass neighbours after the seed


def test_maximise_in_box_goes_to_the_edge_and_respects_the_trust_radius() -> None:
    # Isotropic Gaussian centred at (130, 60) V, fitted from points at x <= 100 V.
    obs = [Observation(x, y, 1e-5 * math.exp(-((x - 130) ** 2 + (y - 60) ** 2) / 450.0))
           for x in (70.0, 80.0, 90.0, 100.0) for y in (45.0, 60.0, 75.0)]
    fit = fit_log_quadratic(obs, keep_fraction=0.001, scale_v=96.0)
    assert fit.centre_v == (100.0, 60.0)
    target = maximise_in_box(fit, radius_v=100.0, bounds_v=BOUNDS)
    assert target == pytest.approx([120.0, 60.0], abs=1e-6)  # hand: the edge point nearest
    short = maximise_in_box(fit, radius_v=5.0, bounds_v=BOUNDS)
    assert short == pytest.approx([105.0, 60.0], abs=1e-6)


def test_first_light_grid_spacing_and_spiral() -> None:
    points = grid_points_v(14.4, BOUNDS)
    assert len(points) == 81  # ceil(120 / 14.4) = 9 per axis
    assert points[0] == pytest.approx((120 / 18, 120 / 18))
    spiral = centre_out(points, BOUNDS)
    assert spiral[0] == pytest.approx((60.0, 60.0))
    rings = [max(abs(x - 60), abs(y - 60)) for x, y in spiral]
    assert all(b >= a - 1e-9 for a, b in zip(rings, rings[1:]))


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("params", [{}, {"mode_diameter_v": 24.0}], ids=["default", "narrow"])
def test_narrow_mode_first_light_is_found(seed: int, params: dict) -> None:
    # Edge-coupler-like beam: Gaussian sigma 3.5 V (loopback of a 2.5-um mode), anywhere,
    # over a 1 nW dark floor (a very wide, faint lobe) with 20 pW meter noise.
    rng = np.random.default_rng(seed)
    x0, y0 = rng.uniform(8.0, 112.0, 2)
    beam = Lobe(float(x0), float(y0), sigma_v=3.5)
    stage = GaussianStage([beam, Lobe(60.0, 60.0, 1e6, 1e-9)], noise_w=2e-11, seed=seed)
    aligner = make_aligner("peak_fit", params)
    trace = aligner.run(stage)
    assert trace.steps <= aligner.max_steps()
    assert stage.accuracy() >= 0.95


def test_the_stencil_after_the_seed_costs_one_reset_under_hysteresis(
    gaussian_stage_factory,
) -> None:
    stage = gaussian_stage_factory(47.0, 71.0, sigma_v=17.0)
    trace = make_aligner("peak_fit", motion=RESET).run(stage)
    # Moves 13-15 are the stencil (after the 13-point seed, which ends at y = 120 V
    # above it). Hand count: entering needs one reset, a chain visit none, and the
    # return towards the centre at most one; the paper's order would need more.
    stencil = trace.moves_v[13:16]
    centre = (40.0, 80.0)  # the seed's best point: x line best at 40, y line best at 80
    assert lowering_moves([*stencil, centre], trace.moves_v[12]) <= 2
    assert stage.accuracy() >= 0.99


def test_without_a_motion_model_it_plans_as_compensated(gaussian_stage_factory) -> None:
    compensated = MotionModel(slew_v_per_s=3317.0, settle_s=0.01503)
    runs = [
        make_aligner("peak_fit", motion=m).run(gaussian_stage_factory(35.0, 80.0, sigma_v=17.0))
        for m in (None, compensated)
    ]
    assert runs[0].moves_v == runs[1].moves_v


def test_a_plain_gaussian_takes_few_measurements(gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(62.0, 57.0, sigma_v=17.0)
    trace = make_aligner("peak_fit").run(stage)
    assert trace.steps <= 20
    assert stage.accuracy() >= 0.999


def test_params_are_validated() -> None:
    with pytest.raises(ConfigError, match="narrow_mode_diameter_v"):
        PeakFit({"narrow_mode_diameter_v": 90.0, "cross_min_mode_v": 80.0})
    with pytest.raises(ConfigError, match="keep_fraction"):
        PeakFit({"keep_fraction": 1.5})
    assert PeakFit.regime_aware


def test_max_steps_bounds_both_first_light_paths() -> None:
    wide = PeakFit()
    assert wide.max_steps() == 13 + 81 + 40  # seed, fallback grid (24 V mode), fit budget
    narrow = PeakFit({"mode_diameter_v": 30.0})
    assert narrow.max_steps() == len(grid_points_v(18.0, BOUNDS)) + 40
