"""Search hints: a predicted optimum and its uncertainty, handed to :meth:`Aligner.run`.

On a wafer the dies are not independent: a spatial model of the dies aligned
so far predicts where the next die's optimum lies (``tuner.wafer.predictor``).
A :class:`SearchHint` carries that prediction to the aligner through
``Aligner.run(stage, seed, hint)`` only, so a production controller passes
its own prediction the same way.

Each hint-aware aligner replaces its first-light pattern (the 7-point
cross-scan seed, the coarse cross, Global BO's Latin hypercube) by the same
pattern centred on the prediction and spanning ``+- span_sigma * sigma_v``. If
that pattern sees no light (:func:`found_light`), the aligner runs its unhinted
first-light pattern as well and continues from the best of both: a wrong hint
costs the hinted pattern's steps, never the die. Raster scans ignore hints.

Units: volts (0-120 V = 15 um, 8 V/um); powers in watts.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from algorithms.errors import ConfigError


@dataclass(frozen=True)
class SearchHint:
    """Where the optimum probably is.

    Attributes:
        x_v: predicted optimum X (V).
        y_v: predicted optimum Y (V).
        sigma_v: 1-sigma uncertainty of the prediction per axis (V), > 0.
        power_w: expected peak power (W), e.g. the median of the dies so far;
            ``None``: unknown (first light is then judged relative to the
            pattern's own dimmest reading).
        span_sigma: the hinted pattern spans ``+- span_sigma * sigma_v``.
        points_per_line: points on each line of a hinted cross (odd, >= 3).
        light_fraction: the hinted pattern found light when its best reading is
            at least this fraction of ``power_w``.
        light_ratio: without ``power_w``: light when the best reading exceeds
            this many times the dimmest one.
    """

    x_v: float
    y_v: float
    sigma_v: float
    power_w: float | None = None
    span_sigma: float = 2.5
    points_per_line: int = 5
    light_fraction: float = 0.2
    light_ratio: float = 20.0

    def __post_init__(self) -> None:
        for name in ("x_v", "y_v"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"SearchHint.{name} must be finite, got {getattr(self, name)!r}")
        if not (math.isfinite(self.sigma_v) and self.sigma_v > 0.0):
            raise ConfigError(f"SearchHint.sigma_v must be finite and > 0 V, got {self.sigma_v!r}")
        if self.power_w is not None and not (math.isfinite(self.power_w) and self.power_w > 0.0):
            raise ConfigError(f"SearchHint.power_w must be > 0 W or None, got {self.power_w!r}")
        if not (isinstance(self.points_per_line, int) and self.points_per_line >= 3):
            raise ConfigError(
                f"SearchHint.points_per_line must be an int >= 3, got {self.points_per_line!r}"
            )
        if not self.span_sigma > 0.0:
            raise ConfigError(f"SearchHint.span_sigma must be > 0, got {self.span_sigma!r}")

    @property
    def half_span_v(self) -> float:
        """Half-width (V) of the hinted pattern: ``span_sigma * sigma_v``."""
        return self.span_sigma * self.sigma_v

    def widened(self, factor: float) -> SearchHint:
        """The same hint with ``sigma_v`` multiplied by ``factor``."""
        return SearchHint(self.x_v, self.y_v, self.sigma_v * factor, self.power_w,
                          self.span_sigma, self.points_per_line, self.light_fraction,
                          self.light_ratio)


def hint_axis_v(centre_v: float, hint: SearchHint, bounds_v: tuple[float, float],
                count: int | None = None) -> list[float]:
    """``count`` (default ``hint.points_per_line``) evenly spaced drive voltages (V)
    spanning ``centre_v +- hint.half_span_v``, shifted (not clipped) to stay in bounds.

    When the span is wider than the travel, the whole travel is covered.
    """
    low, high = bounds_v
    n = count or hint.points_per_line
    half = min(hint.half_span_v, 0.5 * (high - low))
    start = min(max(centre_v - half, low), high - 2.0 * half)
    return [start + 2.0 * half * i / (n - 1) for i in range(n)]


def hint_box_v(hint: SearchHint, bounds_v: tuple[float, float]
               ) -> tuple[tuple[float, float], tuple[float, float]]:
    """The box ``prediction +- half_span_v`` per axis, shifted into bounds (V)."""
    x_axis = hint_axis_v(hint.x_v, hint, bounds_v, 2)
    y_axis = hint_axis_v(hint.y_v, hint, bounds_v, 2)
    return (x_axis[0], x_axis[1]), (y_axis[0], y_axis[1])


def found_light(powers_w: Sequence[float], hint: SearchHint, min_floor_w: float = 1e-12) -> bool:
    """Whether a hinted pattern's readings (W) saw the coupling peak.

    With ``hint.power_w``: the best reading is at least ``light_fraction`` of
    it. Without: the best reading exceeds ``light_ratio`` times the dimmest
    (floored at ``min_floor_w``).
    """
    if not powers_w:
        return False
    best_w = max(powers_w)
    if hint.power_w is not None:
        return best_w >= hint.light_fraction * hint.power_w
    return best_w > hint.light_ratio * max(min(powers_w), min_floor_w)
