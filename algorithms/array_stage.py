"""The fiber-array stage an array aligner drives, its trace, and the rigid-pose geometry.

A fiber array is N fibres at a fixed pitch (127 um) in one rigid block, moved
by three piezo actuators: X (along the array axis) and Y1, Y2 (across it, at
the two ends of the block, ``actuator_baseline_um`` apart). The
:class:`ArrayStage` protocol sits beside the single-channel
:class:`~algorithms.stage.Stage` (which stays as it is): ``move_to(x_v, y1_v,
y2_v)`` and ``measure()`` returning every channel's power from one reading of
a multichannel meter (one step, one settle).

Geometry (small angles; exact convention):

* the array axis is the card's X axis. Channel ``k`` of ``N`` sits at lateral
  position ``u_k = (k - (N - 1) / 2) * pitch_um`` from the block's centre, so
  channel 0 is nearest Y1 (at ``u = -baseline / 2``) and channel ``N - 1``
  nearest Y2 (at ``u = +baseline / 2``);
* the pose of the block is ``(x_v, y_v, tilt_rad)`` with ``y_v = (y1_v + y2_v) / 2``
  and ``tilt_rad = (y2_v - y1_v) / volts_per_um / baseline_um`` (positive: the
  Y2 end is further along +Y, a counter-clockwise rotation seen from above);
* a rotation ``theta`` of the block shifts channel ``k`` by ``u_k * theta`` along
  +Y (perpendicular to the array axis) and not at all along X (second order);
* a die rotated by ``die_rotation_rad`` (same sign convention) moves the
  coupler under channel ``k`` by ``u_k * die_rotation_rad`` along +Y, so what a
  channel sees is its displacement relative to its coupler: ``x_v`` in X and
  ``y_v + u_k * (tilt_rad - die_rotation_rad) * volts_per_um`` in Y (volts). The
  tilt that cancels the die rotation is ``tilt_rad = die_rotation_rad``.

Aligners work in the pose ``(x_v, y_v, d_v)`` with ``d_v = y2_v - y1_v`` (volts):
channel ``k``'s Y is then ``y_v + lever_k * d_v`` with the dimensionless lever
``lever_k = u_k / baseline_um`` (:meth:`ArrayGeometry.levers`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from algorithms.errors import StageFaultError
from algorithms.stage import STAGE_MAX_V, STAGE_MIN_V, VOLTS_PER_UM

#: Standard fiber-array pitch in micrometres.
PITCH_UM = 127.0
#: Distance between the Y1 and Y2 actuators along the array axis, micrometres.
ACTUATOR_BASELINE_UM = 1000.0


def channel_u_um(channels: int, pitch_um: float = PITCH_UM) -> tuple[float, ...]:
    """Lateral positions ``u_k`` (um) of a centred array of ``channels`` fibres."""
    if channels < 1:
        raise ValueError(f"channels must be >= 1, got {channels!r}")
    centre = 0.5 * (channels - 1)
    return tuple((k - centre) * pitch_um for k in range(channels))


@dataclass(frozen=True)
class ArrayGeometry:
    """Where each reading of the meter sits along the array, and the actuator lever.

    Attributes:
        channel_u_um: lateral position (um) of each reading's fibre (for a loopback
            pair: the mean of its two fibres' positions).
        baseline_um: distance (um) between the Y1 and Y2 actuators.
        volts_per_um: drive voltage per micrometre (8 V/um).
    """

    channel_u_um: tuple[float, ...]
    baseline_um: float = ACTUATOR_BASELINE_UM
    volts_per_um: float = VOLTS_PER_UM

    def __post_init__(self) -> None:
        if not self.channel_u_um:
            raise ValueError("an array needs at least one channel, got channel_u_um=()")
        if not (math.isfinite(self.baseline_um) and self.baseline_um > 0):
            raise ValueError(f"baseline_um must be > 0 um, got {self.baseline_um!r}")

    @classmethod
    def centred(
        cls, channels: int, pitch_um: float = PITCH_UM, baseline_um: float = ACTUATOR_BASELINE_UM
    ) -> ArrayGeometry:
        """A centred array of ``channels`` fibres at ``pitch_um``."""
        return cls(channel_u_um(channels, pitch_um), baseline_um)

    @property
    def channels(self) -> int:
        return len(self.channel_u_um)

    def levers(self) -> np.ndarray:
        """``u_k / baseline_um`` per channel: channel Y moves ``lever_k`` V per V of ``d_v``."""
        return np.asarray(self.channel_u_um, dtype=float) / self.baseline_um

    def tilt_rad(self, d_v: float) -> float:
        """Tilt (rad) of an actuator difference ``d_v = y2_v - y1_v`` (V)."""
        return d_v / self.volts_per_um / self.baseline_um

    def d_v(self, tilt_rad: float) -> float:
        """Actuator difference ``y2_v - y1_v`` (V) giving ``tilt_rad``."""
        return tilt_rad * self.volts_per_um * self.baseline_um


def pose_to_actuators(
    x_v: float, y_v: float, tilt_rad: float, geometry: ArrayGeometry
) -> tuple[float, float, float]:
    """Actuator drives ``(x_v, y1_v, y2_v)`` (V) of the pose ``(x_v, y_v, tilt_rad)``."""
    half_v = 0.5 * geometry.d_v(tilt_rad)
    return (x_v, y_v - half_v, y_v + half_v)


def actuators_to_pose(
    x_v: float, y1_v: float, y2_v: float, geometry: ArrayGeometry
) -> tuple[float, float, float]:
    """Pose ``(x_v, y_v, tilt_rad)`` of the actuator drives (``y_v`` is their mean)."""
    return (x_v, 0.5 * (y1_v + y2_v), geometry.tilt_rad(y2_v - y1_v))


def channel_displacements_v(
    x_v: float,
    y_v: float,
    tilt_rad: float,
    geometry: ArrayGeometry,
    die_rotation_rad: float = 0.0,
) -> np.ndarray:
    """Each channel's position relative to its coupler frame, ``(N, 2)`` volts.

    Row ``k`` is ``(x_v, y_v + u_k * (tilt_rad - die_rotation_rad) * volts_per_um)``
    (the module docstring states the convention).
    """
    u_um = np.asarray(geometry.channel_u_um, dtype=float)
    y_k = y_v + u_um * (tilt_rad - die_rotation_rad) * geometry.volts_per_um
    return np.column_stack([np.full(u_um.shape, float(x_v)), y_k])


def pose_d_to_actuators(x_v: float, y_v: float, d_v: float) -> tuple[float, float, float]:
    """Actuators of the aligner pose ``(x_v, y_v, d_v)``: ``(x, y - d/2, y + d/2)`` V."""
    half_v = 0.5 * d_v
    return (x_v, y_v - half_v, y_v + half_v)


def feasible_pose_d(
    x_v: float, y_v: float, d_v: float, bounds_v: tuple[float, float]
) -> tuple[float, float, float]:
    """The nearest pose ``(x, y, d)`` whose three actuators lie within ``bounds_v``.

    ``x`` and ``y`` are clipped into bounds, then ``|d|`` is capped at
    ``2 * min(y - low, high - y)`` (the tilt is given up before the mean height).
    """
    low, high = bounds_v
    x_v = min(max(x_v, low), high)
    y_v = min(max(y_v, low), high)
    d_max = 2.0 * min(y_v - low, high - y_v)
    d_v = min(max(d_v, -d_max), d_max)
    return (x_v, y_v, d_v)


@runtime_checkable
class ArrayStage(Protocol):
    """What an array aligner needs from a fiber-array probe card.

    Attributes:
        bounds_v: ``(low, high)`` travel of every actuator (X, Y1, Y2) in volts.
        channels: number of readings the meter returns per measurement.
        geometry: where each reading's fibre sits along the array.
    """

    bounds_v: tuple[float, float]
    channels: int
    geometry: ArrayGeometry

    @property
    def position_v(self) -> tuple[float, float, float]:
        """Current ``(x_v, y1_v, y2_v)`` actuator drives in volts."""
        ...

    def move_to(self, x_v: float, y1_v: float, y2_v: float) -> None:
        """Command the three actuators to ``(x_v, y1_v, y2_v)`` volts.

        Raises:
            StageLimitError: a target lies outside ``bounds_v``.
        """
        ...

    def measure(self) -> Sequence[float]:
        """All ``channels`` powers in watts from one meter reading (one step)."""
        ...


@dataclass
class ArrayTrace:
    """Everything an array aligner did, in order (the three-actuator :class:`Trace`).

    Attributes:
        moves_v: every commanded ``(x, y1, y2)`` in volts (as reached), final move included.
        powers_w: every reading, one row of ``channels`` watts per measurement.
        measured_at: for each measurement, the index into ``moves_v`` of the move
            it was taken after (``-1``: at the start position).
        compute_s: CPU seconds the aligner spent before each move.
        start_v: actuator position when the run started.
        tail_compute_s: CPU seconds after the last stage call.
    """

    moves_v: list[tuple[float, float, float]] = field(default_factory=list)
    powers_w: list[tuple[float, ...]] = field(default_factory=list)
    measured_at: list[int] = field(default_factory=list)
    compute_s: list[float] = field(default_factory=list)
    start_v: tuple[float, float, float] = (STAGE_MIN_V, STAGE_MIN_V, STAGE_MIN_V)
    tail_compute_s: float = 0.0

    @property
    def steps(self) -> int:
        """Number of meter readings (all channels at once count as one step)."""
        return len(self.powers_w)

    @property
    def final_v(self) -> tuple[float, float, float]:
        """Actuator position after the last move (the aligner's answer)."""
        return self.moves_v[-1] if self.moves_v else self.start_v

    @property
    def total_compute_s(self) -> float:
        return math.fsum(self.compute_s) + self.tail_compute_s

    def moves_array_v(self) -> np.ndarray:
        """``(n, 3)`` moves, ready for :meth:`~algorithms.motion.MotionModel.move_times_s`."""
        return np.asarray(self.moves_v, dtype=float).reshape(-1, 3)

    def powers_array_w(self) -> np.ndarray:
        """``(steps, channels)`` readings in watts."""
        width = len(self.powers_w[0]) if self.powers_w else 0
        return np.asarray(self.powers_w, dtype=float).reshape(-1, width)


class TracingArrayStage:
    """An :class:`ArrayStage` wrapper recording an :class:`ArrayTrace`.

    Mirrors :class:`~algorithms.stage.TracingStage`: compute time is the CPU
    time between the end of one stage call and the start of the next; readings
    are checked (finite, >= 0, one per channel).

    Args:
        stage: the array stage to drive.
    """

    def __init__(self, stage: ArrayStage) -> None:
        self._stage = stage
        self.bounds_v = stage.bounds_v
        self.channels = stage.channels
        self.geometry = stage.geometry
        self.trace = ArrayTrace(start_v=tuple(stage.position_v))
        self._clock = time.process_time
        self._last_call_end = self._clock()
        self._pending_compute_s = 0.0

    @property
    def position_v(self) -> tuple[float, float, float]:
        return self._stage.position_v

    def move_to(self, x_v: float, y1_v: float, y2_v: float) -> None:
        compute_s = self._pending_compute_s + (self._clock() - self._last_call_end)
        self._pending_compute_s = 0.0
        self._stage.move_to(x_v, y1_v, y2_v)
        self.trace.moves_v.append(tuple(self._stage.position_v))
        self.trace.compute_s.append(compute_s)
        self._last_call_end = self._clock()

    def measure(self) -> tuple[float, ...]:
        self._pending_compute_s += self._clock() - self._last_call_end
        powers_w = tuple(float(p) for p in self._stage.measure())
        if len(powers_w) != self.channels or not all(
            math.isfinite(p) and p >= 0.0 for p in powers_w
        ):
            raise StageFaultError(
                f"array stage returned powers {powers_w!r} W at {self._stage.position_v} V; "
                f"expected {self.channels} finite values >= 0"
            )
        self.trace.powers_w.append(powers_w)
        self.trace.measured_at.append(len(self.trace.moves_v) - 1)
        self._last_call_end = self._clock()
        return powers_w

    def finish(self) -> ArrayTrace:
        """Close the trace: charge the time since the last stage call, return it."""
        self.trace.tail_compute_s += self._pending_compute_s + (
            self._clock() - self._last_call_end
        )
        self._pending_compute_s = 0.0
        self._last_call_end = self._clock()
        return self.trace


class ChannelView:
    """One channel of an array stage as a single-channel :class:`~algorithms.stage.Stage`.

    ``move_to(x_v, y_v)`` drives the array to ``(x_v, y_v - d_v / 2, y_v + d_v / 2)``
    (a fixed actuator difference ``d_v``, 0 by default: no tilt) and
    ``measure()`` returns the reading of ``channel``. Bounds are the Y range that
    keeps both Y actuators in travel. With ``d_v = 0`` and a one-channel array
    this is exactly the single-channel card, so any single-channel aligner runs
    unchanged (and the Fix-Grad baseline reuses it per end channel).

    Args:
        stage: the array stage (usually the tracing wrapper).
        channel: which reading to return.
        d_v: the fixed ``y2_v - y1_v`` in volts.
    """

    def __init__(self, stage: ArrayStage, channel: int = 0, d_v: float = 0.0) -> None:
        if not 0 <= channel < stage.channels:
            raise ValueError(f"channel {channel!r} is not in 0-{stage.channels - 1}")
        low, high = stage.bounds_v
        half_v = 0.5 * abs(d_v)
        if high - low < 2.0 * half_v:
            raise ValueError(f"d_v={d_v!r} V exceeds the actuator travel {low}-{high} V")
        self._stage = stage
        self._channel = channel
        self._half_v = 0.5 * d_v
        self.bounds_v = (low, high) if d_v == 0.0 else (low + half_v, high - half_v)
        self.last_powers_w: tuple[float, ...] = ()

    @property
    def position_v(self) -> tuple[float, float]:
        x_v, y1_v, y2_v = self._stage.position_v
        if self._half_v == 0.0:
            return (x_v, y1_v)
        return (x_v, 0.5 * (y1_v + y2_v))

    def move_to(self, x_v: float, y_v: float) -> None:
        if self._half_v == 0.0:
            self._stage.move_to(x_v, y_v, y_v)
        else:
            self._stage.move_to(x_v, y_v - self._half_v, y_v + self._half_v)

    def measure(self) -> float:
        self.last_powers_w = tuple(self._stage.measure())
        return self.last_powers_w[self._channel]


def array_move_times_s(motion: object, trace: ArrayTrace) -> np.ndarray:
    """Seconds per move of an array trace under a :class:`~algorithms.motion.MotionModel`.

    Three actuators, the model's rules unchanged: Euclidean distance over
    (X, Y1, Y2), and with ``"reset"`` a reset whenever any actuator lowers.
    """
    return motion.move_times_s(trace.moves_array_v(), trace.start_v)  # type: ignore[attr-defined]


__all__ = [
    "ACTUATOR_BASELINE_UM",
    "PITCH_UM",
    "STAGE_MAX_V",
    "ArrayGeometry",
    "ArrayStage",
    "ArrayTrace",
    "ChannelView",
    "TracingArrayStage",
    "actuators_to_pose",
    "array_move_times_s",
    "channel_displacements_v",
    "channel_u_um",
    "feasible_pose_d",
    "pose_d_to_actuators",
    "pose_to_actuators",
]
