"""Search spaces of the cross family: the Cross aligner and the 7-point seed cross-scan.

The seed (:class:`~algorithms.cross.CrossSeedParams`) is shared by Local BO,
Var-Grad and Fix-Grad, so its suggestion lives here and the other families
import :func:`suggest_seed`.

The seed grid is a tuple of voltages, which Optuna cannot sample directly. It
is tuned through one *derived* name, ``seed_points_per_axis`` (int ``n``), that
generates the evenly spaced grid ``0, 120/(n-1), ..., 120`` V; the paper's grid
``(0, 20, ..., 120)`` is ``n = 7``. :data:`DERIVED_PARAMS` declares every such
name with its forward map (value -> fields) and its inverse (defaults -> value).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import optuna

from algorithms.base import AlignerParams
from algorithms.cross import Cross
from algorithms.errors import ConfigError
from algorithms.stage import STAGE_MAX_V, STAGE_MIN_V

#: Seed points per axis: 3 (60 V spacing, 5 steps) to 13 (10 V spacing, 25 steps).
SEED_POINTS_RANGE = (3, 13)
#: Y (V) of the seed's and the Cross's first sweep: the middle two thirds of the
#: travel, where the first sweep still crosses the tail of a peak anywhere in the window.
LINE_Y_RANGE_V = (20.0, 100.0)


@dataclass(frozen=True)
class DerivedParam:
    """A suggested name that is not a Params field but sets one or more fields.

    Attributes:
        name: the name given to ``trial.suggest_*``.
        fields: the Params fields it sets.
        to_fields: suggested value -> ``{field: value}``.
        from_params: the value that reproduces a Params instance's fields (used to
            enqueue the paper defaults); raises :class:`ConfigError` if none does.
    """

    name: str
    fields: tuple[str, ...]
    to_fields: Callable[[Any], dict[str, Any]]
    from_params: Callable[[AlignerParams], Any]


def seed_grid_v(points_per_axis: int) -> tuple[float, ...]:
    """Evenly spaced seed grid (V) over the whole travel, both ends included."""
    if points_per_axis < 2:
        raise ConfigError(f"seed_points_per_axis must be >= 2, got {points_per_axis!r}")
    span_v = STAGE_MAX_V - STAGE_MIN_V
    last = points_per_axis - 1
    return tuple(STAGE_MIN_V + span_v * i / last for i in range(points_per_axis))


def _seed_points_from_params(params: AlignerParams) -> int:
    grid = tuple(params.seed_grid_v)  # type: ignore[attr-defined]
    if len(grid) < 2 or seed_grid_v(len(grid)) != grid:
        raise ConfigError(
            f"seed_grid_v={grid!r} is not an evenly spaced {STAGE_MIN_V}-{STAGE_MAX_V} V grid, "
            "so no seed_points_per_axis reproduces it"
        )
    return len(grid)


SEED_POINTS_PER_AXIS = DerivedParam(
    name="seed_points_per_axis",
    fields=("seed_grid_v",),
    to_fields=lambda n: {"seed_grid_v": seed_grid_v(int(n))},
    from_params=_seed_points_from_params,
)

#: Every derived name any space may suggest, by name.
DERIVED_PARAMS: Mapping[str, DerivedParam] = {SEED_POINTS_PER_AXIS.name: SEED_POINTS_PER_AXIS}


def suggest_seed(trial: optuna.trial.BaseTrial) -> dict[str, Any]:
    """Suggest the seed cross-scan's fields (:class:`CrossSeedParams`).

    Returns:
        ``seed_grid_v`` (from ``seed_points_per_axis``, 3-13 points: coarser
        than 60 V misses narrow peaks, finer than 10 V costs more than the
        climb it saves) and ``seed_line_y_v`` (V, see :data:`LINE_Y_RANGE_V`).
    """
    n = trial.suggest_int(SEED_POINTS_PER_AXIS.name, *SEED_POINTS_RANGE)
    values = SEED_POINTS_PER_AXIS.to_fields(n)
    values["seed_line_y_v"] = trial.suggest_float("seed_line_y_v", *LINE_Y_RANGE_V)
    return values


def suggest_fine_sweep(
    trial: optuna.trial.BaseTrial, coarse_step_v: float, max_points: int
) -> dict[str, float]:
    """Suggest a fine refinement around a coarse maximum (Cross, Ref-Coarse+Fine).

    ``fine_half_range_v`` (V) spans half to twice the coarse step: at least half
    a coarse cell must be covered to reach the peak from the coarse maximum,
    more than two cells re-scans what the coarse pass already saw.
    ``fine_step_v`` (V, log) goes from 1/16 V up to 4 V (never above the half
    range), with a floor of ``half_range / (max_points // 2)`` so each fine
    axis holds at most ``max_points`` points.

    Args:
        trial: the Optuna trial.
        coarse_step_v: the coarse spacing (V) already suggested.
        max_points: cap on fine points per axis (odd).
    """
    half_v = trial.suggest_float("fine_half_range_v", 0.5 * coarse_step_v, 2.0 * coarse_step_v)
    low_v = max(1.0 / 16.0, half_v / (max_points // 2))
    fine_v = trial.suggest_float("fine_step_v", low_v, min(4.0, half_v), log=True)
    return {"fine_half_range_v": half_v, "fine_step_v": fine_v}


def suggest_cross(trial: optuna.trial.BaseTrial) -> Cross.Params:
    """Cross (Algorithm 3) search space.

    ``coarse_step_v`` 1-20 V (log; paper 4): 1 V is 121 points per sweep, 20 V
    only 7, the widest spacing that still lands near a peak of ~10 V width;
    ``line_y_v`` as the seed line; fine sweep as :func:`suggest_fine_sweep`
    (at most 41 points per axis). Scan range stays the whole travel.
    """
    coarse_v = trial.suggest_float("coarse_step_v", 1.0, 20.0, log=True)
    values: dict[str, Any] = {"coarse_step_v": coarse_v}
    values["line_y_v"] = trial.suggest_float("line_y_v", *LINE_Y_RANGE_V)
    values |= suggest_fine_sweep(trial, coarse_v, max_points=41)
    return Cross.Params(**values)


__all__ = [
    "DERIVED_PARAMS",
    "SEED_POINTS_PER_AXIS",
    "DerivedParam",
    "seed_grid_v",
    "suggest_cross",
    "suggest_fine_sweep",
    "suggest_seed",
]
