"""Exhaustive raster scans: Ref-Coarse and Ref-Coarse+Fine (paper Algorithms 1, 2).

Both are unidirectional raster scans, X in the outer loop and Y in the inner
loop (paper Figure 7), followed by a move to the best measured point.
Ref-Coarse+Fine refines the coarse maximum with a fine raster in a
neighbourhood; fine points outside the stage's travel are skipped, not
measured ("if within bounds", Algorithm 2 line 7), so peaks near the window
edge take fewer steps (the paper's 539.6 average of Table 2).
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field, model_validator

from algorithms.base import Aligner, AlignerParams, register
from algorithms.stage import RESOLUTION_V, Stage, sample

#: Tolerance (V) when deciding whether a grid point lands on a range end.
_GRID_TOL_V = 1e-9
#: Slack (V) past a travel bound still counted as in bounds.
_BOUND_SLACK_V = 0.5 * RESOLUTION_V


def axis_grid_v(low_v: float, high_v: float, step_v: float) -> list[float]:
    """Points ``low_v, low_v + step_v, ...`` up to ``high_v`` inclusive, in volts.

    Args:
        low_v: first point (V).
        high_v: last admissible point (V); included when it lies on the grid.
        step_v: spacing (V), > 0.

    Returns:
        The grid as plain floats (computed as ``low + i * step``, no drift).
    """
    count = math.floor((high_v - low_v) / step_v + _GRID_TOL_V) + 1
    return [low_v + i * step_v for i in range(max(count, 0))]


def symmetric_offsets_v(half_range_v: float, step_v: float) -> list[float]:
    """Offsets ``-n*step .. +n*step`` (V) with ``n = floor(half_range / step)``."""
    n = math.floor(half_range_v / step_v + _GRID_TOL_V)
    return [i * step_v for i in range(-n, n + 1)]


def in_bounds(value_v: float, bounds_v: tuple[float, float]) -> bool:
    """Whether a drive voltage lies inside the travel range.

    The ends are included with half a resolution step of slack, so a point that
    lands a rounding error past a bound (``116.00000000000001 + 4``) counts as
    on the bound; :func:`~algorithms.stage.sample` then clips it.
    """
    return bounds_v[0] - _BOUND_SLACK_V <= value_v <= bounds_v[1] + _BOUND_SLACK_V


class ScanRangeParams(AlignerParams):
    """The square window a raster or cross scan covers."""

    scan_min_v: float = Field(
        0.0, ge=0.0, le=120.0, description="First grid voltage (V) of the coarse scan, both axes."
    )
    scan_max_v: float = Field(
        120.0, ge=0.0, le=120.0, description="Last grid voltage (V) of the coarse scan, both axes."
    )

    @model_validator(mode="after")
    def _range_ordered(self) -> ScanRangeParams:
        if not self.scan_min_v < self.scan_max_v:
            raise ValueError(
                f"`scan_min_v < scan_max_v` must hold, but got "
                f"(scan_min_v={self.scan_min_v}, scan_max_v={self.scan_max_v})"
            )
        return self


def raster_scan(
    stage: Stage, low_v: float, high_v: float, step_v: float
) -> tuple[float, float, float, int]:
    """Algorithm 1: unidirectional raster, X outer, Y inner; no final move.

    Args:
        stage: the stage to drive.
        low_v: first grid voltage (V), both axes.
        high_v: last grid voltage (V), both axes.
        step_v: grid spacing (V).

    Returns:
        ``(x_max_v, y_max_v, p_max_w, steps)``: the best reached position, its
        power and the number of measurements.
    """
    grid = axis_grid_v(low_v, high_v, step_v)
    p_max, x_max, y_max = 0.0, low_v, low_v
    for v_x in grid:
        for v_y in grid:
            x_v, y_v, p_w = sample(stage, v_x, v_y)
            if p_w > p_max:
                p_max, x_max, y_max = p_w, x_v, y_v
    return x_max, y_max, p_max, len(grid) * len(grid)


@register
class RefCoarse(Aligner):
    """Ref-Coarse (Algorithm 1): exhaustive raster at a fixed step, then the best point."""

    name = "ref_coarse"
    display_name = "Ref-Coarse"
    paper_order = 0

    class Params(ScanRangeParams):
        """Ref-Coarse hyperparameters (paper section 3.4 defaults)."""

        step_v: float = Field(
            4.0, gt=0.0, le=120.0, description="Raster grid spacing (V) on both axes."
        )

    def _search(self, stage: Stage, rng: np.random.Generator) -> None:
        p = self.params
        x_max, y_max, _, _ = raster_scan(stage, p.scan_min_v, p.scan_max_v, p.step_v)
        stage.move_to(x_max, y_max)

    def max_steps(self) -> int:
        p = self.params
        return len(axis_grid_v(p.scan_min_v, p.scan_max_v, p.step_v)) ** 2


@register
class RefCoarseFine(Aligner):
    """Ref-Coarse+Fine (Algorithm 2): coarse raster, then a fine raster around its maximum.

    The fine stage starts from ``P_max = 0`` at the coarse maximum (Algorithm 2
    line 2), so the answer is the best *fine* point (the coarse maximum itself
    is re-measured as the centre of the fine grid). Fine points outside the
    stage's bounds are skipped and cost no step.
    """

    name = "ref_coarse_fine"
    display_name = "Ref-Coarse+Fine"
    paper_order = 1

    class Params(ScanRangeParams):
        """Ref-Coarse+Fine hyperparameters (paper section 3.4 defaults)."""

        coarse_step_v: float = Field(
            6.0, gt=0.0, le=120.0, description="Coarse raster spacing (V) on both axes."
        )
        fine_step_v: float = Field(
            1.0, gt=0.0, le=120.0, description="Fine raster spacing (V) on both axes."
        )
        fine_half_range_v: float = Field(
            6.0,
            ge=0.0,
            le=120.0,
            description="Half-width (V) of the fine raster around the coarse maximum.",
        )

    def _search(self, stage: Stage, rng: np.random.Generator) -> None:
        p = self.params
        bounds = stage.bounds_v
        x_coarse, y_coarse, _, _ = raster_scan(
            stage, p.scan_min_v, p.scan_max_v, p.coarse_step_v
        )
        offsets = symmetric_offsets_v(p.fine_half_range_v, p.fine_step_v)
        p_max, x_max, y_max = 0.0, x_coarse, y_coarse
        for dv_x in offsets:
            v_x = x_coarse + dv_x
            if not in_bounds(v_x, bounds):
                continue
            for dv_y in offsets:
                v_y = y_coarse + dv_y
                if not in_bounds(v_y, bounds):
                    continue
                x_v, y_v, p_w = sample(stage, v_x, v_y)
                if p_w > p_max:
                    p_max, x_max, y_max = p_w, x_v, y_v
        stage.move_to(x_max, y_max)

    def max_steps(self) -> int:
        p = self.params
        coarse = len(axis_grid_v(p.scan_min_v, p.scan_max_v, p.coarse_step_v))
        fine = len(symmetric_offsets_v(p.fine_half_range_v, p.fine_step_v))
        return coarse * coarse + fine * fine
