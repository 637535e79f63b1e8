"""An aligner's own verdict on its run, from its measurements only.

Every run ends with a :class:`Verdict`: the aligner's judgement of whether it
found the optimum, computed from what it measured (never from a ground truth,
which a real card does not have). The harness reports it beside the truth's
judgement, so a failure the aligner noticed can be told from one it did not.

Labels:
    ``ok``: the final position looks like the optimum.
    ``suspect``: something in the readings says otherwise; ``reason`` says what.
    ``no_light``: nothing above the floor the aligner measured: the optimum is
    outside the stroke (or the die is dark).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

#: The verdict labels, in the order reports list them.
VERDICT_LABELS: tuple[str, ...] = ("ok", "suspect", "no_light")
VerdictLabel = Literal["ok", "suspect", "no_light"]


@dataclass(frozen=True)
class Verdict:
    """How an aligner judged its own run.

    Attributes:
        verdict: ``ok``, ``suspect`` or ``no_light``.
        reason: why it is not ``ok`` (a short snake_case phrase such as
            ``not_local_max``, ``brighter_reading_elsewhere``, ``budget_exhausted``,
            ``fit_disagrees``, ``second_lobe``, ``error``); empty when ``ok``.
        at_stroke_edge: the position found lies on the 0 V or 120 V limit of an axis.
        coarse_move_x_um: suggested coarse-stage move along X in micrometres for a
            prober that has one (0 when the optimum is inside the stroke).
        coarse_move_y_um: the same along Y.
        rung: the recovery rung that ended the run (empty: no recovery ran).
    """

    verdict: VerdictLabel = "ok"
    reason: str = ""
    at_stroke_edge: bool = False
    coarse_move_x_um: float = 0.0
    coarse_move_y_um: float = 0.0
    rung: str = ""

    def __post_init__(self) -> None:
        if self.verdict not in VERDICT_LABELS:
            raise ValueError(
                f"verdict must be one of {', '.join(VERDICT_LABELS)}, but got {self.verdict!r}"
            )

    def as_dict(self) -> dict[str, Any]:
        """The verdict as plain values (for JSON, CSV rows and MLflow)."""
        return asdict(self)


#: A run saw light when its brightest reading exceeds this many times its floor
#: (the factor below which the ground truth calls a window dark, tuner.eval.windows).
LIGHT_RATIO = 3.0
#: Percentile of a run's readings taken as the floor it measured.
FLOOR_PERCENTILE = 5.0
#: A reading brighter than the final one by more than this fraction is "brighter".
BRIGHTER_TOLERANCE = 0.05
#: A brighter reading within this distance (V) of the final position: not a local maximum.
LOCAL_RADIUS_V = 12.0
#: Readings within this fraction of the brightest count as the top of the peak ...
FLAT_TOLERANCE = 0.005
#: ... and a top wider than this (V) between two such readings is a plateau.
FLAT_WIDTH_V = 12.0
#: A second local maximum of the readings at least this fraction of the brightest ...
SECOND_PEAK_FRACTION = 0.5
#: ... farther than this (V) from the final position, with no brighter reading
#: within :data:`SECOND_PEAK_RADIUS_V` of it, may sit on the flank of a brighter lobe.
SECOND_PEAK_DISTANCE_V = 20.0
SECOND_PEAK_RADIUS_V = 25.0
#: A measurement this close (V) on both axes to the final position was taken there.
SAME_POINT_V = 0.05
#: A position this close (V) to a travel limit lies on the stroke edge.
EDGE_TOLERANCE_V = 0.5
#: Drive voltage per micrometre (the coarse move is in um).
_VOLTS_PER_UM = 8.0


def measured_positions_v(
    moves_v: list[tuple[float, float]], measured_at: list[int], start_v: tuple[float, float]
) -> np.ndarray:
    """Where each measurement was taken, as an ``(n, 2)`` array of volts."""
    if not measured_at:
        return np.empty((0, 2))
    table = np.asarray([start_v, *moves_v], dtype=float).reshape(-1, 2)
    return table[np.asarray(measured_at, dtype=int) + 1]


def stroke_edge(
    final_v: tuple[float, float], bounds_v: tuple[float, float],
    edge_tolerance_v: float = EDGE_TOLERANCE_V,
) -> tuple[bool, float, float]:
    """Whether ``final_v`` lies on a travel limit, and the coarse move (um) that recentres it.

    The suggested coarse-stage move along an axis whose limit was reached is the
    displacement that puts the found position at the centre of the stroke
    (``(final - centre) / 8 V/um``): an optimum up to half a stroke beyond the
    edge then lies inside the stroke. An axis off its limits gets 0.

    Returns:
        ``(at_stroke_edge, coarse_move_x_um, coarse_move_y_um)``.
    """
    low, high = bounds_v
    centre = 0.5 * (low + high)
    moves_um = []
    for value in final_v:
        on_edge = value <= low + edge_tolerance_v or value >= high - edge_tolerance_v
        moves_um.append((value - centre) / _VOLTS_PER_UM if on_edge else 0.0)
    return moves_um[0] != 0.0 or moves_um[1] != 0.0, moves_um[0], moves_um[1]


def _light_seen(powers_w: np.ndarray, light_ratio: float) -> bool:
    """Whether the brightest reading stands clear of the floor the run measured."""
    peak_w = float(powers_w.max())
    floor_w = float(np.percentile(powers_w, FLOOR_PERCENTILE))
    return peak_w > 0.0 and peak_w > light_ratio * floor_w


def second_peaks(
    positions_v: np.ndarray, powers_w: np.ndarray, final_v: tuple[float, float],
    fraction: float = SECOND_PEAK_FRACTION, distance_v: float = SECOND_PEAK_DISTANCE_V,
    radius_v: float = SECOND_PEAK_RADIUS_V,
) -> np.ndarray:
    """Indices of readings that are local maxima of their own, away from the final position.

    A reading qualifies when it is at least ``fraction`` of the brightest, lies
    more than ``distance_v`` from ``final_v`` and no other reading within
    ``radius_v`` of it is brighter: a second hill the run left unclimbed, whose
    top may be brighter than the one it ended on. Brightest first.
    """
    best_w = float(powers_w.max())
    far = np.hypot(*(positions_v - np.asarray(final_v, dtype=float)).T) > distance_v
    candidates = np.flatnonzero(far & (powers_w >= fraction * best_w))
    peaks = []
    for index in candidates:
        near = np.hypot(*(positions_v - positions_v[index]).T) <= radius_v
        if not np.any(near & (powers_w > powers_w[index])):
            peaks.append(int(index))
    return np.asarray(sorted(peaks, key=lambda i: -powers_w[i]), dtype=int)


def _suspect_reason(
    positions_v: np.ndarray, powers_w: np.ndarray, final_v: tuple[float, float],
    second_peak: bool = True,
) -> str:
    """Why the final position looks wrong from the readings, or ``""``.

    The reading at the final position (when one was taken there) is compared
    with the brightest reading: a brighter one near it means the run stopped
    off the top of its hill (``not_local_max``), far from it a brighter lobe was
    left behind (``brighter_reading_elsewhere``). Readings within
    :data:`FLAT_TOLERANCE` of the brightest spread over more than
    :data:`FLAT_WIDTH_V` mean a plateau, where the optimum is undetermined
    (``flat_top``); a second local maximum of the readings (:func:`second_peaks`)
    may be the flank of a brighter lobe (``second_peak``).
    """
    best = int(np.argmax(powers_w))
    best_w = float(powers_w[best])
    offsets = np.abs(positions_v - np.asarray(final_v, dtype=float))
    at_final = (offsets[:, 0] < SAME_POINT_V) & (offsets[:, 1] < SAME_POINT_V)
    if at_final.any():
        final_w = float(powers_w[at_final].max())
        if final_w < (1.0 - BRIGHTER_TOLERANCE) * best_w:
            distance_v = float(np.hypot(*(positions_v[best] - np.asarray(final_v))))
            return "not_local_max" if distance_v <= LOCAL_RADIUS_V else "brighter_reading_elsewhere"
    top = positions_v[powers_w >= (1.0 - FLAT_TOLERANCE) * best_w]
    if len(top) >= 2 and float(np.ptp(top, axis=0).max()) > FLAT_WIDTH_V:
        return "flat_top"
    if second_peak and second_peaks(positions_v, powers_w, final_v).size:
        return "second_peak"
    return ""


def judge_readings(
    positions_v: np.ndarray, powers_w: np.ndarray, final_v: tuple[float, float],
    light_ratio: float = LIGHT_RATIO, reason: str = "", second_peak: bool = True,
) -> tuple[str, str]:
    """The verdict label and reason of readings taken at ``positions_v``, ending at ``final_v``.

    ``no_light`` (reason ``nothing_above_floor``) when no reading was taken or the
    brightest is not ``light_ratio`` times the floor the run measured (its
    :data:`FLOOR_PERCENTILE` percentile); ``suspect`` when the caller names a
    ``reason`` (such as ``budget_exhausted``) or the readings contradict the
    final position (:func:`_suspect_reason`); ``ok`` otherwise.

    Args:
        positions_v: ``(n, 2)`` positions (V) of the readings.
        powers_w: the ``n`` readings (W).
        final_v: the position the run ended at (V).
        light_ratio: brightest reading over floor needed to call it light.
        reason: a reason the caller already knows the run is suspect.
        second_peak: whether a second local maximum makes the run suspect
            (off once the caller has climbed it).
    """
    if powers_w.size == 0 or not _light_seen(powers_w, light_ratio):
        return "no_light", "nothing_above_floor"
    reason = reason or _suspect_reason(positions_v, powers_w, final_v, second_peak)
    return ("suspect" if reason else "ok"), reason


def open_sides(
    positions_v: np.ndarray, centre_v: tuple[float, float], radius_v: float,
    bounds_v: tuple[float, float], edge_tolerance_v: float = EDGE_TOLERANCE_V,
) -> list[tuple[int, float]]:
    """The sides of ``centre_v`` with no reading within ``radius_v``, as ``(axis, sign)``.

    A side counts as covered when a reading lies within ``radius_v`` along it
    (inside the 45-degree cone around that axis direction), or when
    ``centre_v`` lies on the travel limit on that side (nothing to measure there).
    Sides in the order +x, -x, +y, -y.
    """
    low, high = bounds_v
    offsets = positions_v - np.asarray(centre_v, dtype=float)
    distance = np.hypot(offsets[:, 0], offsets[:, 1])
    near = (distance > 1e-9) & (distance <= radius_v)
    sides = []
    for axis in (0, 1):
        along, across = offsets[:, axis], np.abs(offsets[:, 1 - axis])
        for sign, limit in ((1.0, high), (-1.0, low)):
            if abs(centre_v[axis] - limit) <= edge_tolerance_v:
                continue
            if not np.any(near & (sign * along > 0.0) & (across <= sign * along)):
                sides.append((axis, sign))
    return sides


def bracketed(
    positions_v: np.ndarray, centre_v: tuple[float, float], radius_v: float,
    bounds_v: tuple[float, float], edge_tolerance_v: float = EDGE_TOLERANCE_V,
) -> bool:
    """Whether readings within ``radius_v`` surround ``centre_v`` on all four sides.

    See :func:`open_sides` for when a side counts as covered.
    """
    return not open_sides(positions_v, centre_v, radius_v, bounds_v, edge_tolerance_v)


def assess(
    trace: Any, bounds_v: tuple[float, float], light_ratio: float = LIGHT_RATIO,
    reason: str = "",
) -> Verdict:
    """Judge a finished run from its own measurements (never a ground truth).

    The label and reason are :func:`judge_readings` of every reading and the
    final position; ``at_stroke_edge`` and the coarse move come from
    :func:`stroke_edge`. Cost: a few array passes over the readings.

    Args:
        trace: the run's :class:`~algorithms.stage.Trace`.
        bounds_v: the stage's ``(low, high)`` travel limits in volts.
        light_ratio: brightest reading over floor needed to call it light.
        reason: a reason the aligner already knows the run is suspect.
    """
    final_v = trace.final_v
    edge, move_x_um, move_y_um = stroke_edge(final_v, bounds_v)
    powers_w = np.asarray(trace.powers_w, dtype=float)
    positions_v = measured_positions_v(trace.moves_v, trace.measured_at, trace.start_v)
    label, reason = judge_readings(positions_v, powers_w, final_v, light_ratio, reason)
    return Verdict(label, reason, edge, move_x_um, move_y_um)
