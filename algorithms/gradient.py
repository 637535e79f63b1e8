"""Hill climbing from the cross-scan seed: Var-Grad and Fix-Grad (paper Algorithms 6, 7).

Both start with the 7-point cross-scan seed (:func:`~algorithms.cross.seed_cross_scan`,
13 measurements with the paper's grid), measure the seed's best point again
(line 10, counted as a step by the paper), then climb:

- Var-Grad estimates the gradient by central differences and steps by
  ``alpha * gradient`` with ``alpha = k / max(P, floor)`` (Eq. 5);
- Fix-Grad moves to the best of the four cardinal neighbours while it
  improves, and shrinks the step when none does.

With a :class:`~algorithms.hints.SearchHint` the seed is the hinted cross
(:func:`~algorithms.cross.seed_cross_scan`); the climb is unchanged.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from algorithms.base import Aligner, register
from algorithms.cross import CrossSeedParams, seed_cross_scan
from algorithms.hints import SearchHint
from algorithms.motion import MotionModel
from algorithms.planning import plan_order
from algorithms.raster import in_bounds
from algorithms.stage import RESOLUTION_V, Observation, Stage, best_of, clip_v, sample

#: Slack (V) when comparing Fix-Grad's shrinking step with its minimum, so
#: ``9 * (1/3) * (1/3)`` still counts as 1 V.
_STEP_TOL_V = 1e-9


class GradientParams(CrossSeedParams):
    """What both gradient methods share besides the seed."""

    seed_x_order: Literal["listed", "set_display"] = Field(
        "set_display",
        description="Visiting order of the seed's X sweep (the paper's: as Python iterates "
        "the set of Algorithms 6-7 line 2).",
    )

    remeasure_start: bool = Field(
        True,
        description="Measure the seed's best point again before climbing (paper line 10).",
    )
    reuse_measurements: bool = Field(
        False,
        description=(
            "Reuse the power of a position already measured instead of measuring it "
            "again (False = paper: every visit is measured and counted)."
        ),
    )
    plan_moves: bool = Field(
        False,
        description=(
            "Beyond the paper: measure each stencil in the cheapest order under the "
            "aligner's motion model (fewer resets in H regimes); False = paper order."
        ),
    )


class _Sampler:
    """Samples a stage, optionally reusing earlier measurements of the same point.

    Args:
        stage: the stage to drive.
        seed: the seed observations (known points when reusing).
        reuse: return the cached observation of a point already measured.
    """

    def __init__(self, stage: Stage, seed: list[Observation], reuse: bool) -> None:
        self.stage = stage
        self.observations = list(seed)
        self._reuse = reuse
        self._bounds = stage.bounds_v
        self._cache = {self._key(o[0], o[1]): o for o in seed} if reuse else {}

    @staticmethod
    def _key(x_v: float, y_v: float) -> tuple[int, int]:
        return round(x_v / RESOLUTION_V), round(y_v / RESOLUTION_V)

    def batch(self, targets: list[tuple[float, float]], motion: MotionModel | None,
              plan: bool) -> list[Observation]:
        """Observations at ``targets`` (returned in the given order), measured in the
        cheapest order under ``motion`` when ``plan`` (else in the given order).

        The plan counts a return to the current position (the stencil's centre,
        near which the next stencil is built)."""
        if not plan:
            return [self(x_v, y_v) for x_v, y_v in targets]
        clipped = [(clip_v(x_v, self._bounds), clip_v(y_v, self._bounds)) for x_v, y_v in targets]
        here = self.stage.position_v
        order = plan_order(clipped, here, motion, end_v=here)
        found: dict[int, Observation] = {i: self(*clipped[i]) for i in order}
        return [found[i] for i in range(len(targets))]

    def __call__(self, x_v: float, y_v: float) -> Observation:
        """Observation at ``(x_v, y_v)`` clipped into bounds (measured unless reused)."""
        if self._reuse:
            key = self._key(clip_v(x_v, self._bounds), clip_v(y_v, self._bounds))
            known = self._cache.get(key)
            if known is not None:
                return known
        observation = sample(self.stage, x_v, y_v)
        self.observations.append(observation)
        if self._reuse:
            self._cache[key] = observation
        return observation


class _PlanningAligner(Aligner):
    """A gradient aligner whose trace depends on the motion model only with ``plan_moves``.

    Hint aware: the seed is the hinted cross (:func:`~algorithms.cross.seed_cross_scan`).

    The class stays regime blind (``regime_aware = False``, the paper's
    behaviour); an instance built with ``plan_moves=True`` is regime aware, so
    the harness gives it each regime's motion model.
    """

    uses_hint = True

    def __init__(self, params=None, motion: MotionModel | None = None) -> None:  # noqa: ANN001
        super().__init__(params, motion=motion)
        if self.params.plan_moves:  # type: ignore[attr-defined]
            self.regime_aware = True  # type: ignore[misc]

    def hint_steps(self) -> int:
        return 2 * SearchHint(0.0, 0.0, 1.0).points_per_line - 1


def _slope_w_per_v(high: Observation, low: Observation, axis: int) -> float:
    """Central-difference slope (W/V) between two observations along ``axis``.

    Divides by the reached spacing, which is ``2 h`` unless a bound clipped a
    point (then the one-sided spacing keeps the estimate honest).
    """
    spacing_v = high[axis] - low[axis]
    return (high[2] - low[2]) / spacing_v if spacing_v > 0.0 else 0.0


@register
class VarGrad(_PlanningAligner):
    """Var-Grad (Algorithm 6): gradient ascent with a power-scaled learning rate.

    Each iteration measures ``(x +- h, y)`` and ``(x, y +- h)`` (clipped into
    bounds) and sets ``x += alpha * dP/dx``, ``y += alpha * dP/dy`` (clipped into
    bounds); the slopes divide by the reached spacing, ``2 h`` unless a bound
    clipped a neighbour. The updated point itself is not measured, only its
    neighbours in the next iteration (as the pseudo-code). It stops once both
    updates are below ``converge_tol_v`` or after ``max_iterations``, then moves
    to the best observed position.

    Choices where the paper is silent or ambiguous:

    - the pseudo-code has no bounds; convergence tests the update actually
      applied (after clipping), so a climb pushed against a bound stops instead
      of re-measuring the same four points until the cap (without clipping the
      two are the same);
    - the pseudo-code computes ``alpha`` once from ``P0`` (``adapt_alpha=False``,
      the default); the text says alpha adapts as power rises:
      ``adapt_alpha=True`` recomputes it every iteration from the mean of the
      four neighbour powers (our estimate of the power at ``(x, y)``).
    """

    name = "var_grad"
    display_name = "Var-Grad"
    paper_order = 5

    class Params(GradientParams):
        """Var-Grad hyperparameters (paper section 3.4 defaults)."""

        k_v2: float = Field(
            250.0,
            gt=0.0,
            description=(
                "Gain k (V^2) of the learning rate alpha = k / max(P, power_floor_w), "
                "P in W (Eq. 5)."
            ),
        )
        power_floor_w: float = Field(
            1e-12, gt=0.0, description="Floor (W) on the power in the learning rate (Eq. 5)."
        )
        h_v: float = Field(
            2.0, gt=0.0, le=60.0, description="Finite-difference half-spacing h (V)."
        )
        max_iterations: int = Field(
            10, ge=1, le=10_000, description="Cap on gradient iterations (4 steps each)."
        )
        converge_tol_v: float = Field(
            0.5,
            gt=0.0,
            description="Converged when both |dx| and |dy| (V) fall below this value.",
        )
        adapt_alpha: bool = Field(
            False,
            description=(
                "Recompute alpha every iteration (text) instead of once from P0 (pseudo-code)."
            ),
        )

    def _search(
        self, stage: Stage, rng: np.random.Generator, hint: SearchHint | None = None
    ) -> None:
        p = self.params
        h, k, floor_w, tol = p.h_v, p.k_v2, p.power_floor_w, p.converge_tol_v
        adapt, bounds = p.adapt_alpha, stage.bounds_v
        measure = _Sampler(stage, seed_cross_scan(stage, p, hint), p.reuse_measurements)
        x, y, p0 = best_of(measure.observations)  # (x0, y0)
        if p.remeasure_start:
            x, y, p0 = measure(x, y)
        alpha = k / max(p0, floor_w)
        for _ in range(p.max_iterations):
            o1, o2, o3, o4 = measure.batch(
                [(x + h, y), (x - h, y), (x, y + h), (x, y - h)], self.motion, p.plan_moves
            )
            if adapt:
                alpha = k / max(0.25 * (o1[2] + o2[2] + o3[2] + o4[2]), floor_w)
            x_new = clip_v(x + alpha * _slope_w_per_v(o1, o2, 0), bounds)
            y_new = clip_v(y + alpha * _slope_w_per_v(o3, o4, 1), bounds)
            dx, dy = x_new - x, y_new - y
            x, y = x_new, y_new
            if abs(dx) < tol and abs(dy) < tol:
                break
        x_best, y_best, _ = best_of(measure.observations)
        stage.move_to(x_best, y_best)

    def max_steps(self) -> int:
        p = self.params
        return p.seed_steps() + int(p.remeasure_start) + 4 * p.max_iterations


@register
class FixGrad(_PlanningAligner):
    """Fix-Grad (Algorithm 7): compass search with a step that shrinks on failure.

    Each iteration measures the four cardinal neighbours at distance ``delta``;
    it moves to the best one if it beats the current power, otherwise
    multiplies ``delta`` by ``step_reduction``; it stops when
    ``delta < min_step_v`` (or after ``max_iterations``, a safety cap that never
    binds on the paper's problems) and moves to the current point.
    Neighbours outside the travel range are skipped (``out_of_bounds="skip"``,
    our choice by analogy with Algorithm 2's "if within bounds"; the paper does
    not say) or clipped onto the bound (``"clip"``).
    """

    name = "fix_grad"
    display_name = "Fix-Grad"
    paper_order = 6

    class Params(GradientParams):
        """Fix-Grad hyperparameters (paper section 3.4 defaults)."""

        initial_step_v: float = Field(
            4.0, gt=0.0, le=120.0, description="Initial neighbour distance delta (V)."
        )
        min_step_v: float = Field(
            1.0, gt=0.0, le=120.0, description="Smallest neighbour distance (V) still tried."
        )
        step_reduction: float = Field(
            0.5, gt=0.0, lt=1.0, description="Factor applied to delta when no neighbour improves."
        )
        max_iterations: int = Field(
            500, ge=1, le=100_000, description="Safety cap on iterations (4 steps each)."
        )
        out_of_bounds: Literal["skip", "clip"] = Field(
            "skip", description="Neighbours outside the travel range: skip them or clip them."
        )

        @model_validator(mode="after")
        def _steps_ordered(self) -> FixGrad.Params:
            if self.min_step_v > self.initial_step_v:
                raise ValueError(
                    f"`min_step_v <= initial_step_v` must hold, but got "
                    f"(min_step_v={self.min_step_v}, initial_step_v={self.initial_step_v})"
                )
            return self

    def _search(
        self, stage: Stage, rng: np.random.Generator, hint: SearchHint | None = None
    ) -> None:
        p = self.params
        delta, min_step, factor = p.initial_step_v, p.min_step_v, p.step_reduction
        skip, bounds = p.out_of_bounds == "skip", stage.bounds_v
        measure = _Sampler(stage, seed_cross_scan(stage, p, hint), p.reuse_measurements)
        x, y, p_current = best_of(measure.observations)  # (x0, y0)
        if p.remeasure_start:
            x, y, p_current = measure(x, y)
        iterations = 0
        while delta >= min_step - _STEP_TOL_V and iterations < p.max_iterations:
            iterations += 1
            targets = ((x + delta, y), (x - delta, y), (x, y + delta), (x, y - delta))
            kept = [
                (tx, ty)
                for tx, ty in targets
                if not skip or (in_bounds(tx, bounds) and in_bounds(ty, bounds))
            ]
            neighbours = measure.batch(kept, self.motion, p.plan_moves)
            best = best_of(neighbours) if neighbours else None
            if best is not None and best[2] > p_current:
                x, y, p_current = best
            else:
                delta *= factor
        stage.move_to(x, y)

    def max_steps(self) -> int:
        p = self.params
        return p.seed_steps() + int(p.remeasure_start) + 4 * p.max_iterations
