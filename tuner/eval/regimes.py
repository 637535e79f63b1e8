"""Operating regimes of the probe card and the hardware timing model (paper Eq. 2-3).

A regime is a slew rate, a settling time and a hysteresis strategy (``reset``,
``compensated`` or ``approach`` with a margin; :mod:`algorithms.motion`). Timing
is a pure function of a trace and a regime, so one aligner run is timed under
every regime at once (on the ideal card; with piezo physics the path itself
depends on the strategy).

Eq. 2-3 of the paper: a move from ``c = (x_c, y_c)`` to ``t = (x_t, y_t)`` costs

* ``|t - c| / v + t_settle`` in the NH regimes (hysteresis compensated), and in
  the H regimes when neither coordinate decreases;
* ``(|c| + |t|) / v + 2 t_settle`` in the H regimes when ``x_t < x_c`` or
  ``y_t < y_c``: the card resets to the origin, settles, then moves forward to
  the target along the well-characterised forward branch of the piezo;
* ``(|a - c| + |t - a|) / v + t_settle`` in the A regimes (beyond the paper) when
  a coordinate decreases: ``a`` is the target less ``margin_v`` on each axis that
  lowers (clamped at 0 V); the turn at ``a`` is not settled.

Every commanded move costs its settling time, a move to the current position
included (Eq. 2 read literally). Measurements themselves take no extra time.
The run's time is motion and settling plus the aligner's compute time.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

from algorithms.motion import HYSTERESIS_STRATEGIES, HysteresisStrategy, MotionModel
from algorithms.stage import Trace
from tuner.errors import UnknownRegimeError

ComputeMode = Literal["measured", "excluded", "fixed"]


@dataclass(frozen=True)
class Regime:
    """Hardware constants of one operating regime.

    Attributes:
        name: ``HS-H``, ``HS-NH``, ``LS-H``, ``LS-NH`` (the paper's), ``HS-A``, ``LS-A``.
        slew_v_per_s: effective slew rate of the piezo drive in V/s.
        settle_s: settling time after each move in seconds.
        hysteresis: ``"reset"`` (the H regimes: back to the origin before every
            move that lowers x or y), ``"compensated"`` (the NH regimes) or
            ``"approach"`` (the A regimes: come in from ``margin_v`` below).
        margin_v: approach margin in volts (``"approach"`` only, else 0).
        seconds_per_au: the a.u. conversion of this regime (None: :data:`SECONDS_PER_AU`).
        source: the regime file it was read from (None: built in).
    """

    name: str
    slew_v_per_s: float
    settle_s: float
    hysteresis: HysteresisStrategy
    margin_v: float = 0.0
    seconds_per_au: float | None = None
    source: str | None = None

    def __post_init__(self) -> None:
        if self.hysteresis not in HYSTERESIS_STRATEGIES:
            raise UnknownRegimeError(
                f"regime {self.name!r}: hysteresis {self.hysteresis!r} is not one of "
                f"{', '.join(HYSTERESIS_STRATEGIES)}"
            )

    @property
    def au_s(self) -> float:
        """Seconds per a.u. under this regime (its own, else the paper's)."""
        return SECONDS_PER_AU if self.seconds_per_au is None else self.seconds_per_au

    def constants(self) -> dict[str, object]:
        """Name, timing constants and a.u. conversion (what results and MLflow record)."""
        return {"name": self.name, "slew_v_per_s": self.slew_v_per_s,
                "settle_s": self.settle_s, "hysteresis": self.hysteresis,
                "margin_v": self.margin_v, "seconds_per_au": self.au_s}

    @property
    def motion(self) -> MotionModel:
        """The regime as the controller-side motion model an aligner may plan with."""
        return MotionModel(self.slew_v_per_s, self.settle_s, self.hysteresis, self.margin_v)


#: Seconds per arbitrary unit (a.u.) of alignment time. The paper defines
#: 100 a.u. as Local BO's time in its original LS-H configuration and never
#: states the conversion; this value, like the regime constants below, comes
#: from fitting Ref-Coarse, Ref-Coarse+Fine and Cross to the paper's Table 3 with
#: the paper's 100 V/s LS slew rate held fixed (``bench/calibrate_regimes.py``,
#: residuals in ``docs/calibration.md``: every cell within 5 %).
SECONDS_PER_AU = 0.5431

_HS = {"slew_v_per_s": 3317.0, "settle_s": 0.01503}
_LS = {"slew_v_per_s": 100.0, "settle_s": 0.1071}

#: Default approach margin of the A regimes, in volts: the wipe-out margin of the
#: realistic P-I model (``tuner.sim.physics.REALISTIC.wipeout_margin_v`` = 110.6 V,
#: rounded up), so an approach lands exactly where the full reset lands (hysteresis;
#: creep aside) while only the axes that lower go back, with one settle. Measured
#: on the bundled suite (docs/physics.md, ``bench/physics_margin.py``): 1.52-1.67x
#: the NH time for the gradient aligners against 2.1-2.4x for the reset. Smaller
#: margins are cheaper but leave the large-threshold operators' memory (8 V RMS
#: final error at 12 V, 2.6 V at 48 V; peak_fit's success falls to 86 % at 12 V:
#: docs/physics.md, "Choosing the default margin"); tunable by name (``HS-A@24``).
APPROACH_MARGIN_V = 111.0

REGIMES: dict[str, Regime] = {
    r.name: r
    for r in (
        Regime("HS-H", **_HS, hysteresis="reset"),
        Regime("HS-NH", **_HS, hysteresis="compensated"),
        Regime("LS-H", **_LS, hysteresis="reset"),
        Regime("LS-NH", **_LS, hysteresis="compensated"),
        Regime("HS-A", **_HS, hysteresis="approach", margin_v=APPROACH_MARGIN_V),
        Regime("LS-A", **_LS, hysteresis="approach", margin_v=APPROACH_MARGIN_V),
    )
}

#: The regimes that approach from below (take a ``@M`` margin override).
APPROACH_REGIMES: tuple[str, ...] = tuple(
    name for name, r in REGIMES.items() if r.hysteresis == "approach"
)

#: The paper's four regimes: the default of the benchmark, its tables and tune-all.
PAPER_REGIMES: tuple[str, ...] = ("HS-H", "HS-NH", "LS-H", "LS-NH")


#: Separates an approach regime's name from a margin override: ``HS-A@24`` is HS-A
#: with ``margin_v = 24`` V (the way ``--regime``, ``--regimes`` and exported configs
#: tune or pin the margin; ``aligntune tune --margin-v`` writes it).
MARGIN_SEP = "@"


def base_regime_name(name: str) -> str:
    """``HS-A@24`` -> ``HS-A``; any other name unchanged."""
    return name.split(MARGIN_SEP, 1)[0]


def with_margin(name: str, margin_v: float) -> str:
    """The regime name of approach regime ``name`` with margin ``margin_v`` V.

    Raises:
        UnknownRegimeError: ``name`` is not an approach regime or the margin is bad.
    """
    return get_regime(f"{base_regime_name(name)}{MARGIN_SEP}{float(margin_v):g}").name


def get_regime(name: str) -> Regime:
    """Return the regime called ``name`` (``HS-A@M``: HS-A with ``margin_v = M`` V).

    A ``name`` ending in ``.yaml``/``.yml`` is a regime file
    (:mod:`tuner.eval.regime_files`); the regime takes the file's ``name``.

    Raises:
        UnknownRegimeError: ``name`` is not a known regime, or a margin is given for
            a regime that does not approach, or it is not a number in 0-120 V.
        RegimeFileError: the regime file cannot be read or holds a bad value.
    """
    from tuner.eval.regime_files import is_regime_file

    if is_regime_file(name):
        return regime_from_file(name)
    base, sep, margin_text = name.partition(MARGIN_SEP)
    try:
        regime = REGIMES[base]
    except KeyError:
        raise UnknownRegimeError(
            f"unknown regime {name!r}; expected one of {', '.join(REGIMES)}"
            f" (an approach regime may take a margin, e.g. HS-A{MARGIN_SEP}24)"
        ) from None
    if not sep:
        return regime
    if regime.hysteresis != "approach":
        raise UnknownRegimeError(
            f"regime {name!r}: {base} does not approach (hysteresis {regime.hysteresis!r}); "
            f"a margin {MARGIN_SEP}M V is for {', '.join(APPROACH_REGIMES)}"
        )
    try:
        margin_v = float(margin_text)
    except ValueError:
        margin_v = float("nan")
    if not 0.0 <= margin_v <= 120.0:  # also NaN
        raise UnknownRegimeError(
            f"regime {name!r}: margin {margin_text!r} V; expected a number in 0-120 V "
            f"after {MARGIN_SEP!r}, e.g. {base}{MARGIN_SEP}24"
        )
    return Regime(f"{base}{MARGIN_SEP}{margin_v:g}", regime.slew_v_per_s, regime.settle_s,
                  regime.hysteresis, margin_v)


def refuse_builtin_name(data: Any, source: str) -> Any:
    """``data`` (a :class:`~tuner.eval.regime_files.RegimeFile`) unless it takes a built-in name.

    Raises:
        RegimeFileError: the file's ``name`` is one of :data:`REGIMES` (or ``NAME@M``).
    """
    from tuner.errors import RegimeFileError

    if data.name.split("@", 1)[0] in REGIMES:
        raise RegimeFileError(
            f"{source}: name={data.name!r} is a built-in regime; expected a name of your own "
            f"(not {', '.join(REGIMES)})"
        )
    return data


def regime_from_file(path: str) -> Regime:
    """The regime a regime file describes (its ``source`` is the path).

    Raises:
        RegimeFileError: the file cannot be read or holds a bad value.
    """
    from tuner.eval.regime_files import read_regime_file

    data = refuse_builtin_name(read_regime_file(path), str(path))
    return Regime(data.name, data.slew_v_per_s, data.settle_s, data.hysteresis,
                  data.margin_v if data.hysteresis == "approach" else 0.0,
                  seconds_per_au=data.seconds_per_au, source=str(path))


def regime_label(name: str) -> str:
    """What results call the regime ``name``: a file's ``name``, else ``name`` itself."""
    from tuner.eval.regime_files import is_regime_file

    return get_regime(name).name if is_regime_file(name) else name


def regime_params(names: Sequence[str]) -> dict[str, object]:
    """Flat MLflow params naming each regime and its constants (``regime.<name>.settle_s``)."""
    params: dict[str, object] = {}
    for name in names:
        regime = get_regime(name)
        for key, value in regime.constants().items():
            if key != "name":
                params[f"regime.{regime.name}.{key}"] = value
        if regime.source is not None:
            params[f"regime.{regime.name}.file"] = regime.source
    return params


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
    seconds_per_au: float = SECONDS_PER_AU

    @property
    def time_s(self) -> float:
        return self.motion_s + self.compute_s

    @property
    def time_au(self) -> float:
        return self.time_s / self.seconds_per_au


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
    return TraceTiming(motion_s=motion_s, compute_s=compute_s, seconds_per_au=regime.au_s)


def regimes_json() -> str:
    """The regimes and the a.u. conversion as JSON (``aligntune regimes``)."""
    payload = {
        "seconds_per_au": SECONDS_PER_AU,
        "regimes": {name: _public(asdict(r)) for name, r in REGIMES.items()},
    }
    return json.dumps(payload, indent=2)


def _public(fields: dict[str, object]) -> dict[str, object]:
    """A regime's fields without the unset optional ones (a.u. conversion, source file)."""
    return {
        k: v for k, v in fields.items()
        if not (k in ("seconds_per_au", "source") and v is None)
    }


def config_regime(name: str, provenance: Mapping[str, Any]) -> Regime:
    """The regime an exported config names, its own regime file's content included.

    A config tuned under a regime file records the file's content in its provenance
    (``regime_file``) and the file's ``name`` as its regime, so it runs without the file.

    Raises:
        UnknownRegimeError: ``name`` is neither known, nor a file, nor recorded.
    """
    from tuner.eval.regime_files import is_regime_file, parse_regime_file

    recorded = provenance.get("regime_file")
    if isinstance(recorded, Mapping) and recorded.get("name") == name and not is_regime_file(name):
        source = "the config's provenance regime_file"
        data = refuse_builtin_name(parse_regime_file(dict(recorded), source), source)
        return Regime(data.name, data.slew_v_per_s, data.settle_s, data.hysteresis,
                      data.margin_v if data.hysteresis == "approach" else 0.0,
                      seconds_per_au=data.seconds_per_au)
    return get_regime(name)


def regime_mismatch(recorded: object, regime: Regime) -> str | None:
    """Why ``regime`` differs from the constants a config recorded (None: the same or unknown).

    Args:
        recorded: the config's ``regime_constants`` provenance (None when absent).
        regime: the regime of this run.
    """
    if not isinstance(recorded, Mapping):
        return None
    current = regime.constants()
    keys = ("slew_v_per_s", "settle_s", "hysteresis", "margin_v", "seconds_per_au")
    differs = [k for k in keys if k in recorded and not _same(recorded[k], current[k])]
    if not differs:
        return None
    pairs = ", ".join(f"{k} {recorded[k]!r} -> {current[k]!r}" for k in differs)
    return (f"the config was tuned under regime {recorded.get('name', '?')!r}, this run uses "
            f"{regime.name!r} ({pairs})")


def _same(a: object, b: object) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return bool(np.isclose(float(a), float(b), rtol=1e-9, atol=0.0))
    return a == b
