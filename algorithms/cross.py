"""Cross scan (paper Algorithm 3) and the 7-point cross-scan seed of Algorithms 4, 6, 7.

The :class:`Cross` aligner sweeps coarse X then Y lines and refines them with
fine sweeps around the coarse maximum.

The seed sweeps X along a line at ``y = line_v`` over a coarse grid, then Y at
the best X over the same grid less the point already measured, and returns the
best of the 13 observations (paper Algorithm 4 lines 1-9).

The order of the X sweep (``seed_x_order``): the listings write its values as a
set, ``V_x in {0, 20, ..., 120}``; ``"set_display"`` visits them in the order
Python iterates such a set (for the paper's grid 0, 80, 100, 20, 40, 120, 60 V),
``"listed"`` in the order of ``seed_grid_v`` (ascending by default). The paper's
times for the three seeded aligners
match the set order (docs/benchmark/fidelity.md), so their defaults use it.
The Y sweep (``seed_y_order``) is the grid less the crossing point: ``"listed"``
in grid order (the gradient methods' paper timing), or ``"set_difference"`` in
the order Python iterates ``{0, 20, ..., 120} - {60}`` (0, 100, 40, 80, 20,
120 V; Local BO's paper timing).

With a :class:`~algorithms.hints.SearchHint` both scans start as the same
cross centred on the prediction and sized by its uncertainty; when it sees no
light the unhinted scan follows (:mod:`algorithms.hints`).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, field_validator

from algorithms.base import Aligner, AlignerParams, register
from algorithms.hints import SearchHint, found_light, hint_axis_v
from algorithms.raster import ScanRangeParams, axis_grid_v, in_bounds, symmetric_offsets_v
from algorithms.stage import Observation, Stage, best_of, sample

PAPER_SEED_GRID_V = (0.0, 20.0, 40.0, 60.0, 80.0, 100.0, 120.0)


class CrossSeedParams(AlignerParams):
    """The 7-point cross-scan that seeds Local BO and both gradient methods."""

    seed_grid_v: tuple[float, ...] = Field(
        PAPER_SEED_GRID_V,
        min_length=2,
        description="Drive voltages (V) sampled along each axis by the seed cross-scan.",
    )
    seed_line_y_v: float = Field(
        60.0, ge=0.0, le=120.0, description="Y (V) of the first, X-axis sweep."
    )
    seed_x_order: Literal["listed", "set_display"] = Field(
        "listed",
        description="Visiting order of the X sweep: as listed in seed_grid_v, or as Python "
        "iterates the grid written as a set display (the paper's seeded aligners).",
    )
    seed_y_order: Literal["listed", "set_difference"] = Field(
        "listed",
        description="Visiting order of the Y sweep: as listed in seed_grid_v, or as Python "
        "iterates the set difference grid - {seed_line_y_v} (the paper's Local BO).",
    )

    @field_validator("seed_grid_v")
    @classmethod
    def _grid_in_range(cls, grid: tuple[float, ...]) -> tuple[float, ...]:
        bad = [v for v in grid if not 0.0 <= v <= 120.0]
        if bad:
            raise ValueError(f"seed grid values {bad} V lie outside 0-120 V")
        if len(set(grid)) != len(grid):
            raise ValueError(f"seed grid {grid} has duplicate values")
        return grid

    def seed_steps(self) -> int:
        """Measurements taken by the seed (13 with the paper's grid)."""
        n = len(self.seed_grid_v)
        return n + n - (1 if self.seed_line_y_v in self.seed_grid_v else 0)

    def seed_x_sweep_v(self) -> tuple[float, ...]:
        """The X values of the first sweep, in visiting order."""
        if self.seed_x_order == "set_display":
            return set_display_order(tuple(self.seed_grid_v))
        return tuple(self.seed_grid_v)

    def seed_y_sweep_v(self) -> tuple[float, ...]:
        """The Y values of the second sweep (the crossing point left out), in visiting order."""
        line_y = self.seed_line_y_v
        if self.seed_y_order == "set_difference":
            return tuple(set(frozenset(self.seed_grid_v)) - {line_y})
        return tuple(y for y in self.seed_grid_v if y != line_y)


def set_display_order(values: tuple[float, ...]) -> tuple[float, ...]:
    """``values`` in the order Python iterates the set display ``{v0, v1, ...}``.

    A set display of constants is compiled to a frozenset that the new set is
    filled from, so its iteration order is that of ``set(frozenset(values))``
    (for 0, 20, ..., 120 V: 0, 80, 100, 20, 40, 120, 60).
    """
    return tuple(set(frozenset(values)))


def hinted_cross(stage: Stage, hint: SearchHint, x_axis_v: list[float],
                 y_axis_v: list[float]) -> list[Observation]:
    """X along ``x_axis_v`` at the hinted Y, then Y along ``y_axis_v`` at the best X
    (the crossing point, when on the Y axis, measured once)."""
    line_y = min(y_axis_v, key=lambda v: abs(v - hint.y_v))
    observations = [sample(stage, x, line_y) for x in x_axis_v]
    x_best = best_of(observations).x_v
    return observations + [sample(stage, x_best, y) for y in y_axis_v if y != line_y]


def seed_cross_scan(
    stage: Stage, params: CrossSeedParams, hint: SearchHint | None = None
) -> list[Observation]:
    """Run the seed cross-scan; return its observations in measurement order.

    With ``hint``: first the hinted cross (``hint.points_per_line`` points per
    axis around the prediction); the unhinted seed follows only if it saw no light.
    """
    if hint is not None:
        bounds = stage.bounds_v
        hinted = hinted_cross(stage, hint, hint_axis_v(hint.x_v, hint, bounds),
                              hint_axis_v(hint.y_v, hint, bounds))
        if found_light([o[2] for o in hinted], hint):
            return hinted
        return hinted + seed_cross_scan(stage, params)
    line_y = params.seed_line_y_v
    observations = [sample(stage, x, line_y) for x in params.seed_x_sweep_v()]
    x_best = best_of(observations).x_v
    observations += [sample(stage, x_best, y) for y in params.seed_y_sweep_v()]
    return observations


@register
class Cross(Aligner):
    """Cross scan (Algorithm 3): coarse X and Y sweeps, then fine X and Y sweeps.

    Coarse: X over the coarse grid at ``y = line_y_v``, then Y over the same
    grid at the best X (the crossing point is measured again, as the paper's
    31 + 31 coarse steps). Fine: X around ``x_max`` at ``y_max`` (line 11 centres
    the fine X sweep on the coarse ``x_max``), then Y around ``y_max`` at the
    best fine X. Fine points outside the stage's bounds are skipped (cost no
    step), by analogy with Algorithm 2, which gives the paper's 75.6 average
    steps (Table 2). The answer is the best of all measurements (line 18).
    """

    name = "cross"
    display_name = "Cross Scan"
    paper_order = 2

    class Params(ScanRangeParams):
        """Cross hyperparameters (paper section 3.4 defaults)."""

        coarse_step_v: float = Field(
            4.0, gt=0.0, le=120.0, description="Spacing (V) of the coarse X and Y sweeps."
        )
        line_y_v: float = Field(
            60.0, ge=0.0, le=120.0, description="Y (V) of the coarse X sweep."
        )
        fine_step_v: float = Field(
            1.0, gt=0.0, le=120.0, description="Spacing (V) of the fine X and Y sweeps."
        )
        fine_half_range_v: float = Field(
            4.0,
            ge=0.0,
            le=120.0,
            description="Half-width (V) of the fine sweeps around the coarse maximum.",
        )

    uses_hint = True

    def _search(
        self, stage: Stage, rng: np.random.Generator, hint: SearchHint | None = None
    ) -> None:
        p = self.params
        bounds = stage.bounds_v
        grid = axis_grid_v(p.scan_min_v, p.scan_max_v, p.coarse_step_v)
        offsets = symmetric_offsets_v(p.fine_half_range_v, p.fine_step_v)
        # Coarse stage (with a hint: first the coarse cross around the prediction).
        hinted = self._hinted_coarse(stage, hint) if hint is not None else []
        if hinted and found_light([o[2] for o in hinted], hint):
            sweep_x, sweep_y = hinted, []
            x_max, y_max, _ = best_of(hinted)
        else:
            sweep_x = hinted + [sample(stage, v_x, p.line_y_v) for v_x in grid]
            x_max = best_of(sweep_x).x_v
            sweep_y = [sample(stage, x_max, v_y) for v_y in grid]
            y_max = best_of(sweep_y).y_v
        # Fine refinement stage.
        fine_x = [
            sample(stage, x_max + dv, y_max) for dv in offsets if in_bounds(x_max + dv, bounds)
        ]
        x_fine = best_of(fine_x).x_v if fine_x else x_max
        fine_y = [
            sample(stage, x_fine, y_max + dv) for dv in offsets if in_bounds(y_max + dv, bounds)
        ]
        x_best, y_best, _ = best_of(sweep_x + sweep_y + fine_x + fine_y)
        stage.move_to(x_best, y_best)

    def _hinted_coarse(self, stage: Stage, hint: SearchHint) -> list[Observation]:
        """The coarse cross at ``coarse_step_v`` over the hinted span around the prediction."""
        bounds = stage.bounds_v
        count = 1 + max(2, round(2.0 * hint.half_span_v / self.params.coarse_step_v))
        count = min(count, len(axis_grid_v(*bounds, self.params.coarse_step_v)))
        return hinted_cross(stage, hint, hint_axis_v(hint.x_v, hint, bounds, count),
                            hint_axis_v(hint.y_v, hint, bounds, count))

    def max_steps(self) -> int:
        p = self.params
        coarse = len(axis_grid_v(p.scan_min_v, p.scan_max_v, p.coarse_step_v))
        fine = len(symmetric_offsets_v(p.fine_half_range_v, p.fine_step_v))
        return 2 * coarse + 2 * fine

    def hint_steps(self) -> int:
        return 2 * len(axis_grid_v(0.0, 120.0, self.params.coarse_step_v))
