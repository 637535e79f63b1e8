"""Operating regimes of the probe card and the hardware timing model (paper Eq. 2-3).

A regime is a slew rate, a settling time and a hysteresis strategy. Timing is a
pure function of a trace and a regime, so one aligner run is timed under all
four regimes at once.

Eq. 2-3 of the paper: a move from ``c = (x_c, y_c)`` to ``t = (x_t, y_t)`` costs

* ``|t - c| / v + t_settle`` in the NH regimes (hysteresis compensated), and in
  the H regimes when neither coordinate decreases;
* ``(|c| + |t|) / v + 2 t_settle`` in the H regimes when ``x_t < x_c`` or
  ``y_t < y_c``: the card resets to the origin, settles, then moves forward to
  the target along the well-characterised forward branch of the piezo.

Every commanded move costs its settling time, a move to the current position
included (Eq. 2 read literally). Measurements themselves take no extra time.
The run's time is motion and settling plus the aligner's compute time.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from algorithms.errors import AligntuneError
from algorithms.motion import MotionModel
from algorithms.stage import Trace

ComputeMode = Literal["measured", "excluded", "fixed"]


@dataclass(frozen=True)
class Regime:
    """Hardware constants of one operating regime.

    Attributes:
        name: ``HS-H``, ``HS-NH``, ``LS-H`` or ``LS-NH``.
        slew_v_per_s: effective slew rate of the piezo drive in V/s.
        settle_s: settling time after each move in seconds.
        hysteresis: True when uncompensated hysteresis forces a reset to the
            origin before every move that lowers x or y (the H regimes).
    """

    name: str
    slew_v_per_s: float
    settle_s: float
    hysteresis: bool

    @property
    def motion(self) -> MotionModel:
        """The regime as the controller-side motion model an aligner may plan with."""
        strategy = "reset" if self.hysteresis else "compensated"
        return MotionModel(self.slew_v_per_s, self.settle_s, strategy)


#: Seconds per arbitrary unit (a.u.) of alignment time. The paper defines
#: 100 a.u. as Local BO's time in its original LS-H configuration and never
#: states the conversion; this value, like the regime constants below, comes
#: from fitting Ref-Coarse, Ref-Coarse+Fine and Cross to the paper's Table 3 with
#: the paper's 100 V/s LS slew rate held fixed (``bench/calibrate_regimes.py``,
#: residuals in ``docs/calibration.md``: every cell within 5 %).
SECONDS_PER_AU = 0.5431

REGIMES: dict[str, Regime] = {
    r.name: r
    for r in (
        Regime("HS-H", slew_v_per_s=3317.0, settle_s=0.01503, hysteresis=True),
        Regime("HS-NH", slew_v_per_s=3317.0, settle_s=0.01503, hysteresis=False),
        Regime("LS-H", slew_v_per_s=100.0, settle_s=0.1071, hysteresis=True),
        Regime("LS-NH", slew_v_per_s=100.0, settle_s=0.1071, hysteresis=False),
    )
}


class UnknownRegimeError(AligntuneError, ValueError):
    """A regime name that is not one of :data:`REGIMES`."""


def get_regime(name: str) -> Regime:
    """Return the regime called ``name``.

    Raises:
        UnknownRegimeError: ``name`` is not a known regime.
    """
    try:
        return REGIMES[name]
    except KeyError:
        raise UnknownRegimeError(
            f"unknown regime {name!r}; expected one of {', '.join(REGIMES)}"
        ) from None


def move_times_s(
    moves_v: np.ndarray, start_v: tuple[float, float], regime: Regime
) -> np.ndarray:
    """Time of each move under ``regime`` (Eq. 2-3), in seconds.

    Args:
        moves_v: ``(n, 2)`` commanded targets in volts, in order.
        start_v: position before the first move, in volts.
        regime: the hardware constants.

    Returns:
        ``(n,)`` seconds per move, settling included.
    """
    return regime.motion.move_times_s(moves_v, start_v)


@dataclass(frozen=True)
class TraceTiming:
    """The time of one run under one regime."""

    motion_s: float
    compute_s: float

    @property
    def time_s(self) -> float:
        return self.motion_s + self.compute_s

    @property
    def time_au(self) -> float:
        return self.time_s / SECONDS_PER_AU


def time_trace(
    trace: Trace,
    regime: Regime,
    compute: ComputeMode = "measured",
    compute_s_per_move: float = 0.0,
) -> TraceTiming:
    """Time a trace under a regime.

    Args:
        trace: what the aligner did.
        regime: the hardware constants.
        compute: ``"measured"`` charges the CPU time recorded in the trace;
            ``"excluded"`` charges none; ``"fixed"`` charges
            ``compute_s_per_move`` for every move (deterministic timings).
        compute_s_per_move: seconds per decision in the ``"fixed"`` mode.

    Returns:
        Motion (with settling) and compute seconds.
    """
    motion_s = float(move_times_s(trace.moves_v, trace.start_v, regime).sum())
    if compute == "measured":
        compute_s = trace.total_compute_s
    elif compute == "excluded":
        compute_s = 0.0
    elif compute == "fixed":
        compute_s = compute_s_per_move * len(trace.moves_v)
    else:
        raise ValueError(
            f"compute mode {compute!r} is not one of 'measured', 'excluded', 'fixed'"
        )
    return TraceTiming(motion_s=motion_s, compute_s=compute_s)


def regimes_json() -> str:
    """The regimes and the a.u. conversion as JSON (``aligntune regimes``)."""
    payload = {
        "seconds_per_au": SECONDS_PER_AU,
        "regimes": {name: asdict(r) for name, r in REGIMES.items()},
    }
    return json.dumps(payload, indent=2)
