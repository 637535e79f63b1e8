"""A probe-card emulator on a TCP socket: the piezo controller and the power meter.

One port serves both dialogues (the commands do not overlap), so a bench file
addresses both instruments as ``TCPIP::127.0.0.1::5025::SOCKET``; each VISA
session is its own connection, and every connection drives the same
:class:`~tuner.probe_card.SimulatedStage`. Lines end with CR, LF or CR LF;
replies end with ``terminator`` (LF by default).

Piezo controller (Thorlabs MDT693-style; controller volts = stage volts; with
``piezo="gcs"`` a PI GCS controller instead, :mod:`tuner.sim.gcs_dialogue`):

- ``xvoltage=V`` / ``yvoltage=V`` / ``zvoltage=V``: set a channel, no reply. A
  value outside 0-``controller_max_v`` is refused (the output stays); the card's
  piezo travels 0-120 V, so a value above 120 V is refused as well. Z is stored only.
- ``xvoltage?``: ``[  24.7]``, the channel's voltage at the display's 0.1 V.
- ``id?``: an identity line; ``vlimit?``: ``[150]``.

Power meter (SCPI, short forms, case-insensitive):

- ``MEAS:POW?``: the card's power at the current position in W (17 digits).
- ``SENS:CORR:WAV NM`` / ``SENS:CORR:WAV?``; ``SENS:AVER:COUN N`` / ``SENS:AVER:COUN?``.
- ``*IDN?``, ``*RST``, ``*CLS``, ``SYST:ERR?``. An unknown command gets no reply
  (as SCPI: the client times out) and queues ``-113,"Undefined header"``.

For tests: ``EMU:POS?`` answers the stage's commanded ``x,y`` in volts (repr
precision), ``EMU:ACT?`` where the flexure really is (the same on the ideal card),
and :attr:`CardEmulator.log` holds every command received.

Physics (``physics=``, ``aligntune emulate --physics``): the emulated card gets the
piezo of :mod:`tuner.sim.physics`. The emulator stands for the controller *and* its
firmware, so the hysteresis strategy is the emulator's, not the client's: ``motion``
(``aligntune emulate --regime``, default HS-NH: the controller's inverse-P-I
feedforward) says whether each setpoint is compensated, reached through a reset to
0 V or approached from ``margin_v`` below, and runs the creep and drift clock. A bench
file only addresses the instruments; the client (``align --bench``) sends plain
setpoints, one channel at a time, and each is a move of the card.

Motion in time (``motion_latency=``, ``aligntune emulate --motion-latency
SLEW_V_PER_S,SETTLE_S``): each move of the card takes what that motion model says
(Eq. 2-3 with the emulated controller's hysteresis strategy). The setpoints written
since the last reply form one move, timed from the first of them to the first query
that follows (a readback, a power reading): that reply is held until the move is
done, as a controller answers a settled readback. A move's time is capped at
:data:`MAX_MOVE_S`.

Faults (:class:`Fault`, parsed from ``KIND:VALUE[:PREFIX]``): ``delay:S`` delays
every reply by S seconds; ``drop:N`` withholds the N-th reply; ``garble:N``
replaces the N-th reply with garbage; ``close:N`` closes the connection instead
of the N-th reply. With PREFIX only replies to commands starting with it count
(case-insensitive), e.g. ``garble:3:MEAS:POW?`` garbles the third power reading.
"""

from __future__ import annotations

import re
import socket
import socketserver
import threading
import time
from dataclasses import dataclass
from typing import Literal

from algorithms.motion import MotionModel
from algorithms.stage import STAGE_MAX_V, STAGE_MIN_V
from tuner.sim.gcs_dialogue import GcsController, GcsFaults
from tuner.sim.physics import PhysicsConfig
from tuner.sim.probe_card import MeterNoise, SimulatedStage
from tuner.sim.scenarios import Scenario

FaultKind = Literal["delay", "drop", "garble", "close"]
GARBLED_REPLY = "?#%garbled%#?"
#: Longest time one emulated move may take (s), whatever the motion model says.
MAX_MOVE_S = 10.0
#: Longest accepted command line (bytes); a longer one closes the connection.
MAX_LINE_BYTES = 4096
_SET = re.compile(r"^([xyz])voltage=\s*([-+]?\d+(?:\.\d*)?)$", re.IGNORECASE)
_GET = re.compile(r"^([xyz])voltage\?$", re.IGNORECASE)
#: Commands for the power meter when the piezo speaks GCS (the rest go to the GCS controller).
_METER = re.compile(r"^(MEAS:|SENS:|EMU:|SYST:ERR\?|\*RST|\*CLS)", re.IGNORECASE)


@dataclass(frozen=True)
class Fault:
    """One injected fault.

    Attributes:
        kind: ``delay``, ``drop``, ``garble`` or ``close``.
        value: seconds for ``delay``; the 1-based index N of the reply otherwise.
        match: only replies to commands starting with this (case-insensitive) count.
    """

    kind: FaultKind
    value: float
    match: str | None = None

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``KIND:VALUE[:PREFIX]``, e.g. ``drop:5`` or ``garble:3:MEAS:POW?``.

        Raises:
            ValueError: unknown kind or a bad value (named in the message).
        """
        kind, _, rest = text.partition(":")
        value_text, _, match = rest.partition(":")
        if kind not in ("delay", "drop", "garble", "close"):
            raise ValueError(
                f"fault {text!r}: unknown kind {kind!r}; expected delay, drop, garble or close"
            )
        try:
            value = float(value_text)
        except ValueError:
            raise ValueError(f"fault {text!r}: {value_text!r} is not a number") from None
        if kind == "delay" and not 0.0 <= value <= 60.0:
            raise ValueError(f"fault {text!r}: delay {value} s; expected 0-60 s")
        if kind != "delay" and (value < 1 or value != int(value)):
            raise ValueError(f"fault {text!r}: reply index {value_text}; expected an integer >= 1")
        return cls(kind, value, match or None)

    def matches(self, command: str) -> bool:
        return self.match is None or command.upper().startswith(self.match.upper())


class _Handler(socketserver.BaseRequestHandler):
    """One connection: read lines, answer, until EOF, stop or the command cap."""

    server: _Server

    def handle(self) -> None:
        emulator = self.server.emulator
        sock: socket.socket = self.request
        sock.settimeout(emulator.poll_s)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        buffer = b""
        served = 0
        idle_s = 0.0
        while not emulator.stopping.is_set() and served < emulator.max_commands:
            try:
                chunk = sock.recv(4096)
            except TimeoutError:
                idle_s += emulator.poll_s
                if idle_s >= emulator.idle_timeout_s:
                    return
                continue
            except OSError:
                return
            if not chunk:
                return
            _quick_ack(sock)
            idle_s = 0.0
            buffer += chunk
            *lines, buffer = re.split(rb"\r\n|\r|\n", buffer)
            if len(buffer) > MAX_LINE_BYTES:
                return
            for raw in lines:
                command = raw.decode("ascii", errors="replace").strip()
                if not command:
                    continue
                served += 1
                if not emulator.serve(command, sock):
                    return


def _quick_ack(sock: socket.socket) -> None:
    """Acknowledge at once (Linux): a client's back-to-back small writes are not
    held by Nagle's algorithm for our delayed ACK (~40 ms per move otherwise)."""
    quickack = getattr(socket, "TCP_QUICKACK", None)
    if quickack is not None:
        try:
            sock.setsockopt(socket.IPPROTO_TCP, quickack, 1)
        except OSError:
            pass


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True
    block_on_close = True

    def __init__(self, address: tuple[str, int], emulator: CardEmulator) -> None:
        self.emulator = emulator
        super().__init__(address, _Handler)


class CardEmulator:
    """The card's piezo controller and power meter on one TCP port.

    Args:
        scenario: the window the simulated card reads.
        host: address to listen on (loopback by default).
        port: TCP port (0: a free one; see :attr:`port` after :meth:`start`).
        faults: injected faults.
        controller_max_v: the emulated controller's output limit (V).
        noise: meter noise of the simulated card (None: exact readings).
        seed: noise seed.
        terminator: appended to every reply.
        max_commands: commands one connection may send before it is closed.
        idle_timeout_s: an idle connection is closed after this long (s).
        physics: piezo physics of the card (None or ideal: the exact card).
        motion: the emulated controller's hysteresis strategy and clock; needed
            with non-ideal physics (e.g. ``get_regime("HS-NH").motion``).
        motion_latency: when given, every move takes the time this model says
            (real sleeps, at most :data:`MAX_MOVE_S` each); None: moves are instant.
        piezo: the piezo dialogue: ``ascii`` (MDT693-style) or ``gcs`` (a PI GCS 2
            subset, :mod:`tuner.sim.gcs_dialogue`); the meter is SCPI either way.
        gcs_faults: faults of the GCS controller (``piezo="gcs"`` only).
        gcs_servo_on: whether the GCS servos start switched on.

    Attributes:
        stage: the simulated card.
        log: every command received, in order (``"#conn command"``).
        events: the faults applied, in order.
    """

    poll_s = 0.1

    def __init__(
        self,
        scenario: Scenario,
        host: str = "127.0.0.1",
        port: int = 0,
        faults: tuple[Fault, ...] = (),
        controller_max_v: float = 150.0,
        noise: MeterNoise | None = None,
        seed: int = 0,
        terminator: str = "\n",
        max_commands: int = 1_000_000,
        idle_timeout_s: float = 600.0,
        physics: PhysicsConfig | str | None = None,
        motion: MotionModel | None = None,
        motion_latency: MotionModel | None = None,
        piezo: Literal["ascii", "gcs"] = "ascii",
        gcs_faults: GcsFaults | None = None,
        gcs_servo_on: bool = False,
    ) -> None:
        self.scenario = scenario
        self.stage = SimulatedStage(scenario, noise=noise, seed=seed, physics=physics,
                                    motion=motion)
        self.host = host
        self.port = port
        self.faults = tuple(faults)
        self.controller_max_v = controller_max_v
        self.terminator = terminator
        self.max_commands = max_commands
        self.idle_timeout_s = idle_timeout_s
        self.log: list[str] = []
        self.events: list[str] = []
        self.stopping = threading.Event()
        self._lock = threading.Lock()
        self._counts = [0] * len(self.faults)
        self._z_v = 0.0
        self._wavelength_nm = 1550.0
        self._averaging = 1
        self._errors: list[str] = []
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None
        self.motion_latency = motion_latency
        self.gcs: GcsController | None = None
        if piezo == "gcs":
            self.gcs = GcsController(
                lambda x_v, y_v: self.stage.move_to(x_v, y_v), lambda: self.stage.position_v,
                f"aligntune,card-emulator E-727 GCS subset,{scenario.scenario_id},1",
                gcs_faults or GcsFaults(), servo_on=gcs_servo_on, on_move=self._start_move)
        self._move_from_v: tuple[float, float] | None = None
        self._move_started_s = 0.0

    # --- life cycle -----------------------------------------------------------------------

    def start(self) -> CardEmulator:
        """Listen and serve in a background thread.

        Raises:
            OSError: the address cannot be bound (in use, not local).
        """
        self._server = _Server((self.host, self.port), self)
        self.port = self._server.server_address[1]
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": self.poll_s},
            name=f"card-emulator-{self.port}", daemon=True,
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving, close every connection and join the threads."""
        self.stopping.set()
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()  # joins the connection threads (block_on_close)
            self._server = None
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def __enter__(self) -> CardEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def resource(self) -> str:
        """The VISA resource name of this emulator."""
        return f"TCPIP::{self.host}::{self.port}::SOCKET"

    @property
    def position_v(self) -> tuple[float, float]:
        """The simulated card's ``(x, y)`` in volts."""
        with self._lock:
            return self.stage.position_v

    @property
    def set_commands(self) -> list[str]:
        """The voltage-setting commands received (moves attempted)."""
        with self._lock:
            return [line for line in self.log if "voltage=" in line.lower()]

    # --- dialogue -------------------------------------------------------------------------

    def serve(self, command: str, sock: socket.socket) -> bool:
        """Answer one command on ``sock``; False closes the connection."""
        with self._lock:
            self.log.append(command)
            reply = self._respond(command)
            if reply is None:
                return True
            delay_s, action = self._fault_for(command)
            delay_s += self._move_wait_s()
        if delay_s > 0.0 and self.stopping.wait(delay_s):
            return False
        if action == "drop":
            return True
        if action == "close":
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            return False
        if action == "garble":
            reply = GARBLED_REPLY
        try:
            sock.sendall((reply + self.terminator).encode("ascii"))
        except OSError:
            return False
        return True

    def _fault_for(self, command: str) -> tuple[float, str | None]:
        delay_s, action = 0.0, None
        for index, fault in enumerate(self.faults):
            if not fault.matches(command):
                continue
            if fault.kind == "delay":
                delay_s += fault.value
                continue
            self._counts[index] += 1
            if self._counts[index] == int(fault.value) and action is None:
                action = fault.kind
                self.events.append(f"{fault.kind} reply {int(fault.value)} to {command!r}")
        return delay_s, action

    def _start_move(self) -> None:
        """Note where a move starts (its first setpoint since the last reply)."""
        if self.motion_latency is not None and self._move_from_v is None:
            self._move_from_v = self.stage.position_v
            self._move_started_s = time.monotonic()

    def _move_wait_s(self) -> float:
        """Seconds until the pending move is done (0 without one); ends the move."""
        if self.motion_latency is None or self._move_from_v is None:
            return 0.0
        cost_s = float(self.motion_latency.costs_from_s(self._move_from_v,
                                                        [self.stage.position_v])[0])
        self._move_from_v = None
        done_s = self._move_started_s + min(cost_s, MAX_MOVE_S)
        return max(0.0, done_s - time.monotonic())

    def _set_channel(self, channel: str, value_v: float) -> None:
        limit_v = min(self.controller_max_v, STAGE_MAX_V)
        if not STAGE_MIN_V <= value_v <= limit_v:
            self.events.append(f"refused {channel}voltage={value_v} (0-{limit_v:g} V)")
            return
        if channel in ("x", "y"):
            self._start_move()
        x_v, y_v = self.stage.position_v
        if channel == "x":
            self.stage.move_to(value_v, y_v)
        elif channel == "y":
            self.stage.move_to(x_v, value_v)
        else:
            self._z_v = value_v

    def _channel_v(self, channel: str) -> float:
        x_v, y_v = self.stage.position_v
        return {"x": x_v, "y": y_v, "z": self._z_v}[channel]

    def _respond(self, command: str) -> str | None:
        """The reply to ``command`` (None: no reply)."""
        if self.gcs is not None and not _METER.match(command):
            return self.gcs.respond(command)
        match = _SET.match(command)
        if match:
            self._set_channel(match.group(1).lower(), float(match.group(2)))
            return None
        match = _GET.match(command)
        if match:
            return f"[{self._channel_v(match.group(1).lower()):6.1f}]"
        upper = command.upper()
        head, _, argument = upper.partition(" ")
        if upper == "MEAS:POW?":
            return f"{self.stage.measure():.17E}"
        if head == "SENS:CORR:WAV" and argument:
            return self._set_number("_wavelength_nm", argument, float)
        if head == "SENS:AVER:COUN" and argument:
            return self._set_number("_averaging", argument, int)
        replies = {
            "SENS:CORR:WAV?": lambda: f"{self._wavelength_nm:.6E}",
            "SENS:AVER:COUN?": lambda: str(self._averaging),
            "*IDN?": lambda: f"aligntune,card-emulator,{self.scenario.scenario_id},1",
            "ID?": lambda: f"aligntune card emulator (MDT693-style), {self.scenario.scenario_id}",
            "VLIMIT?": lambda: f"[{self.controller_max_v:g}]",
            "EMU:POS?": lambda: "{!r},{!r}".format(*self.stage.position_v),
            "EMU:ACT?": lambda: "{!r},{!r}".format(*map(float, self.stage.actual_position_v)),
            "SYST:ERR?": lambda: self._errors.pop(0) if self._errors else '+0,"No error"',
        }
        if upper in replies:
            return replies[upper]()
        if upper in ("*RST", "*CLS"):
            self._errors.clear()
            return None
        self._errors.append('-113,"Undefined header"')
        self.events.append(f"unknown command {command!r}")
        return None

    def _set_number(self, name: str, text: str, kind: type) -> None:
        try:
            setattr(self, name, kind(float(text)) if kind is int else kind(text))
        except ValueError:
            self._errors.append('-104,"Data type error"')
        return None
