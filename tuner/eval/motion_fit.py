"""Fit the timing model (paper Eq. 2-3) to measured move latencies, and the pattern to measure them.

A bench's regime is two numbers and a strategy: the slew rate ``v`` (V/s), the
settling time ``t_settle`` (s) and whether a move that lowers x or y costs a reset
(:mod:`algorithms.motion`). Under a strategy ``H`` every move ``i`` from ``c_i`` to
``t_i`` has a path length ``d_i(H)`` and a number of settles ``n_i(H)``:

* ``compensated``: ``d = |t - c|``, ``n = 1``;
* ``reset``, when a coordinate lowers: ``d = |c| + |t|``, ``n = 2``;
* ``approach``, when a coordinate lowers: ``d = |a - c| + |t - a|``, ``n = 1``
  (``a``: the target less the margin on each lowering axis, clamped at 0 V);

so its latency is linear in the unknowns: ``latency_i = d_i / v + n_i t_settle``.
:func:`fit_motion` fits ``1 / v`` and ``t_settle`` by least squares on the moves
that were not delayed. What delays a move (a garbage-collector pause, a retried
query, a late wake-up of a loaded machine, in the client or the controller) only
ever adds time, and on a busy computer it can touch most moves, so a fit of the
mean (or of the median) carries the typical delay into the settle. The fit
starts from the lower envelope of the latencies instead (quantile regression at
:data:`ENVELOPE_QUANTILE`, a linear programme), then alternates ordinary least
squares on the inliers with a new inlier set (residuals within
:data:`OUTLIER_MADS` robust standard deviations of the inliers' fit) until the
set stops changing: the undelayed moves, a tight cluster on the envelope, stay;
the delayed ones are outliers. With symmetric noise the set grows back to every
move but the far ones, as a trimmed fit. The final least squares gives the
constants and their 95 % intervals (Student's t on the residual variance).
Without a strategy given, ``compensated`` and ``reset`` are both fitted and the
one whose latencies lie closest to a lower envelope (the smaller pinball loss of
the envelope fit) is kept.

:func:`calibration_pattern` designs the moves: along each axis in turn (the other
held mid-range), up from a base by lengths spread geometrically over the travel
and back down by the same length, a move to the current position among them, in
a seeded shuffled order, inside the bench limits, ending where it started.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from tuner.errors import CalibrationError

#: Residuals beyond this many robust standard deviations (1.4826 MAD) are outliers.
OUTLIER_MADS = 5.0
#: Quantile of the latencies the first fit follows (their lower envelope).
ENVELOPE_QUANTILE = 0.05
#: Most rounds of refitting the inliers before the set is taken as it is.
MAX_INLIER_ROUNDS = 25
#: Smallest robust residual scale (s): below it, timer resolution is the noise.
MIN_RESIDUAL_SCALE_S = 2e-4
#: Fewest moves a fit accepts (two unknowns and an interval need more than two).
MIN_MOVES = 6
#: Default number of move lengths per axis of the designed pattern.
DEFAULT_LENGTHS = 8
#: Most moves a designed pattern may have.
MAX_PATTERN_MOVES = 400
#: The strategies :func:`fit_motion` chooses between when none is given.
DETECTED_STRATEGIES: tuple[str, ...] = ("compensated", "reset")


@dataclass(frozen=True)
class MoveSample:
    """One timed move.

    Attributes:
        from_v: ``(x, y)`` before the move, in volts.
        to_v: ``(x, y)`` after the move, in volts.
        latency_s: wall seconds from the first setpoint to the settled readback.
    """

    from_v: tuple[float, float]
    to_v: tuple[float, float]
    latency_s: float


@dataclass(frozen=True)
class MotionFit:
    """The fitted constants of one strategy.

    Attributes:
        hysteresis: the strategy fitted (``compensated``, ``reset`` or ``approach``).
        margin_v: the approach margin used (``approach`` only, else 0).
        slew_v_per_s: fitted slew rate (V/s).
        slew_ci95_v_per_s: 95 % interval of the slew rate (V/s).
        settle_s: fitted settling time (s).
        settle_ci95_s: 95 % interval of the settling time (s).
        n_moves: moves given.
        n_outliers: moves left out of the final fit as outliers.
        rms_residual_s: root mean square residual of the inliers (s).
        rss_s2: residual sum of squares of the inliers (s^2).
        residuals_s: every move's residual (measured - fitted), outliers included (s).
        predicted_s: every move's fitted latency (s).
        outlier: which moves were left out.
        alternatives: residual RMS (s) of each strategy tried, when one was chosen.
        envelope_loss_s: pinball loss (s) of the lower-envelope fit; the strategy with
            the smallest is chosen.
    """

    hysteresis: str
    margin_v: float
    slew_v_per_s: float
    slew_ci95_v_per_s: tuple[float, float]
    settle_s: float
    settle_ci95_s: tuple[float, float]
    n_moves: int
    n_outliers: int
    rms_residual_s: float
    rss_s2: float
    residuals_s: np.ndarray = field(repr=False)
    predicted_s: np.ndarray = field(repr=False)
    outlier: np.ndarray = field(repr=False)
    alternatives: dict[str, float] = field(default_factory=dict)
    envelope_loss_s: float = 0.0

    def record(self) -> dict[str, object]:
        """Plain values for a regime file's ``calibration`` block."""
        return {
            "hysteresis_fitted": self.hysteresis,
            "slew_v_per_s": self.slew_v_per_s,
            "slew_ci95_v_per_s": [float(v) for v in self.slew_ci95_v_per_s],
            "settle_s": self.settle_s,
            "settle_ci95_s": [float(v) for v in self.settle_ci95_s],
            "n_moves": self.n_moves,
            "n_outliers": self.n_outliers,
            "rms_residual_s": self.rms_residual_s,
            "strategy_rms_residual_s": {k: float(v) for k, v in self.alternatives.items()},
        }

    def table(self) -> str:
        """The fit as a small text table."""
        lines = [
            f"{'constant':14} {'fit':>12} {'95 % interval':>27}",
            (f"{'slew_v_per_s':14} {self.slew_v_per_s:12.5g} "
             f"{self.slew_ci95_v_per_s[0]:13.5g} - {self.slew_ci95_v_per_s[1]:<11.5g}"),
            (f"{'settle_s':14} {self.settle_s:12.5g} "
             f"{self.settle_ci95_s[0]:13.5g} - {self.settle_ci95_s[1]:<11.5g}"),
            f"hysteresis {self.hysteresis}"
            + (f" (margin {self.margin_v:g} V)" if self.hysteresis == "approach" else "")
            + (" chosen by the lower-envelope fit (residual RMS: " + ", ".join(
                f"{k} {v * 1e3:.3g} ms" for k, v in self.alternatives.items()) + ")"
               if self.alternatives else " (given)"),
            (f"moves {self.n_moves}, delayed or outlying moves left out {self.n_outliers}, "
             f"residual RMS {self.rms_residual_s * 1e3:.3g} ms"),
        ]
        return "\n".join(lines)


def path_terms(
    from_v: np.ndarray, to_v: np.ndarray, hysteresis: str, margin_v: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Path length (V) and number of settles of each move under a strategy (Eq. 2-3).

    Args:
        from_v: ``(n, 2)`` positions before each move, in volts.
        to_v: ``(n, 2)`` positions after each move, in volts.
        hysteresis: ``compensated``, ``reset`` or ``approach``.
        margin_v: the approach margin (``approach`` only).

    Returns:
        ``(distance_v, settles)``, each ``(n,)``.
    """
    direct_v = np.hypot(*(to_v - from_v).T)
    settles = np.ones(len(to_v))
    if hysteresis == "compensated":
        return direct_v, settles
    lowered = to_v < from_v
    lowers = lowered.any(axis=1)
    if hysteresis == "reset":
        detour_v = np.hypot(*from_v.T) + np.hypot(*to_v.T)
        return np.where(lowers, detour_v, direct_v), np.where(lowers, 2.0, 1.0)
    if hysteresis == "approach":
        approach_v = np.where(lowered, np.maximum(to_v - margin_v, 0.0), to_v)
        detour_v = np.hypot(*(approach_v - from_v).T) + np.hypot(*(to_v - approach_v).T)
        return np.where(lowers, detour_v, direct_v), settles
    raise CalibrationError(
        f"hysteresis {hysteresis!r} is not one of compensated, reset, approach"
    )


def _arrays(samples: Sequence[MoveSample]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from_v = np.array([s.from_v for s in samples], dtype=float).reshape(-1, 2)
    to_v = np.array([s.to_v for s in samples], dtype=float).reshape(-1, 2)
    latency_s = np.array([s.latency_s for s in samples], dtype=float)
    return from_v, to_v, latency_s


def fit_motion(
    samples: Sequence[MoveSample], hysteresis: str | None = None, margin_v: float = 0.0
) -> MotionFit:
    """Fit slew and settle to timed moves (see the module docstring).

    Args:
        samples: the timed moves.
        hysteresis: the strategy to fit; None: the better of compensated and reset.
        margin_v: the approach margin (``approach`` only).

    Raises:
        CalibrationError: too few moves, non-finite latencies, or moves that cannot
            separate slew from settle (all the same length); the message says which.
    """
    from_v, to_v, latency_s = _arrays(samples)
    if len(latency_s) < MIN_MOVES:
        raise CalibrationError(
            f"{len(latency_s)} timed moves; expected at least {MIN_MOVES} to fit slew and settle"
        )
    if not np.all(np.isfinite(latency_s)) or np.any(latency_s < 0):
        bad = latency_s[~(np.isfinite(latency_s) & (latency_s >= 0))][0]
        raise CalibrationError(f"move latency {float(bad):g} s; expected finite seconds >= 0")
    if hysteresis:
        return _fit_one(from_v, to_v, latency_s, hysteresis, margin_v)
    fits, failures = [], []
    for strategy in DETECTED_STRATEGIES:  # a strategy that cannot fit is not the bench's
        try:
            fits.append(_fit_one(from_v, to_v, latency_s, strategy, margin_v))
        except CalibrationError as exc:
            failures.append(f"{strategy}: {exc}")
    if not fits:
        raise CalibrationError("; ".join(failures))
    best = min(fits, key=lambda f: f.envelope_loss_s)
    alternatives = {f.hysteresis: f.rms_residual_s for f in fits}
    return MotionFit(**{**best.__dict__, "alternatives": alternatives})


def _fit_one(
    from_v: np.ndarray, to_v: np.ndarray, latency_s: np.ndarray, hysteresis: str,
    margin_v: float,
) -> MotionFit:
    distance_v, settles = path_terms(from_v, to_v, hysteresis, margin_v)
    design = np.column_stack([distance_v, settles])
    if np.linalg.matrix_rank(design) < 2:
        raise CalibrationError(
            "the timed moves all have the same length; expected moves of several lengths "
            "to separate the slew rate from the settling time"
        )
    inlier, envelope_loss_s = undelayed_moves(design, latency_s)
    outlier = ~inlier
    coef, cov, rss = _ols(design[inlier], latency_s[inlier])
    dof = int(inlier.sum()) - 2
    half = stats.t.ppf(0.975, dof) * np.sqrt(np.diag(cov))
    k_low, k_high = coef[0] - half[0], coef[0] + half[0]
    if coef[0] <= 0:
        raise CalibrationError(
            f"the fitted time per volt is {coef[0]:.3g} s/V (not positive); expected "
            "latencies that grow with the move length"
        )
    slew_ci = (1.0 / k_high, 1.0 / k_low if k_low > 0 else math.inf)
    predicted_s = design @ coef
    return MotionFit(
        hysteresis=hysteresis, margin_v=margin_v if hysteresis == "approach" else 0.0,
        slew_v_per_s=float(1.0 / coef[0]), slew_ci95_v_per_s=slew_ci,
        settle_s=float(coef[1]), settle_ci95_s=(float(coef[1] - half[1]),
                                                float(coef[1] + half[1])),
        n_moves=len(latency_s), n_outliers=int(outlier.sum()),
        rms_residual_s=float(math.sqrt(rss / inlier.sum())), rss_s2=float(rss),
        residuals_s=latency_s - predicted_s, predicted_s=predicted_s, outlier=outlier,
        envelope_loss_s=envelope_loss_s,
    )


def undelayed_moves(design: np.ndarray, latency_s: np.ndarray) -> tuple[np.ndarray, float]:
    """Which moves the fit keeps: the envelope's cluster, refitted to a fixed point.

    Args:
        design: ``(n, 2)`` path lengths (V) and settles of each move.
        latency_s: ``(n,)`` measured latencies (s).

    Returns:
        A boolean mask of the inliers (at least three moves, of two lengths or more),
        and the envelope's pinball loss (s), how far the moves lie from any lower envelope.
    """
    coef = quantile_fit(design, latency_s, ENVELOPE_QUANTILE)
    residual_s = latency_s - design @ coef
    loss_s = float(np.sum(np.maximum(ENVELOPE_QUANTILE * residual_s,
                                     (ENVELOPE_QUANTILE - 1.0) * residual_s)))
    inlier = _enough(residual_s <= 1e-12, residual_s, design)  # on or below the envelope
    for _ in range(MAX_INLIER_ROUNDS):
        scale_s = max(_robust_scale(residual_s[inlier]), MIN_RESIDUAL_SCALE_S)
        new = _enough(np.abs(residual_s) <= OUTLIER_MADS * scale_s, residual_s, design)
        if np.array_equal(new, inlier):
            break
        inlier = new
        coef, *_ = np.linalg.lstsq(design[inlier], latency_s[inlier], rcond=None)
        residual_s = latency_s - design @ coef
    return inlier, loss_s


def _enough(inlier: np.ndarray, residual_s: np.ndarray, design: np.ndarray) -> np.ndarray:
    """``inlier`` grown by the next-lowest residuals until it can be fitted with an interval."""
    inlier = inlier.copy()
    for index in np.argsort(np.abs(residual_s)):
        if inlier.sum() >= 3 and np.linalg.matrix_rank(design[inlier]) == 2:
            break
        inlier[index] = True
    return inlier


def quantile_fit(design: np.ndarray, y: np.ndarray, quantile: float) -> np.ndarray:
    """Linear quantile regression with non-negative coefficients (the pinball loss
    minimised exactly, as a linear programme).

    Args:
        design: ``(n, p)`` regressors.
        y: ``(n,)`` observations.
        quantile: in (0, 1); small values follow the lower envelope of ``y``.

    Returns:
        The ``p`` coefficients, each >= 0.
    """
    n, p = design.shape
    cost = np.concatenate([np.zeros(p), np.full(n, quantile), np.full(n, 1.0 - quantile)])
    equality = np.hstack([design, np.eye(n), -np.eye(n)])
    bounds = [(0.0, None)] * (p + 2 * n)  # seconds per volt and per settle are not negative
    result = optimize.linprog(cost, A_eq=equality, b_eq=y, bounds=bounds, method="highs")
    if not result.success:  # an LP this small and always feasible; fall back to least squares
        return np.linalg.lstsq(design, y, rcond=None)[0]
    return result.x[:p]


def _robust_scale(residual_s: np.ndarray) -> float:
    return float(stats.median_abs_deviation(residual_s, scale="normal"))


def _ols(design: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares coefficients, their covariance and the residual sum of squares."""
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    rss = float(np.sum((y - design @ coef) ** 2))
    dof = max(1, len(y) - design.shape[1])
    cov = (rss / dof) * np.linalg.inv(design.T @ design)
    return coef, cov, rss


def calibration_pattern(
    x_range_v: tuple[float, float],
    y_range_v: tuple[float, float],
    start_v: tuple[float, float],
    n_lengths: int = DEFAULT_LENGTHS,
    repeats: int = 1,
    seed: int = 0,
) -> list[tuple[float, float]]:
    """The designed moves of a calibration, in order (the last returns to ``start_v``).

    Args:
        x_range_v: ``(min, max)`` travel of x in stage volts.
        y_range_v: ``(min, max)`` travel of y in stage volts.
        start_v: where the stage is; the pattern ends there.
        n_lengths: move lengths per axis (geometric from 1 % to 90 % of the travel).
        repeats: how many times each up-and-down pair is made.
        seed: order of the pairs (shuffled, reproducible).

    Raises:
        CalibrationError: a bad count, an empty range, or more than
            :data:`MAX_PATTERN_MOVES` moves.
    """
    if n_lengths < 2 or repeats < 1:
        raise CalibrationError(
            f"n_lengths={n_lengths}, repeats={repeats}; expected n_lengths >= 2, repeats >= 1"
        )
    ranges = (tuple(map(float, x_range_v)), tuple(map(float, y_range_v)))
    for name, (low, high) in zip("xy", ranges):
        if not low < high:
            raise CalibrationError(f"axis {name} range {low:g}-{high:g} V is empty")
    n_moves = 2 * 2 * (n_lengths + 1) * repeats + 3
    if n_moves > MAX_PATTERN_MOVES:
        raise CalibrationError(
            f"{n_moves} moves ({n_lengths} lengths x {repeats} repeats); expected at most "
            f"{MAX_PATTERN_MOVES}"
        )
    rng = np.random.default_rng(seed)
    moves: list[tuple[float, float]] = []
    for axis in (0, 1):
        low, high = ranges[axis]
        other_low, other_high = ranges[1 - axis]
        span = high - low
        base = low + 0.05 * span
        other = 0.5 * (other_low + other_high)
        lengths = np.concatenate([[0.0], np.geomspace(0.01 * span, 0.9 * span, n_lengths)])
        pairs = np.repeat(lengths, repeats)
        rng.shuffle(pairs)
        moves.append(_point(axis, base, other))
        for length in pairs:
            moves.append(_point(axis, min(base + length, high), other))
            moves.append(_point(axis, base, other))
    moves.append((float(start_v[0]), float(start_v[1])))
    return moves


def _point(axis: int, along: float, other: float) -> tuple[float, float]:
    return (float(along), float(other)) if axis == 0 else (float(other), float(along))
