"""The motion model of the card as an aligner may see it: slew, settle, hysteresis strategy.

The tuner's operating regimes (``tuner`` side) are built on this model, and an
exported config carries its constants, so a regime-aware aligner (one that
plans its moves by what they cost) gets the same numbers on the controller as in
the simulation, without ever importing the tuner.

Cost of a move from ``c`` to ``t`` (paper Eq. 2-3, plus the approach strategy):

* ``"compensated"`` (the paper's NH regimes), and every strategy when neither
  coordinate decreases: ``|t - c| / v + t_settle``;
* ``"reset"`` (the paper's H regimes) when ``x_t < x_c`` or ``y_t < y_c``: the
  card returns to the origin, settles, then moves forward to the target:
  ``(|c| + |t|) / v + 2 t_settle``;
* ``"approach"`` when ``x_t < x_c`` or ``y_t < y_c``: the card first goes to
  the target less ``margin_v`` on each axis that decreases (clamped at 0 V),
  then forward to the target: ``(|a - c| + |t - a|) / v + t_settle``. The turn
  at ``a`` is charged no settling time: nothing is measured there and the drive
  reverses at its slew rate; the one settle is at the target.

Distances are Euclidean (all axes are driven at once); the same rules hold
for any number of actuators (X, Y1, Y2 of a fiber array: a reset when any of
them lowers). Every commanded move
costs its settling time, a move to the current position included.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from algorithms.errors import ConfigError

HysteresisStrategy = Literal["reset", "compensated", "approach"]
HYSTERESIS_STRATEGIES: tuple[str, ...] = ("reset", "compensated", "approach")


@dataclass(frozen=True)
class MotionModel:
    """Slew rate, settling time and hysteresis strategy of one card set-up.

    Attributes:
        slew_v_per_s: effective slew rate of the piezo drive in V/s.
        settle_s: settling time after each move in seconds.
        hysteresis: ``"reset"`` (back to the origin before every move that lowers
            x or y), ``"compensated"`` (no penalty) or ``"approach"`` (come in
            from below by ``margin_v`` on each axis that lowers).
        margin_v: approach margin in volts (``"approach"`` only).
    """

    slew_v_per_s: float
    settle_s: float
    hysteresis: HysteresisStrategy = "compensated"
    margin_v: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.slew_v_per_s) and self.slew_v_per_s > 0):
            raise ConfigError(
                f"slew_v_per_s must be a positive number of V/s, got {self.slew_v_per_s!r}"
            )
        if not (np.isfinite(self.settle_s) and self.settle_s >= 0):
            raise ConfigError(
                f"settle_s must be a non-negative number of seconds, got {self.settle_s!r}"
            )
        if self.hysteresis not in HYSTERESIS_STRATEGIES:
            raise ConfigError(
                f"hysteresis {self.hysteresis!r} is not one of "
                f"{', '.join(HYSTERESIS_STRATEGIES)}"
            )
        if not (np.isfinite(self.margin_v) and self.margin_v >= 0):
            raise ConfigError(f"margin_v must be >= 0 V, got {self.margin_v!r}")

    def move_times_s(
        self, moves_v: np.ndarray, start_v: tuple[float, float] = (0.0, 0.0)
    ) -> np.ndarray:
        """Time of each move of a sequence, in seconds.

        Args:
            moves_v: ``(n, d)`` commanded targets in volts, in order (``d = 2``
                for X and Y; any number of actuators works the same way).
            start_v: position before the first move, in volts (``d`` values).

        Returns:
            ``(n,)`` seconds per move, settling included.
        """
        start = np.asarray(start_v, dtype=float).reshape(-1)
        targets = np.asarray(moves_v, dtype=float).reshape(-1, start.size)
        if len(targets) == 0:
            return np.zeros(0)
        currents = np.vstack([start, targets[:-1]])
        return self._times(currents, targets)

    def costs_from_s(self, current_v: tuple[float, float], targets_v: np.ndarray) -> np.ndarray:
        """Time of a single move from ``current_v`` to each of ``targets_v``, in seconds.

        Args:
            current_v: the stage position in volts.
            targets_v: ``(m, 2)`` candidate targets in volts.

        Returns:
            ``(m,)`` seconds, one per candidate.
        """
        current = np.asarray(current_v, dtype=float).reshape(-1)
        targets = np.asarray(targets_v, dtype=float).reshape(-1, current.size)
        currents = np.broadcast_to(current, targets.shape)
        return self._times(currents, targets)

    def _times(self, currents: np.ndarray, targets: np.ndarray) -> np.ndarray:
        direct_v = _norm(targets - currents)
        time_s = direct_v / self.slew_v_per_s + self.settle_s
        if self.hysteresis == "compensated":
            return time_s
        lowered = targets < currents
        lowers = lowered.any(axis=1)
        if self.hysteresis == "reset":
            reset_v = _norm(currents) + _norm(targets)
            detour_s = reset_v / self.slew_v_per_s + 2.0 * self.settle_s
        else:
            approach = np.where(lowered, np.maximum(targets - self.margin_v, 0.0), targets)
            path_v = _norm(approach - currents) + _norm(targets - approach)
            detour_s = path_v / self.slew_v_per_s + self.settle_s
        return np.where(lowers, detour_s, time_s)


def _norm(vectors_v: np.ndarray) -> np.ndarray:
    """Euclidean length of each row; ``np.hypot`` for two axes (as the paper timing always had)."""
    if vectors_v.shape[1] == 2:
        return np.hypot(vectors_v[:, 0], vectors_v[:, 1])
    return np.sqrt(np.einsum("ij,ij->i", vectors_v, vectors_v))
