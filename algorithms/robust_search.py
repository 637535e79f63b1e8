"""Robust-Fit's search primitives: a bounded COBYQA climb, a raster, the lobe ring's points.

Each measures through :func:`algorithms.stage.sample` and appends to the
caller's observations; each is bounded in measurements.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import Bounds, minimize

from algorithms.stage import Observation, Stage, best_of, clip_v, sample

#: COBYQA's first model needs 2n + 1 = 5 points, the start (already measured) included.
MIN_SOLVER_STEPS = 4
#: Smallest power (W) taken for log power (a noiseless dark stage reads 0 W).
_MIN_POWER_W = 1e-15


def solver_search(
    stage: Stage, observations: list[Observation], radius_v: float, final_radius_v: float,
    steps: int, start: Observation | tuple[float, float] | None = None,
) -> int:
    """COBYQA on minus log power from ``start``; at most ``steps`` measurements.

    The start (default: the best observation) is not measured again when it is an
    observation (a bare ``(x, y)`` in volts is measured first); every point the
    solver asks for is measured (clipped into bounds) and appended to
    ``observations``. Returns the number of measurements taken.
    """
    if steps < MIN_SOLVER_STEPS:
        return 0
    low, high = stage.bounds_v
    start = start if start is not None else best_of(observations)
    taken = 0

    def minus_log_power(point: np.ndarray) -> float:
        nonlocal taken
        if len(start) == 3 and abs(point[0] - start[0]) < 1e-9 and abs(point[1] - start[1]) < 1e-9:
            return -math.log(max(start[2], _MIN_POWER_W))
        new = sample(stage, float(point[0]), float(point[1]))
        observations.append(new)
        taken += 1
        return -math.log(max(new[2], _MIN_POWER_W))

    radius_v = min(radius_v, 0.45 * (high - low))
    minimize(
        minus_log_power,
        np.array([clip_v(start[0], (low, high)), clip_v(start[1], (low, high))]),
        method="COBYQA",
        bounds=Bounds([low, low], [high, high]),
        options={"maxfev": steps + 1 if len(start) == 3 else steps,
                 "initial_tr_radius": radius_v,
                 "final_tr_radius": min(final_radius_v, radius_v)},
    )
    return taken


def raster_search(
    stage: Stage, observations: list[Observation], spacing_v: float, side: int
) -> int:
    """A ``side`` x ``side`` grid of ``spacing_v`` (V) centred on the best observation.

    Points are clipped into bounds; points already measured are skipped.
    Returns the number of measurements taken.
    """
    bounds = stage.bounds_v
    x0, y0, _ = best_of(observations)
    offsets = (np.arange(side) - 0.5 * (side - 1)) * spacing_v
    taken = 0
    for dy in offsets:  # rows in y, x increasing: one reset per row under hysteresis
        for dx in offsets:
            x, y = clip_v(x0 + dx, bounds), clip_v(y0 + dy, bounds)
            if any(abs(x - o[0]) < 0.05 and abs(y - o[1]) < 0.05 for o in observations):
                continue
            observations.append(sample(stage, x, y))
            taken += 1
    return taken


def ring_points_v(
    centre_v: tuple[float, float], radius_v: float, count: int, bounds_v: tuple[float, float],
    observations: list[Observation], skip_v: float,
) -> list[tuple[float, float]]:
    """``count`` points evenly on a circle of ``radius_v`` (V) around ``centre_v``.

    Points are clipped into bounds; a point within ``skip_v`` (V) of a reading or
    of an earlier ring point is dropped (that direction is already seen).
    """
    points: list[tuple[float, float]] = []
    seen = [(o[0], o[1]) for o in observations]
    for k in range(count):
        angle = 2.0 * math.pi * k / count
        x = clip_v(centre_v[0] + radius_v * math.cos(angle), bounds_v)
        y = clip_v(centre_v[1] + radius_v * math.sin(angle), bounds_v)
        if all(math.hypot(x - q[0], y - q[1]) > skip_v for q in seen + points):
            points.append((x, y))
    return points
