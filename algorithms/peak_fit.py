"""Peak-Fit: first light, a log-quadratic (rotated 2-D Gaussian) fit, trust-region moves.

Beyond the paper. Near its peak the coupling is close to a Gaussian, so log
power is close to a quadratic with six unknowns; a model found from a dozen
points replaces most of a hill climb's measurements.

1. **First light.** For wide modes (``mode_diameter_v >= cross_min_mode_v``,
   grating couplers) the 7-point cross-scan seed (13 measurements). For narrow
   modes (edge couplers), or when the seed saw nothing above its floor, a
   square grid of spacing ``grid_spacing_per_mode * mode_diameter_v`` visited
   from the centre outwards (ring by ring; row by row, forward, when the motion
   model has hysteresis), stopping at the first reading that exceeds
   ``first_light_ratio`` times the floor (the median of the readings so far).
2. **Fit.** Weighted linear least squares of log power on
   ``1, u, v, u^2, uv, v^2`` (coordinates centred on the best point, scaled
   by the mode diameter), weight = power / best power, points below
   ``keep_fraction`` of the best dropped (far tails are not Gaussian).
3. **Trust region.** The model's maximum over the travel range and a disc of
   radius ``trust_radius`` around the best point; measure there; the radius
   grows after an improving step, shrinks after a failed one; refit.
4. **Stop** when the predicted gain is below ``gain_tol`` and the step below
   ``step_tol_v``, or the budget is spent.
5. **Fallback.** When the fit is ill-conditioned (too few points, rank
   deficient, Hessian not negative definite, tiny curvature, condition number
   too large) one compass iteration (Fix-Grad's four neighbours, step halved
   on failure) is taken instead; its points feed the next fit.
6. **Polish.** When the model missed its last predicted point by more than
   ``polish_mismatch`` or failed ``polish_failures`` times (ripple, skew), a
   short compass climb from ``polish_step_v`` ends the search.

With a :class:`~algorithms.hints.SearchHint`, first light is the hinted cross
(:func:`~algorithms.cross.seed_cross_scan`) for every mode size; when it sees
no light, step 1 follows as without a hint.

The run ends with a move to the best measured point. Batches (seed lines, the
stencil, the compass neighbours, the grid) are ordered by
:func:`~algorithms.planning.plan_order` under ``self.motion`` (regime aware);
without a motion model the card is assumed compensated.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from algorithms.base import Aligner, register
from algorithms.cross import CrossSeedParams, hinted_cross, seed_cross_scan
from algorithms.hints import SearchHint, found_light, hint_axis_v
from algorithms.planning import plan_order
from algorithms.quadratic_fit import (  # re-exported: Peak-Fit's fit lives there
    QuadraticFit,
    centre_out,
    fit_disagreement,
    fit_is_trusted,
    fit_log_quadratic,
    grid_points_v,
    maximise_in_box,
)
from algorithms.raster import in_bounds
from algorithms.stage import STAGE_MAX_V, STAGE_MIN_V, Observation, Stage, best_of, clip_v, sample

#: Smallest power (W) used as a floor estimate (a noiseless dark stage reads 0 W).
_MIN_FLOOR_W = 1e-15
#: Points closer than this (V) on both axes count as already measured.
_SAME_V = 0.05

__all__ = [
    "PeakFit", "PeakFitParams", "QuadraticFit", "centre_out", "fit_disagreement",
    "fit_is_trusted", "fit_log_quadratic", "grid_points_v", "maximise_in_box",
]


class PeakFitParams(CrossSeedParams):
    """Peak-Fit hyperparameters (beyond the paper; defaults sized for grating couplers)."""

    mode_diameter_v: float = Field(
        96.0, gt=0.0, le=240.0,
        description="Expected mode-field diameter (V) of the coupler (12 um x 8 V/um for GCs).",
    )
    cross_min_mode_v: float = Field(
        80.0, gt=0.0,
        description="Modes at least this wide (V) are found with the cross-scan seed.",
    )
    narrow_mode_diameter_v: float = Field(
        24.0, gt=0.0, le=240.0,
        description="Mode diameter (V) the fallback grid is sized for when the seed sees no light.",
    )
    grid_spacing_per_mode: float = Field(
        0.6, gt=0.05, le=2.0,
        description="First-light grid spacing as a fraction of the mode diameter.",
    )
    first_light_ratio: float = Field(
        20.0, gt=1.0,
        description="A reading this many times the floor estimate is first light.",
    )
    stencil_per_mode: float = Field(
        0.15, gt=0.0, le=1.0,
        description="Half-size of the diagonal stencil after first light, per mode diameter.",
    )
    min_floor_w: float = Field(
        1e-12, gt=0.0, le=1e-6,
        description="Smallest floor estimate (W): readings below it are never light.",
    )
    stencil: Literal["square", "chain"] = Field(
        "chain",
        description=(
            "Stencil after first light: the four diagonal corners, or three corners "
            "forming a chain (x and y non-decreasing: one reset in H regimes)."
        ),
    )
    keep_fraction: float = Field(
        0.05, gt=0.0, lt=1.0,
        description="Points below this fraction of the best power are left out of the fit.",
    )
    trust_radius_per_mode: float = Field(
        0.25, gt=0.0, le=2.0,
        description="Initial trust radius as a fraction of the mode diameter.",
    )
    trust_grow: float = Field(2.0, ge=1.0, le=10.0, description="Trust radius factor on success.")
    trust_shrink: float = Field(
        0.4, gt=0.0, lt=1.0, description="Trust radius factor after a failed step."
    )
    gain_tol: float = Field(
        0.01, gt=0.0,
        description="Stop when the predicted relative power gain is below this value.",
    )
    stop_on_gain_alone: bool = Field(
        False,
        description=(
            "Stop as soon as the predicted gain is below gain_tol (False: the step "
            "must also be below step_tol_v)."
        ),
    )
    step_tol_v: float = Field(
        1.0, gt=0.0, description="Stop when the predicted step (V) is below this value."
    )
    max_hessian_cond: float = Field(
        200.0, gt=1.0, description="Largest curvature ratio of a fit still trusted."
    )
    max_sigma_per_mode: float = Field(
        4.0, gt=0.0,
        description="Largest fitted Gaussian width (per mode diameter) still trusted.",
    )
    compass_grow: float = Field(
        1.0, ge=1.0, le=4.0,
        description="Fallback compass step factor after an improving iteration (1: fixed).",
    )
    compass_min_step_v: float = Field(
        2.0, gt=0.0, description="Compass steps (fallback and polish) stop below this size (V)."
    )
    polish_mismatch: float = Field(
        0.05, ge=0.0,
        description="Polish with the compass when the model missed its last point by more.",
    )
    polish_failures: int = Field(
        2, ge=1, le=1000,
        description="Polish with the compass after this many failed model steps.",
    )
    polish_step_v: float = Field(
        3.0, gt=0.0, description="First compass step (V) of the final polish."
    )
    max_fit_steps: int = Field(
        40, ge=1, le=1000, description="Cap on measurements after first light."
    )
    polish_residual: float = Field(
        0.1, gt=0.0,
        description=(
            "Polish with the compass when the converged fit misses a reading above "
            "half the best by more than this fraction (ripple, fringes)."
        ),
    )

    @model_validator(mode="after")
    def _consistent(self) -> PeakFitParams:
        if self.narrow_mode_diameter_v > self.cross_min_mode_v:
            raise ValueError(
                f"`narrow_mode_diameter_v <= cross_min_mode_v` must hold, got "
                f"(narrow_mode_diameter_v={self.narrow_mode_diameter_v}, "
                f"cross_min_mode_v={self.cross_min_mode_v})"
            )
        return self

    def uses_cross_seed(self) -> bool:
        """Whether first light starts with the cross-scan seed (wide modes)."""
        return self.mode_diameter_v >= self.cross_min_mode_v


@register
class PeakFit(Aligner):
    """Peak-Fit (beyond the paper): first light, log-quadratic fit, trust region.

    See the module docstring for the algorithm. Regime aware: batches are
    ordered by their cost under ``self.motion`` (resets avoided in H regimes).
    """

    name = "peak_fit"
    display_name = "Peak-Fit"
    regime_aware = True
    uses_hint = True
    Params = PeakFitParams

    # -- helpers ------------------------------------------------------------

    def _batch(
        self, stage: Stage, points: list[tuple[float, float]], centre_v: tuple[float, float]
    ) -> list[Observation]:
        """Measure a batch (clipped into bounds) in the cheapest order, ending near ``centre_v``."""
        bounds = stage.bounds_v
        clipped = [(clip_v(x, bounds), clip_v(y, bounds)) for x, y in points]
        order = plan_order(clipped, stage.position_v, self.motion, end_v=centre_v)
        return [sample(stage, *clipped[i]) for i in order]

    def _grid_search(
        self, stage: Stage, mode_v: float, seen: list[Observation], budget: int
    ) -> list[Observation]:
        """Grid first light, stopping at the first reading clear of the floor."""
        p = self.params
        bounds = stage.bounds_v
        points = grid_points_v(p.grid_spacing_per_mode * mode_v, bounds)
        hysteresis = self.motion is not None and self.motion.hysteresis != "compensated"
        # Forward raster (y rows, x increasing) costs one reset a row; else a spiral.
        if not hysteresis:
            points = centre_out(points, bounds)
        found: list[Observation] = []
        readings = [o[2] for o in seen]
        for x, y in points[:budget]:
            obs = sample(stage, x, y)
            found.append(obs)
            if len(readings) >= 2:
                # Upper quartile: robust to a dark floor's spread and to zero readings.
                floor_w = max(float(np.percentile(readings, 75)), p.min_floor_w)
                if obs[2] > p.first_light_ratio * floor_w:
                    break
            readings.append(obs[2])
        return found

    def _first_light(
        self, stage: Stage, hint: SearchHint | None = None
    ) -> tuple[list[Observation], float, float]:
        """First-light observations, the mode diameter (V) used and the floor (W)."""
        p = self.params
        hinted: list[Observation] = []
        if hint is not None:
            bounds = stage.bounds_v
            hinted = hinted_cross(stage, hint, hint_axis_v(hint.x_v, hint, bounds),
                                  hint_axis_v(hint.y_v, hint, bounds))
            if found_light([o[2] for o in hinted], hint):
                floor_w = max(min(o[2] for o in hinted), p.min_floor_w)
                return hinted, p.mode_diameter_v, floor_w
        seen, mode_v, floor_w = self._unhinted_first_light(stage)
        return hinted + seen, mode_v, floor_w

    def _unhinted_first_light(self, stage: Stage) -> tuple[list[Observation], float, float]:
        """Step 1 of the module docstring: the seed (wide modes) or the grid."""
        p = self.params
        if p.uses_cross_seed():
            seen = seed_cross_scan(stage, p)
            powers = np.array([o[2] for o in seen])
            floor_w = max(float(powers.min()), p.min_floor_w)
            if powers.max() > p.first_light_ratio * floor_w:
                return seen, p.mode_diameter_v, floor_w
            mode_v = p.narrow_mode_diameter_v
        else:
            seen, mode_v = [], p.mode_diameter_v
        budget = self._grid_budget(mode_v)
        seen = seen + self._grid_search(stage, mode_v, seen, budget)
        floor_w = max(float(np.median([o[2] for o in seen])), p.min_floor_w)
        if len(seen) < 3:
            floor_w = p.min_floor_w
        return seen, mode_v, floor_w

    def _compass(
        self, stage: Stage, observations: list[Observation], step_v: float, budget: int
    ) -> int:
        """Measure the best point's cardinal neighbours not yet measured (clipped into
        bounds, at most ``budget``); return how many were measured."""
        bounds = stage.bounds_v
        x, y, _ = best_of(observations)
        points = [(x + step_v, y), (x - step_v, y), (x, y + step_v), (x, y - step_v)]
        points = [(clip_v(qx, bounds), clip_v(qy, bounds)) for qx, qy in points]
        points = [
            q for q in points
            if not any(abs(q[0] - o[0]) < _SAME_V and abs(q[1] - o[1]) < _SAME_V
                        for o in observations)
        ]
        points = points[:budget]
        observations += self._batch(stage, points, (x, y))
        return len(points)

    def _grid_budget(self, mode_v: float) -> int:
        p = self.params
        return len(grid_points_v(p.grid_spacing_per_mode * mode_v, (STAGE_MIN_V, STAGE_MAX_V)))

    # -- the routine ----------------------------------------------------------

    def _search(
        self, stage: Stage, rng: np.random.Generator, hint: SearchHint | None = None
    ) -> None:
        observations, _ = self._align(stage, hint)
        x_best, y_best, _ = best_of(observations)
        stage.move_to(x_best, y_best)

    def _align(
        self, stage: Stage, hint: SearchHint | None = None
    ) -> tuple[list[Observation], str]:
        """Steps 1-6 of the module docstring, the final move not made.

        Returns:
            Every observation, and how the search ended: ``"fit"`` (a trusted fit
            converged, no polish), ``"compass"`` (compass steps reached their
            smallest size), ``"budget"`` (``max_fit_steps`` spent).
        """
        p = self.params
        bounds = stage.bounds_v
        observations, mode_v, floor_w = self._first_light(stage, hint)
        floor_w = min(floor_w, best_of(observations)[2] / p.first_light_ratio)
        budget = p.max_fit_steps
        radius_v = p.trust_radius_per_mode * mode_v
        compass_v = p.stencil_per_mode * mode_v
        best = best_of(observations)
        # Diagonal stencil around the best point: off the seed lines, so the
        # cross term and both curvatures are determined.
        h_v = p.stencil_per_mode * mode_v
        corners = ((-1, -1), (1, -1), (1, 1)) if p.stencil == "chain" else (
            (-1, -1), (-1, 1), (1, -1), (1, 1))
        stencil = [(best[0] + sx * h_v, best[1] + sy * h_v) for sx, sy in corners]
        stencil = [q for q in stencil if in_bounds(q[0], bounds) and in_bounds(q[1], bounds)]
        stencil = stencil[:budget]
        observations += self._batch(stage, stencil, (best[0], best[1]))
        budget -= len(stencil)
        mismatch = 0.0  # relative miss of the last model-predicted measurement
        failures = 0  # model-predicted steps that did not improve on the best
        polish = True  # no trusted fit converged yet: polish with the compass
        while budget > 0:
            best = best_of(observations)
            fit = fit_log_quadratic(observations, p.keep_fraction, mode_v, floor_w)
            if fit is not None and fit_is_trusted(fit, p.max_hessian_cond, p.max_sigma_per_mode):
                target = maximise_in_box(fit, radius_v, bounds)
                step_v = float(np.hypot(*(target - np.asarray(best[:2]))))
                predicted = fit.log_power(target)  # log of power / best power
                gain = math.expm1(predicted)
                seen_v = min(math.hypot(target[0] - o[0], target[1] - o[1]) for o in observations)
                small_gain = gain < p.gain_tol if p.stop_on_gain_alone else (
                    gain < p.gain_tol and step_v < p.step_tol_v)
                if small_gain or seen_v < 0.5 * p.step_tol_v:
                    polish = (mismatch > p.polish_mismatch or failures >= p.polish_failures
                              or fit_disagreement(fit, observations) > p.polish_residual)
                    break
                new = sample(stage, float(target[0]), float(target[1]))
                observations.append(new)
                budget -= 1
                measured = math.log(max(new[2], _MIN_FLOOR_W) / best[2])
                mismatch = abs(math.expm1(measured - predicted))
                if new[2] > best[2]:
                    if step_v >= 0.9 * radius_v:
                        radius_v *= p.trust_grow
                else:
                    radius_v = max(p.trust_shrink * min(radius_v, step_v), p.step_tol_v)
                    failures += 1
                continue
            # Fallback: one compass iteration around the best point.
            if compass_v < p.compass_min_step_v:
                break
            budget -= self._compass(stage, observations, compass_v, budget)
            if best_of(observations) is best:
                compass_v *= 0.5
            else:  # climbing a tail: take longer strides while they pay
                compass_v = min(compass_v * p.compass_grow, 0.5 * mode_v)
        if polish:
            compass_v = min(compass_v, p.polish_step_v)
            while budget > 0 and compass_v >= p.compass_min_step_v:
                best = best_of(observations)
                budget -= self._compass(stage, observations, compass_v, budget)
                if best_of(observations) is best:
                    compass_v *= 0.5
        ended = "budget" if budget <= 0 else "compass" if polish else "fit"
        return observations, ended

    def max_steps(self) -> int:
        p = self.params
        first = p.seed_steps() if p.uses_cross_seed() else 0
        mode_v = p.narrow_mode_diameter_v if p.uses_cross_seed() else p.mode_diameter_v
        return first + self._grid_budget(mode_v) + p.max_fit_steps

    def hint_steps(self) -> int:
        return 2 * SearchHint(0.0, 0.0, 1.0).points_per_line - 1
