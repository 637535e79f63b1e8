"""Fiber-array aligners: per-channel peak fits + rigid-pose solve, and the Fix-Grad baseline.

Array aligners drive an :class:`~algorithms.array_stage.ArrayStage` (three
actuators, every channel read at once) and declare ``stage_kind = "array"``.
They search in the pose ``(x_v, y_v, d_v)``, ``d_v = y2_v - y1_v``: channel
``k`` sits at ``(x_v, y_v + lever_k d_v)`` in its coupler's frame
(:mod:`algorithms.array_stage`). A step is one meter reading (all channels).

* ``array_peak_fit`` (:class:`ArrayPeakFit`): a shared first-light cross scan
  at zero tilt, then a small stencil around the best point; a log-quadratic fit
  of every channel's readings in its own frame gives each channel's peak, and
  the rigid-pose solve (:func:`solve_pose`) is the least-squares ``(x, y, d)``
  putting every channel on its peak. Each further round (``fit_iterations``
  in all) measures the stencil at the solved pose and refits on every reading;
  then a compass refinement in 3-D on the worst channel (power relative to
  its best reading) ends the run. Defaults were chosen on the bench's dies
  (``bench/bench_arrays.py``): three rounds and a 1 V compass.
* ``array_fix_grad`` (:class:`ArrayFixGrad`): the paper-style baseline. Fix-Grad
  (cross seed + compass) on the first end channel at zero tilt, a compass
  search on the last end channel from there, then the tilt and height that put
  both end channels on their optima.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from pydantic import Field

from algorithms.array_stage import (
    ArrayStage,
    ArrayTrace,
    ChannelView,
    TracingArrayStage,
    feasible_pose_d,
    pose_d_to_actuators,
)
from algorithms.base import Aligner, AlignerParams, register
from algorithms.cross import PAPER_SEED_GRID_V, CrossSeedParams
from algorithms.errors import AlignmentError
from algorithms.gradient import FixGrad

#: Floor of log power, relative to a channel's best reading (no log of zero).
_LOG_FLOOR_REL = 1e-4
_STEP_TOL_V = 1e-9


class ArrayAligner(Aligner):
    """Base of the aligners that drive an :class:`ArrayStage` and return an :class:`ArrayTrace`."""

    stage_kind: ClassVar[str] = "array"

    def run(self, stage: ArrayStage, seed: int | None = 0) -> ArrayTrace:  # type: ignore[override]
        """Align the array on ``stage`` and return every move and reading.

        Raises:
            AlignmentError: ``stage`` is not an :class:`ArrayStage` (a
                single-channel stage has no ``channels`` or ``geometry``).
        """
        if not isinstance(stage, ArrayStage):
            raise AlignmentError(
                f"{self.name} drives an ArrayStage (stage_kind='array'), got "
                f"{type(stage).__name__}; a single-channel Stage needs a single-channel aligner"
            )
        tracing = TracingArrayStage(stage)
        try:
            self._search(tracing, np.random.default_rng(seed))  # type: ignore[arg-type]
        except Exception as exc:
            exc.partial_trace = tracing.finish()  # type: ignore[attr-defined]
            raise
        return tracing.finish()


class ArraySampler:
    """Moves to poses ``(x, y, d)`` (made feasible), reads every channel, keeps the readings.

    Attributes:
        poses_v: ``(n, 3)`` reached poses, one per reading.
        powers_w: ``(n, N)`` readings.
        levers: each channel's lever ``u_k / baseline``.
    """

    def __init__(self, stage: ArrayStage) -> None:
        self.stage = stage
        self.levers = stage.geometry.levers()
        self._poses: list[tuple[float, float, float]] = []
        self._powers: list[tuple[float, ...]] = []

    def __call__(self, x_v: float, y_v: float, d_v: float) -> np.ndarray:
        """Readings (W) at the feasible pose nearest ``(x_v, y_v, d_v)``."""
        self.move(x_v, y_v, d_v)
        x_r, y1_r, y2_r = self.stage.position_v
        powers = tuple(self.stage.measure())
        self._poses.append((x_r, 0.5 * (y1_r + y2_r), y2_r - y1_r))
        self._powers.append(powers)
        return np.asarray(powers)

    def move(self, x_v: float, y_v: float, d_v: float) -> None:
        """Move to the feasible pose nearest ``(x_v, y_v, d_v)`` without reading."""
        pose = feasible_pose_d(x_v, y_v, d_v, self.stage.bounds_v)
        self.stage.move_to(*pose_d_to_actuators(*pose))

    @property
    def poses_v(self) -> np.ndarray:
        return np.asarray(self._poses, dtype=float).reshape(-1, 3)

    @property
    def powers_w(self) -> np.ndarray:
        return np.asarray(self._powers, dtype=float).reshape(len(self._powers), -1)

    def channel_points_v(self) -> tuple[np.ndarray, np.ndarray]:
        """Every reading's ``x`` (n,) and each channel's frame ``y`` (n, N)."""
        poses = self.poses_v
        return poses[:, 0], poses[:, 1:2] + poses[:, 2:3] * self.levers[None, :]


def mean_log_score(powers_w: np.ndarray, reference_w: np.ndarray) -> np.ndarray:
    """Mean over channels of ``log(P / reference)`` (floored): the shared first-light score."""
    ref = np.maximum(reference_w, 1e-300)
    return np.log(np.maximum(powers_w, _LOG_FLOOR_REL * ref) / ref).mean(axis=-1)


def worst_log_score(powers_w: np.ndarray, reference_w: np.ndarray) -> np.ndarray:
    """Minimum over channels of ``log(P / reference)`` (floored): the worst channel."""
    ref = np.maximum(reference_w, 1e-300)
    return np.log(np.maximum(powers_w, _LOG_FLOOR_REL * ref) / ref).min(axis=-1)


def array_cross_seed(measure: ArraySampler, params: CrossSeedParams) -> None:
    """The paper's 7-point cross-scan at zero tilt, choosing by the mean log power."""
    line_y = params.seed_line_y_v
    first = np.array([measure(x, line_y, 0.0) for x in params.seed_grid_v])
    x_best = params.seed_grid_v[int(np.argmax(mean_log_score(first, first.max(axis=0))))]
    for y in params.seed_grid_v:
        if y != line_y:
            measure(x_best, y, 0.0)


def fit_channel_peak(
    x_v: np.ndarray, y_v: np.ndarray, powers_w: np.ndarray, weights: np.ndarray
) -> tuple[float, float, float, bool]:
    """Weighted log-quadratic fit ``log P = c + b.r + r^T A r`` of one channel.

    Args:
        x_v, y_v: the points in the channel's frame (V).
        powers_w: the channel's readings (W).
        weights: least-squares weights (0 drops a point).

    Returns:
        ``(x_peak_v, y_peak_v, log_peak, ok)``: the fitted maximum, or the best
        reading with ``ok=False`` when the fit has no maximum (too few points,
        not concave).
    """
    best = int(np.argmax(powers_w))
    fallback = (float(x_v[best]), float(y_v[best]), math.log(max(powers_w[best], 1e-300)), False)
    use = weights > 0
    if use.sum() < 6:
        return fallback
    x0, y0 = float(x_v[best]), float(y_v[best])
    dx, dy = x_v[use] - x0, y_v[use] - y0
    floor = _LOG_FLOOR_REL * float(powers_w.max())
    target = np.log(np.maximum(powers_w[use], floor))
    design = np.column_stack([np.ones_like(dx), dx, dy, dx * dx, dy * dy, dx * dy])
    w = np.sqrt(weights[use])
    coef, *_ = np.linalg.lstsq(design * w[:, None], target * w, rcond=None)
    c, bx, by, axx, ayy, axy = coef
    hessian = np.array([[2 * axx, axy], [axy, 2 * ayy]])
    if not (hessian[0, 0] < 0 and np.linalg.det(hessian) > 0):
        return fallback
    peak = -np.linalg.solve(hessian, [bx, by])
    log_peak = c + 0.5 * float(np.dot([bx, by], peak))
    return (x0 + float(peak[0]), y0 + float(peak[1]), float(log_peak), True)


def solve_pose(
    peaks_v: np.ndarray, levers: np.ndarray, weights: np.ndarray | None = None
) -> tuple[float, float, float]:
    """Rigid-pose least squares: the ``(x, y, d)`` putting each channel on its peak.

    Minimises ``sum_k w_k [(x - px_k)^2 + (y + lever_k d - py_k)^2]``: ``x`` is
    the weighted mean of the peaks' X, ``(y, d)`` the weighted line fit of the
    peaks' Y against the levers (``d = 0`` when all levers are equal).

    Args:
        peaks_v: ``(N, 2)`` each channel's peak in its own frame (V).
        levers: ``(N,)`` each channel's ``u_k / baseline``.
        weights: ``(N,)`` non-negative weights (None: all 1).
    """
    peaks_v = np.asarray(peaks_v, float)
    levers = np.asarray(levers, float)
    w = np.ones(len(levers)) if weights is None else np.asarray(weights, float)
    if not w.sum() > 0:
        w = np.ones(len(levers))
    x_v = float(np.average(peaks_v[:, 0], weights=w))
    lever_mean = float(np.average(levers, weights=w))
    spread = float(np.average((levers - lever_mean) ** 2, weights=w))
    y_mean = float(np.average(peaks_v[:, 1], weights=w))
    if spread <= 1e-12:
        return (x_v, y_mean, 0.0)
    d_v = float(np.average((levers - lever_mean) * (peaks_v[:, 1] - y_mean), weights=w)) / spread
    return (x_v, y_mean - lever_mean * d_v, d_v)


class CompassParams(AlignerParams):
    """A compass (Fix-Grad-like) refinement in ``(x, y, d)`` on the worst channel."""

    refine_step_v: float = Field(
        1.0, gt=0.0, le=30.0, description="Initial compass step (V) in x and y."
    )
    refine_min_step_v: float = Field(
        1.0, gt=0.0, le=30.0, description="Smallest compass step (V) still tried."
    )
    refine_d_ratio: float = Field(
        2.0, gt=0.0, le=10.0, description="Step in d = y2 - y1 over the step in x and y."
    )
    refine_reduction: float = Field(
        0.5, gt=0.0, lt=1.0, description="Factor applied to the step when nothing improves."
    )
    refine_max_iterations: int = Field(
        12, ge=0, le=1000, description="Cap on compass iterations (6 readings each)."
    )


def compass_refine(
    measure: ArraySampler,
    pose_v: tuple[float, float, float],
    current: float,
    reference_w: np.ndarray,
    params: CompassParams,
) -> tuple[tuple[float, float, float], float]:
    """Compass search maximising :func:`worst_log_score` from a measured ``pose_v``."""
    step = params.refine_step_v
    iterations = 0
    bounds = measure.stage.bounds_v
    min_step, cap = params.refine_min_step_v - _STEP_TOL_V, params.refine_max_iterations
    while step >= min_step and iterations < cap:
        iterations += 1
        x, y, d = pose_v
        sd = step * params.refine_d_ratio
        candidates = [(x + step, y, d), (x - step, y, d), (x, y + step, d), (x, y - step, d),
                      (x, y, d + sd), (x, y, d - sd)]
        best_pose, best_score = None, current
        for candidate in candidates:
            feasible = feasible_pose_d(*candidate, bounds)
            if np.allclose(feasible, pose_v):
                continue
            score = float(worst_log_score(measure(*feasible), reference_w))
            if score > best_score:
                best_pose, best_score = feasible, score
        if best_pose is None:
            step *= params.refine_reduction
        else:
            pose_v, current = best_pose, best_score
    return pose_v, current


@register
class ArrayPeakFit(ArrayAligner):
    """Per-channel log-quadratic peak fits, a rigid-pose solve, a worst-channel refinement."""

    name = "array_peak_fit"

    class Params(CrossSeedParams, CompassParams):
        """Array peak-fit hyperparameters (beyond the paper)."""

        stencil_half_v: float = Field(
            6.0, gt=0.0, le=30.0, description="Half spacing (V) of the fit stencil in x and y."
        )
        fit_iterations: int = Field(
            3, ge=1, le=10, description="Stencil + fit + pose solve rounds."
        )
        fit_radius_v: float = Field(
            24.0, gt=0.0, le=120.0,
            description="Points farther than this (V) from a channel's best reading "
            "are not fitted.",
        )

    def _search(self, stage: ArrayStage, rng: np.random.Generator) -> None:
        p = self.params
        measure = ArraySampler(stage)
        array_cross_seed(measure, p)
        powers = measure.powers_w
        best = int(np.argmax(mean_log_score(powers, powers.max(axis=0))))
        pose = tuple(measure.poses_v[best])
        h = p.stencil_half_v
        offsets = ((h, 0.0), (-h, 0.0), (0.0, h), (0.0, -h), (h, h), (-h, -h), (h, -h))
        for _ in range(p.fit_iterations):
            for ox, oy in offsets:
                measure(pose[0] + ox, pose[1] + oy, pose[2])
            pose = self._solve(measure)
            measure(*pose)
        powers = measure.powers_w
        reference = powers.max(axis=0)
        scores = worst_log_score(powers, reference)
        best = int(np.argmax(scores))
        pose, current = tuple(measure.poses_v[best]), float(scores[best])
        pose, _ = compass_refine(measure, pose, current, reference, p)
        measure.move(*pose)

    def _solve(self, measure: ArraySampler) -> tuple[float, float, float]:
        """Fit every channel in its frame and solve the rigid pose (made feasible)."""
        x_v, y_frames = measure.channel_points_v()
        powers = measure.powers_w
        peaks, weights = [], []
        for k in range(powers.shape[1]):
            y_v = y_frames[:, k]
            best = int(np.argmax(powers[:, k]))
            near = np.hypot(x_v - x_v[best], y_v - y_v[best]) <= self.params.fit_radius_v
            relative = powers[:, k] / max(powers[best, k], 1e-300)
            px, py, _, ok = fit_channel_peak(x_v, y_v, powers[:, k], np.where(near, relative, 0.0))
            peaks.append((px, py))
            weights.append(1.0 if ok else 0.1)
        pose = solve_pose(np.array(peaks), measure.levers, np.array(weights))
        return feasible_pose_d(*pose, measure.stage.bounds_v)

    def max_steps(self) -> int:
        p = self.params
        return p.seed_steps() + 8 * p.fit_iterations + 6 * p.refine_max_iterations


@register
class ArrayFixGrad(ArrayAligner):
    """Paper-style baseline: Fix-Grad on one end channel, compass on the other, tilt from both.

    1. Fix-Grad (paper Algorithm 7, these params) on channel 0 at zero tilt,
       through :class:`~algorithms.array_stage.ChannelView`: its optimum
       ``(x_a, y_a)``.
    2. Fix-Grad's compass loop (no new seed) on channel ``N - 1`` from there,
       still at zero tilt: ``(x_b, y_b)``.
    3. The pose ``x = (x_a + x_b) / 2`` and the ``(y, d)`` with
       ``y + lever_0 d = y_a`` and ``y + lever_{N-1} d = y_b`` (made feasible).

    With one channel only step 1 runs: the trace is Fix-Grad's.
    """

    name = "array_fix_grad"

    class Params(FixGrad.Params):
        """Fix-Grad's hyperparameters (paper defaults), used for both end channels."""

        max_iterations: int = Field(
            350, ge=1, le=50_000,
            description="Safety cap on iterations of each climb (4 steps each; two climbs). "
            "Lower than Fix-Grad's 500 so the worst case stays under 3,000 steps; "
            "it never binds on the simulated dies.",
        )

    def _search(self, stage: ArrayStage, rng: np.random.Generator) -> None:
        p = self.params
        first, last = 0, stage.channels - 1
        view = ChannelView(stage, first)
        FixGrad(p)._search(view, rng)
        x_a, y_a = view.position_v
        if last == first:
            return
        view = ChannelView(stage, last)
        x_b, y_b = _compass_2d(view, x_a, y_a, p)
        levers = stage.geometry.levers()
        pose = solve_pose(np.array([(x_a, y_a), (x_b, y_b)]), levers[[first, last]])
        stage.move_to(*pose_d_to_actuators(*feasible_pose_d(*pose, stage.bounds_v)))

    def max_steps(self) -> int:
        p = self.params
        return p.seed_steps() + 2 * (int(p.remeasure_start) + 4 * p.max_iterations)


def _compass_2d(
    view: ChannelView, x_v: float, y_v: float, p: FixGrad.Params
) -> tuple[float, float]:
    """Fix-Grad's loop (Algorithm 7 lines 11-20) on one channel from a known start."""
    from algorithms.raster import in_bounds
    from algorithms.stage import best_of, sample

    current = sample(view, x_v, y_v) if p.remeasure_start else None
    x, y = (current[0], current[1]) if current is not None else (x_v, y_v)
    p_current = current[2] if current is not None else -math.inf
    delta, skip, bounds = p.initial_step_v, p.out_of_bounds == "skip", view.bounds_v
    iterations = 0
    while delta >= p.min_step_v - _STEP_TOL_V and iterations < p.max_iterations:
        iterations += 1
        targets = ((x + delta, y), (x - delta, y), (x, y + delta), (x, y - delta))
        neighbours = [sample(view, tx, ty) for tx, ty in targets
                      if not skip or (in_bounds(tx, bounds) and in_bounds(ty, bounds))]
        best = best_of(neighbours) if neighbours else None
        if best is not None and best[2] > p_current:
            x, y, p_current = best
        else:
            delta *= p.step_reduction
    return x, y


__all__ = [
    "ArrayAligner",
    "ArrayFixGrad",
    "ArrayPeakFit",
    "ArraySampler",
    "PAPER_SEED_GRID_V",
    "array_cross_seed",
    "compass_refine",
    "fit_channel_peak",
    "solve_pose",
]
