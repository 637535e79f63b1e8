"""The stage an aligner drives, and the trace of what it did.

The :class:`Stage` protocol is the whole contract between an aligner and the
hardware: a production controller implements it for the real probe card, the
tuner implements it in :mod:`tuner.probe_card`. Positions are piezo drive
voltages in volts (0-120 V is 15 um of travel, 8 V/um); power is optical power
in watts (linear).

:class:`TracingStage` wraps any stage and records every commanded move, every
measurement and the aligner's CPU time between stage calls, so the same trace
comes out of a simulation and of a real card.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from algorithms.errors import StageFaultError
from algorithms.verdict import Verdict

#: Travel range of each axis in volts (paper section 3.1: 0-120 V = 15 um).
STAGE_MIN_V = 0.0
STAGE_MAX_V = 120.0
#: Drive voltage per micrometre of displacement.
VOLTS_PER_UM = 8.0
#: Positioning resolution: 1 nm expressed in volts.
RESOLUTION_V = 0.001 * VOLTS_PER_UM


@runtime_checkable
class Stage(Protocol):
    """What an aligner needs from a probe card.

    Attributes:
        bounds_v: ``(low, high)`` travel limits in volts, the same for X and Y.
    """

    bounds_v: tuple[float, float]

    @property
    def position_v(self) -> tuple[float, float]:
        """Current ``(x, y)`` drive voltages in volts."""
        ...

    def move_to(self, x_v: float, y_v: float) -> None:
        """Command a move to ``(x_v, y_v)`` volts.

        Raises:
            StageLimitError: the target lies outside ``bounds_v``.
        """
        ...

    def measure(self) -> float:
        """Measure the optical power at the current position, in watts."""
        ...


@dataclass
class Trace:
    """Everything an aligner did on a stage, in order.

    Attributes:
        moves_v: every commanded target ``(x, y)`` in volts, the final move included.
        powers_w: every measured power in watts, in measurement order.
        measured_at: for each measurement, the index into ``moves_v`` of the move
            it was taken after (``-1``: measured at the start position).
        compute_s: CPU seconds the aligner spent before each move (same length
            as ``moves_v``); the time between the end of one stage call and the
            start of the move.
        start_v: the stage position when the run started.
        tail_compute_s: CPU seconds after the last stage call.
        move_latency_s: wall seconds of each move on a real bench (one per entry
            of ``moves_v``); empty on a simulated stage.
        measure_latency_s: wall seconds of each measurement on a real bench (one
            per entry of ``powers_w``); empty on a simulated stage.
        verdict: the aligner's own judgement of the run
            (:class:`~algorithms.verdict.Verdict`); ``None`` until the aligner sets it.
    """

    moves_v: list[tuple[float, float]] = field(default_factory=list)
    powers_w: list[float] = field(default_factory=list)
    measured_at: list[int] = field(default_factory=list)
    compute_s: list[float] = field(default_factory=list)
    start_v: tuple[float, float] = (STAGE_MIN_V, STAGE_MIN_V)
    tail_compute_s: float = 0.0
    move_latency_s: list[float] = field(default_factory=list)
    measure_latency_s: list[float] = field(default_factory=list)
    verdict: Verdict | None = None

    @property
    def steps(self) -> int:
        """Number of power measurements (the paper's "steps")."""
        return len(self.powers_w)

    @property
    def final_v(self) -> tuple[float, float]:
        """Position after the last move (the aligner's answer)."""
        return self.moves_v[-1] if self.moves_v else self.start_v

    @property
    def total_compute_s(self) -> float:
        """All CPU time the aligner spent between stage calls."""
        return math.fsum(self.compute_s) + self.tail_compute_s


class TracingStage:
    """A :class:`Stage` wrapper that records a :class:`Trace`.

    Compute time is the CPU time (:func:`time.process_time`) between the end of
    one stage call and the start of the next, so the stage's own cost (the
    simulator's interpolation, a real card's I/O) is never charged to the aligner.

    Args:
        stage: the stage to drive.
    """

    def __init__(self, stage: Stage) -> None:
        self._stage = stage
        self.bounds_v = stage.bounds_v
        self.trace = Trace(start_v=tuple(stage.position_v))
        self._clock = time.process_time
        self._last_call_end = self._clock()
        self._pending_compute_s = 0.0

    @property
    def position_v(self) -> tuple[float, float]:
        return self._stage.position_v

    def move_to(self, x_v: float, y_v: float) -> None:
        compute_s = self._pending_compute_s + (self._clock() - self._last_call_end)
        self._pending_compute_s = 0.0
        self._stage.move_to(x_v, y_v)
        self.trace.moves_v.append(self._stage.position_v)
        self.trace.compute_s.append(compute_s)
        self._last_call_end = self._clock()

    def measure(self) -> float:
        self._pending_compute_s += self._clock() - self._last_call_end
        power_w = float(self._stage.measure())
        if not math.isfinite(power_w) or power_w < 0.0:
            raise StageFaultError(
                f"stage returned power {power_w!r} W at {self._stage.position_v} V; "
                "expected a finite value >= 0"
            )
        self.trace.powers_w.append(power_w)
        self.trace.measured_at.append(len(self.trace.moves_v) - 1)
        self._last_call_end = self._clock()
        return power_w

    def finish(self) -> Trace:
        """Close the trace: charge the time since the last stage call, return it."""
        self.trace.tail_compute_s += self._pending_compute_s + (
            self._clock() - self._last_call_end
        )
        self._pending_compute_s = 0.0
        self._last_call_end = self._clock()
        return self.trace


class Observation(tuple):
    """One measured point: ``(x_v, y_v, power_w)``; a plain tuple for speed."""

    __slots__ = ()

    def __new__(cls, x_v: float, y_v: float, power_w: float) -> Observation:
        return tuple.__new__(cls, (x_v, y_v, power_w))

    @property
    def x_v(self) -> float:
        return self[0]

    @property
    def y_v(self) -> float:
        return self[1]

    @property
    def power_w(self) -> float:
        return self[2]


def clip_v(value_v: float, bounds_v: tuple[float, float]) -> float:
    """Clip a drive voltage into the stage's travel range."""
    low, high = bounds_v
    return low if value_v < low else high if value_v > high else value_v


def sample(stage: Stage, x_v: float, y_v: float) -> Observation:
    """Move to ``(x_v, y_v)`` clipped into bounds, measure, return the observation.

    The observation holds the position the stage actually reached (after
    clipping and the stage's own quantisation).
    """
    stage.move_to(clip_v(x_v, stage.bounds_v), clip_v(y_v, stage.bounds_v))
    x_reached, y_reached = stage.position_v
    return Observation(x_reached, y_reached, stage.measure())


def best_of(observations: list[Observation]) -> Observation:
    """The observation with the highest power (the first one on ties)."""
    return max(observations, key=lambda o: o[2])
