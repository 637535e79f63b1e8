"""A :class:`~algorithms.stage.Stage` over a PI piezo controller (GCS, through PIPython)
and a power meter.

The piezo is driven with PIPython's own client: :class:`pipython.GCSDevice` over its
TCP gateway :class:`~pipython.pidevice.interfaces.pisocket.PISocket` (no vendor
DLL); PIPython asks ``ERR?`` after every command and raises ``GCSError`` with the
controller's code. The power meter is the SCPI one of :class:`VisaStage`. PIPython
(the ``aligntune[hardware]`` extra) is imported when the stage is opened.

What opening does: connect the meter (VISA) and the controller (GCS), read
``*IDN?``, check ``SVO?`` on both axes (switching the servos on with ``SVO`` when
the bench file says ``servo_on: true``, else refusing a servo that is off), read
the start position with ``POS?``.

What a move does, in order: check both targets against the bench limits in the
stage frame and, mapped to controller units, against the hard limit (a bad target
raises :class:`~algorithms.errors.StageLimitError` before anything is sent);
quantise to 1 nm; ``MOV`` both axes in one command; poll ``ONT?`` until both are on
target (at most ``on_target_timeout_s``); wait ``settle_s``; read ``POS?`` and require
``|POS - target| <= position_tolerance``.

Faults (a GCS error code, a servo that is off, a move that never comes on target,
a readback off target, a dropped connection) raise
:class:`~algorithms.errors.StageFaultError` naming the controller and what it
answered; a fault during a move reconnects, writes the last good position back,
waits for it on target and verifies it, and the message says whether that worked.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from algorithms.errors import StageFaultError
from algorithms.hardware.bench import BenchConfig, GcsPiezoConfig
from algorithms.hardware.visa_stage import VisaStage


class GcsStage(VisaStage):
    """The probe card on a PI GCS piezo controller and a VISA power meter.

    Use as a context manager; nothing is opened or sent at construction.

    Args:
        bench: the validated bench file (``piezo.driver: gcs``).
        resource_manager: a ``pyvisa.ResourceManager`` for the meter (default: one
            on ``bench.visa_library``, closed with the stage).
        clock: wall clock for latencies (s).
        sleep: how to wait (settling, on-target polling).
        connect: builds a connected ``GCSDevice`` for ``(host, port)`` (default:
            PIPython's ``GCSDevice`` over ``PISocket``; tests may pass another).
    """

    def __init__(
        self,
        bench: BenchConfig,
        resource_manager: Any = None,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        connect: Callable[[str, int, int], Any] | None = None,
    ) -> None:
        if not isinstance(bench.piezo, GcsPiezoConfig):
            raise StageFaultError(
                f"bench piezo driver {bench.piezo.driver!r}: GcsStage needs driver: gcs"
            )
        super().__init__(bench, resource_manager, clock, sleep)
        self._gcs_config: GcsPiezoConfig = bench.piezo
        self._connect_gcs = connect or _pipython_device
        self._device: Any = None

    # --- sessions -------------------------------------------------------------------------

    def open(self) -> GcsStage:
        """Open the meter and the controller, check the servos, read the start position.

        Raises:
            StageFaultError: an instrument cannot be opened, answers wrongly, or a
                servo is off (and the bench file does not switch it on).
        """
        self._open_resource_manager()
        try:
            self._connect("meter")
            meter = self.bench.meter
            for command in meter.init_commands:
                self._write("meter", command)
            if meter.idn_query:
                self.identities["meter"] = self._query("meter", meter.idn_query, str)
            self._setup_meter()
            self._open_gcs()
            self.identities["piezo"] = " ".join(str(self._gcs("*IDN?", "qIDN")).split())
            self._check_servos(switch_on=self._gcs_config.servo_on)
            self._position_v = self._read_position()
        except BaseException:
            self.close()
            raise
        return self

    def _open_gcs(self) -> None:
        config = self._gcs_config
        try:
            self._device = self._connect_gcs(config.host, config.port, config.timeout_ms)
        except StageFaultError:
            raise
        except Exception as exc:  # noqa: BLE001 - sockets and PIPython raise many kinds
            raise StageFaultError(f"{self._name('piezo')}: cannot open: {_why(exc)}") from None

    def _close_gcs(self) -> None:
        device, self._device = self._device, None
        if device is not None:
            try:  # GCSDevice's own exit: unregisters its (class-wide) callback, then closes
                device.__exit__(None, None, None)
            except Exception:  # noqa: BLE001, S110 - closing a dead connection must not mask the fault
                pass

    def close(self) -> None:
        """Close the controller connection, then the meter session."""
        self._close_gcs()
        super().close()

    def _name(self, role: str) -> str:
        if role == "piezo":
            return f"PI GCS controller {self._gcs_config.resource}"
        return super()._name(role)

    # --- GCS calls ------------------------------------------------------------------------

    def _gcs(self, command: str, method: str, *args: Any) -> Any:
        """Call a PIPython method; a GCS error or a lost link becomes a named fault."""
        if self._device is None:
            raise StageFaultError(f"{self._name('piezo')}: not connected (command {command!r})")
        try:
            return getattr(self._device, method)(*args)
        except Exception as exc:  # noqa: BLE001 - GCSError, OSError, timeouts
            raise StageFaultError(
                f"{self._name('piezo')}: command {command!r} failed: {_why(exc)}"
            ) from None

    def _axis_ids(self) -> tuple[str, str]:
        return (self._gcs_config.x_axis, self._gcs_config.y_axis)

    def _check_servos(self, switch_on: bool) -> None:
        ids = list(self._axis_ids())
        servo = self._gcs("SVO? " + " ".join(ids), "qSVO", ids)
        off = [axis for axis in ids if not servo.get(axis)]
        if off and switch_on:
            self._gcs("SVO " + " ".join(f"{a} 1" for a in off), "SVO", {a: True for a in off})
            servo = self._gcs("SVO? " + " ".join(ids), "qSVO", ids)
            off = [axis for axis in ids if not servo.get(axis)]
        if off:
            raise StageFaultError(
                f"{self._name('piezo')}: servo off on axis {', '.join(off)} (SVO? answered "
                f"{_answer(servo)}); expected closed loop (servo on)"
            )

    def _positions(self) -> tuple[float, float]:
        ids = list(self._axis_ids())
        answer = self._gcs("POS? " + " ".join(ids), "qPOS", ids)
        try:
            return (float(answer[ids[0]]), float(answer[ids[1]]))
        except (KeyError, TypeError, ValueError):
            raise StageFaultError(
                f"{self._name('piezo')}: command 'POS? {' '.join(ids)}' answered {answer!r}; "
                "expected a position for each axis"
            ) from None

    def _read_position(self) -> tuple[float, float]:
        """The start position: ``POS?``, in the stage frame."""
        controller = self._positions()
        return tuple(  # type: ignore[return-value]
            axis.to_stage_v(value) for (_, axis), value in zip(self._axes(), controller)
        )

    def time_readback_s(self) -> float:
        """Wall seconds of one ``POS?`` without a move (the I/O of a move's verification)."""
        start_s = self._clock()
        self._positions()
        return self._clock() - start_s

    # --- moves ----------------------------------------------------------------------------

    def _set_and_verify(self, stage_v: tuple[float, float]) -> tuple[float, float]:
        """``MOV`` both axes, wait on target, settle, verify ``POS?``; the readbacks."""
        config = self._gcs_config
        ids = self._axis_ids()
        targets = {
            axis_id: axis.to_controller_v(value)
            for axis_id, (_, axis), value in zip(ids, self._axes(), stage_v)
        }
        self._gcs("MOV " + " ".join(f"{a} {v:.6f}" for a, v in targets.items()), "MOV",
                  {a: round(v, 6) for a, v in targets.items()})
        self._wait_on_target(list(ids))
        if config.settle_s > 0.0:
            self._sleep(config.settle_s)
        readbacks = self._positions()
        for (name, _), axis_id, readback in zip(self._axes(), ids, readbacks):
            if abs(readback - targets[axis_id]) > config.position_tolerance:
                raise StageFaultError(
                    f"{self._name('piezo')}: command 'POS? {axis_id}' answered {readback:g} "
                    f"{config.unit} after 'MOV {axis_id} {targets[axis_id]:.6f}' (axis {name}); "
                    f"expected within {config.position_tolerance:g} {config.unit} of the target"
                )
        return readbacks

    def _wait_on_target(self, ids: list[str]) -> None:
        config = self._gcs_config
        deadline_s = self._clock() + config.on_target_timeout_s
        while True:
            on_target = self._gcs("ONT? " + " ".join(ids), "qONT", ids)
            if all(on_target.get(axis) for axis in ids):
                return
            if self._clock() >= deadline_s:
                self._check_servos(switch_on=False)  # a servo that dropped says so
                raise StageFaultError(
                    f"{self._name('piezo')}: not on target after "
                    f"{config.on_target_timeout_s:g} s (ONT? answered {_answer(on_target)}); "
                    "expected every axis on target"
                )
            if config.on_target_poll_s > 0.0:
                self._sleep(config.on_target_poll_s)

    #: A restored position is read back with POS? (for the restore message).
    _READBACK_NAME = "POS?"

    def _reconnect_piezo(self) -> None:
        """Close and reopen the GCS connection, then check the servos again."""
        self._close_gcs()
        self._open_gcs()
        self._check_servos(switch_on=self._gcs_config.servo_on)


def _why(exc: BaseException) -> str:
    """One line from a PIPython / socket exception, with the GCS error code when there is one."""
    code = getattr(exc, "val", None)
    text = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(code, int):
        return f"GCS error {code}: {text}"
    return f"{type(exc).__name__}: {text}"


def _answer(values: Any) -> str:
    try:
        return " ".join(f"{axis}={int(bool(v))}" for axis, v in dict(values).items())
    except (TypeError, ValueError):
        return repr(values)


def _pipython_device(host: str, port: int, timeout_ms: int) -> Any:
    """A ``GCSDevice`` on PIPython's TCP gateway (imported here: the ``[hardware]`` extra)."""
    try:
        from pipython import GCSDevice
        from pipython.pidevice.interfaces.pisocket import PISocket
    except ImportError:
        raise StageFaultError(
            "PIPython is not installed; install the extra: pip install 'aligntune[hardware]'"
        ) from None

    class _Socket(PISocket):
        """PISocket whose close is idempotent (GCSDevice closes again when collected)."""

        def close(self) -> None:
            if self._connected:
                super().close()

    gateway = _Socket(host=host, port=port)
    gateway.settimeout(timeout_ms)
    device = GCSDevice(gateway=gateway)
    device.timeout = timeout_ms  # GCSMessages' read timeout (ms)
    return device
