"""A :class:`~algorithms.stage.Stage` over a VISA piezo controller and power meter.

Dialogues (one command per line, terminations from the bench file):

- piezo (Thorlabs MDT693-style): ``xvoltage=24.680`` sets channel x (no reply),
  ``xvoltage?`` answers ``[  24.7]`` (the display's 0.1 V resolution);
- meter (SCPI): ``SENS:CORR:WAV 1550`` and ``SENS:AVER:COUN 10`` on open, both
  read back with ``?`` and verified; ``MEAS:POW?`` answers the power in W.

What a move does, in order: check both targets against the bench limits in the
stage frame and, mapped, against the hard limit in controller volts (a bad target
raises :class:`~algorithms.errors.StageLimitError` before anything is written);
quantise to the 1 nm resolution (0.008 V, as the simulated card); write X then Y;
wait ``settle_s``; read both back and require ``|readback - setpoint| <=
readback_tolerance_v``. :attr:`VisaStage.position_v` is the verified setpoint
(the readback shows only 0.1 V); the readbacks are kept in :attr:`readbacks_v`.

Faults. A timeout, a garbled or out-of-range answer or a lost connection on a
query is retried ``retries`` times, each on a reopened session (so a late reply
cannot answer the next query). When the retries are spent a
:class:`StageFaultError` names the instrument, resource, command and answer. A
fault during a move reopens the piezo session, writes the last good (verified)
position back to both channels and verifies it; the message says whether that
restore was verified. A fault while measuring leaves the stage where it is, at
the last good position.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections.abc import Callable
from typing import Any

from algorithms.errors import GarbledAnswerError, StageFaultError, StageLimitError
from algorithms.hardware.bench import AxisConfig, BenchConfig, MeterConfig, PiezoConfig
from algorithms.stage import RESOLUTION_V, STAGE_MIN_V

#: Targets this far outside a limit (V) are accepted and clamped (as the simulated card).
LIMIT_TOLERANCE_V = 1e-9
_READBACK = re.compile(r"^\[\s*([-+]?\d+(?:\.\d*)?)\s*\]$")
#: The instrument dialogue: DEBUG each command and answer, WARNING each retry.
logger = logging.getLogger(__name__)


def quantise_v(value_v: float, low_v: float, high_v: float) -> float:
    """Round to the 1 nm resolution (as the simulated card), kept inside ``low_v..high_v``."""
    quantised_v = round(value_v / RESOLUTION_V) * RESOLUTION_V
    return min(max(quantised_v, low_v), high_v)


class VisaStage:
    """The probe card on a bench of VISA instruments.

    Use as a context manager (or call :meth:`open` / :meth:`close`); nothing is
    opened or written at construction.

    Args:
        bench: the validated bench file.
        resource_manager: a ``pyvisa.ResourceManager`` to use (default: one on
            ``bench.visa_library``, closed with the stage).
        clock: wall clock for latencies (s).
        sleep: how to wait ``settle_s``.

    Attributes:
        bounds_v: the bench's stage-frame travel (both axes' common range).
        move_latencies_s: wall seconds of each :meth:`move_to` (write, settle, readback).
        measure_latencies_s: wall seconds of each :meth:`measure`.
        readbacks_v: controller-volt readbacks ``(x, y)`` after each verified move.
        identities: the instruments' answers to their identity queries.
        retried: queries that succeeded only after a retry (``(command, reason)``).
    """

    def __init__(
        self,
        bench: BenchConfig,
        resource_manager: Any = None,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.bench = bench
        self.bounds_v: tuple[float, float] = bench.bounds_v
        self.move_latencies_s: list[float] = []
        self.measure_latencies_s: list[float] = []
        self.readbacks_v: list[tuple[float, float]] = []
        self.identities: dict[str, str] = {}
        self.retried: list[tuple[str, str]] = []
        self._rm = resource_manager
        self._own_rm = resource_manager is None
        self._sessions: dict[str, Any] = {}
        self._clock = clock
        self._sleep = sleep
        self._position_v = (STAGE_MIN_V, STAGE_MIN_V)
        self._setpoints_v: list[tuple[float, float]] = []

    # --- sessions -------------------------------------------------------------------------

    def __enter__(self) -> VisaStage:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open_resource_manager(self) -> None:
        """The VISA resource manager, made once (pyvisa is imported here: extra [hardware]).

        Raises:
            StageFaultError: pyvisa is missing, or its VISA library cannot be loaded.
        """
        if self._rm is not None:
            return
        try:
            import pyvisa
        except ImportError:
            raise StageFaultError(
                "pyvisa is not installed; install the extra: pip install 'aligntune[hardware]'"
            ) from None
        try:
            self._rm = pyvisa.ResourceManager(self.bench.visa_library)
        except (OSError, ValueError) as exc:
            raise StageFaultError(
                f"cannot load VISA library {self.bench.visa_library!r}: {exc}"
            ) from None

    def open(self) -> VisaStage:
        """Open both instruments, configure the meter, read the start position.

        Raises:
            StageFaultError: an instrument cannot be opened or answers wrongly.
        """
        self._open_resource_manager()
        try:
            for role in ("piezo", "meter"):
                self._connect(role)
                config = self._config(role)
                for command in config.init_commands:
                    self._write(role, command)
                if config.idn_query:
                    self.identities[role] = self._query(role, config.idn_query, str)
            self._setup_meter()
            self._position_v = self._read_position()
            logger.info("bench %s open at %s V", self.bench.name or "(unnamed)", self._position_v)
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Close the sessions (and the resource manager this stage opened)."""
        for session in self._sessions.values():
            try:
                session.close()
            except Exception:  # noqa: BLE001 - closing a dead session must not mask the fault
                pass
        self._sessions.clear()
        if self._own_rm and self._rm is not None:
            try:
                self._rm.close()
            except Exception:  # noqa: BLE001
                pass
            self._rm = None

    def _config(self, role: str) -> PiezoConfig | MeterConfig:
        return self.bench.piezo if role == "piezo" else self.bench.meter

    def _name(self, role: str) -> str:
        label = "piezo controller" if role == "piezo" else "power meter"
        return f"{label} {self._config(role).resource}"

    def _connect(self, role: str) -> None:
        config = self._config(role)
        try:
            session = self._rm.open_resource(config.resource)
            session.timeout = config.timeout_ms
            session.read_termination = config.read_termination
            session.write_termination = config.write_termination
            if config.baud_rate is not None:
                session.baud_rate = config.baud_rate
        except Exception as exc:  # noqa: BLE001 - pyvisa raises VisaIOError, OSError, ValueError
            raise StageFaultError(f"{self._name(role)}: cannot open: {_reason(exc)}") from None
        self._sessions[role] = session

    # --- I/O ------------------------------------------------------------------------------

    def _write(self, role: str, command: str) -> None:
        logger.debug("%s <- %s", self._name(role), command)
        try:
            self._sessions[role].write(command)
        except Exception as exc:  # noqa: BLE001
            raise StageFaultError(
                f"{self._name(role)}: command {command!r} failed: {_reason(exc)}"
            ) from None

    def _query(self, role: str, command: str, parse: Callable[[str], Any]) -> Any:
        """Send ``command``, parse the answer; retry per the bench, else raise a fault."""
        config = self._config(role)
        answer: str | None = None
        reason = ""
        for attempt in range(config.retries + 1):
            if attempt:
                logger.warning("%s: %r failed (%s); retry %d of %d on a reopened session",
                               self._name(role), command, reason, attempt, config.retries)
                self._reconnect(role)
            answer = None
            try:
                session = self._sessions[role]
                logger.debug("%s <- %s", self._name(role), command)
                session.write(command)
                answer = session.read()
                logger.debug("%s -> %r", self._name(role), answer)
                value = parse(answer.strip())
            except GarbledAnswerError as exc:
                reason = str(exc)
                continue
            except Exception as exc:  # noqa: BLE001 - timeouts, lost connections
                reason = _reason(exc)
                if "VI_ERROR_TMO" in reason:  # pyvisa-py reports a closed peer this way too
                    reason = f"timed out after {config.timeout_ms} ms (VI_ERROR_TMO)"
                continue
            if attempt:
                self.retried.append((command, reason))
            return value
        got = "no answer" if answer is None else f"answer {answer.strip()!r}"
        tries = f" after {config.retries + 1} attempts" if config.retries else ""
        raise StageFaultError(
            f"{self._name(role)}: command {command!r} got {got}{tries}: {reason}"
        )

    def _reconnect(self, role: str) -> None:
        """Close and reopen a session: a lost connection comes back, and replies that
        arrive late (after a timeout) cannot be mistaken for the next answer."""
        try:
            self._sessions[role].close()
        except Exception:  # noqa: BLE001 - the old session may be dead already
            pass
        self._connect(role)

    # --- meter ----------------------------------------------------------------------------

    def _setup_meter(self) -> None:
        meter = self.bench.meter
        self._write("meter", f"SENS:CORR:WAV {meter.wavelength_nm:g}")
        self._write("meter", f"SENS:AVER:COUN {meter.averaging_count:d}")
        wavelength_nm = self._query("meter", "SENS:CORR:WAV?", _number("wavelength"))
        if abs(wavelength_nm - meter.wavelength_nm) > 0.5:
            raise StageFaultError(
                f"{self._name('meter')}: command 'SENS:CORR:WAV?' answered {wavelength_nm:g} nm "
                f"after setting {meter.wavelength_nm:g} nm; expected the set wavelength"
            )
        count = self._query("meter", "SENS:AVER:COUN?", _number("averaging count"))
        if round(count) != meter.averaging_count:
            raise StageFaultError(
                f"{self._name('meter')}: command 'SENS:AVER:COUN?' answered {count:g} after "
                f"setting {meter.averaging_count}; expected the set averaging count"
            )

    def _parse_power(self, text: str) -> float:
        meter = self.bench.meter
        power_w = _number("power")(text)
        if not math.isfinite(power_w) or power_w > meter.max_power_w:
            raise GarbledAnswerError(
                f"power {text} W is out of range; expected 0-{meter.max_power_w:g} W"
            )
        if power_w < 0.0:
            if power_w < -meter.negative_floor_w:
                raise GarbledAnswerError(
                    f"power {text} W is negative beyond the floor -{meter.negative_floor_w:g} W"
                )
            power_w = 0.0
        return power_w

    def measure(self) -> float:
        """Optical power at the current position in W (``MEAS:POW?``).

        Raises:
            StageFaultError: no, garbled or out-of-range answer after the retries
                (the stage stays at :attr:`position_v`).
        """
        start_s = self._clock()
        power_w = self._query("meter", "MEAS:POW?", self._parse_power)
        self.measure_latencies_s.append(self._clock() - start_s)
        return power_w

    # --- piezo ----------------------------------------------------------------------------

    @property
    def position_v(self) -> tuple[float, float]:
        """The last verified ``(x, y)`` setpoint in stage-frame volts."""
        return self._position_v

    def _axes(self) -> tuple[tuple[str, AxisConfig], ...]:
        return (("x", self.bench.axes.x), ("y", self.bench.axes.y))

    def _check_target(self, name: str, axis: AxisConfig, value_v: float) -> float:
        low_v, high_v = axis.min_v, axis.max_v
        if not low_v - LIMIT_TOLERANCE_V <= value_v <= high_v + LIMIT_TOLERANCE_V:
            raise StageLimitError(
                f"move target {name}={value_v!r} V is outside the bench limits "
                f"{low_v:g}-{high_v:g} V of axis {name}; nothing was sent"
            )
        stage_v = quantise_v(float(value_v), low_v, high_v)
        controller_v = axis.to_controller_v(stage_v)
        hard_v = self.bench.piezo.hard_limit_controller
        if not 0.0 <= controller_v <= hard_v + LIMIT_TOLERANCE_V:
            raise StageLimitError(
                f"move target {name}={value_v!r} V is {controller_v:g} controller "
                f"{self.bench.piezo.unit}, outside the hard limit 0-{hard_v:g} "
                f"{self.bench.piezo.unit}; nothing was sent"
            )
        return stage_v

    def _readback(self, channel: str) -> float:
        controller_max_v = self.bench.piezo.controller_max_v
        tolerance_v = self.bench.piezo.readback_tolerance_v

        def parse(text: str) -> float:
            match = _READBACK.match(text)
            if match is None:
                raise GarbledAnswerError("expected a voltage in brackets such as '[  24.7]'")
            value_v = float(match.group(1))
            if not -tolerance_v <= value_v <= controller_max_v + tolerance_v:
                raise GarbledAnswerError(
                    f"{value_v:g} V is outside the controller's 0-{controller_max_v:g} V"
                )
            return value_v

        return self._query("piezo", f"{channel}voltage?", parse)

    def _set_and_verify(self, stage_v: tuple[float, float]) -> tuple[float, float]:
        """Write both setpoints, settle, read back; return the readbacks (controller V)."""
        targets = []
        for (name, axis), value_v in zip(self._axes(), stage_v):
            controller_v = axis.to_controller_v(value_v)
            targets.append((name, axis.channel, controller_v))
            self._write("piezo", f"{axis.channel}voltage={controller_v:.3f}")
        if self.bench.piezo.settle_s > 0.0:
            self._sleep(self.bench.piezo.settle_s)
        readbacks = []
        tolerance_v = self.bench.piezo.readback_tolerance_v
        for name, channel, controller_v in targets:
            readback_v = self._readback(channel)
            for _ in range(self.bench.piezo.retries):
                if abs(readback_v - controller_v) <= tolerance_v:
                    break
                self._sleep(self.bench.piezo.settle_s)  # still settling: look again
                readback_v = self._readback(channel)
            if abs(readback_v - controller_v) > tolerance_v:
                raise StageFaultError(
                    f"{self._name('piezo')}: command '{channel}voltage?' answered "
                    f"[{readback_v:6.1f}] after '{channel}voltage={controller_v:.3f}' "
                    f"(axis {name}); "
                    f"expected within {tolerance_v:g} V of the setpoint"
                )
            readbacks.append(readback_v)
        return (readbacks[0], readbacks[1])

    def _read_position(self) -> tuple[float, float]:
        """The start position: the readbacks, in the stage frame."""
        return tuple(  # type: ignore[return-value]
            axis.to_stage_v(self._readback(axis.channel)) for _, axis in self._axes()
        )

    def time_readback_s(self) -> float:
        """Wall seconds of reading both channels back without a move (the I/O of a move's
        verification, which a move's latency includes and its settling does not)."""
        start_s = self._clock()
        self._read_position()
        return self._clock() - start_s

    def move_to(self, x_v: float, y_v: float) -> None:
        """Move to ``(x_v, y_v)`` stage-frame volts and verify the readback.

        Raises:
            StageLimitError: a target is NaN or outside the bench limits (nothing sent).
            StageFaultError: an instrument fault; the last good position was
                written back (the message says whether that was verified).
        """
        target_v = (
            self._check_target("x", self.bench.axes.x, x_v),
            self._check_target("y", self.bench.axes.y, y_v),
        )
        start_s = self._clock()
        try:
            readbacks_v = self._set_and_verify(target_v)
        except StageFaultError as fault:
            raise StageFaultError(f"{fault}; {self._restore()}") from None
        self.move_latencies_s.append(self._clock() - start_s)
        self.readbacks_v.append(readbacks_v)
        self._setpoints_v.append(target_v)
        self._position_v = target_v

    def _restore(self) -> str:
        """Write the last good position back; say whether it was verified."""
        good_v = self._position_v
        where = f"({good_v[0]:.3f}, {good_v[1]:.3f}) V"
        if not all(
            axis.min_v - LIMIT_TOLERANCE_V <= v <= axis.max_v + LIMIT_TOLERANCE_V
            for (_, axis), v in zip(self._axes(), good_v)
        ):
            return f"the start position {where} is outside the bench limits: not restored"
        try:
            self._reconnect_piezo()
            self._set_and_verify(good_v)
        except StageFaultError as exc:
            return f"restoring the last good position {where} failed: {exc}"
        return f"stage returned to the last good position {where} ({self._READBACK_NAME} verified)"

    #: How a restored position is read back, for the restore's message.
    _READBACK_NAME = "readback"

    def _reconnect_piezo(self) -> None:
        """A fresh piezo connection before the last good position is written back."""
        self._reconnect("piezo")

    @property
    def max_readback_error_v(self) -> float:
        """Largest |readback - setpoint| over the verified moves (controller V)."""
        errors_v = [
            abs(readback - axis.to_controller_v(setpoint))
            for readbacks, setpoints in zip(self.readbacks_v, self._setpoints_v)
            for readback, setpoint, (_, axis) in zip(readbacks, setpoints, self._axes())
        ]
        return max(errors_v, default=0.0)


def _number(what: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            return float(text)
        except ValueError:
            raise GarbledAnswerError(f"expected a number ({what})") from None

    return parse


def _reason(exc: BaseException) -> str:
    """A one-line reason from a pyvisa / socket exception."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {text}"
