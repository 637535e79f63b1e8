"""A PI GCS 2.0 piezo controller (E-7xx subset) for the card emulator (``emulate --piezo gcs``).

Two closed-loop axes, ``1`` (x) and ``2`` (y), in micrometres: the card's 0-120 V
stage frame at 8 V/um is 0-15 um. Commands (one per line; several axes per
command, as PIPython sends them):

- ``*IDN?``, ``CSV?`` (``2.0``: GCS 2), ``SAI?``, ``HLP?``;
- ``SVO A V [A V ...]`` / ``SVO? [A ...]``: servo on (1) or off (0);
- ``MOV A P [A P ...]`` / ``MOV? [A ...]``: target positions (um); ``POS? [A ...]``:
  where the axes are; ``ONT? [A ...]``: on target (1) or moving (0);
- ``VOL? [A ...]``: the piezo voltage of each axis (V);
- ``ERR?``: the last error code, then 0 (PIPython asks after every command).

A ``MOV`` with an unknown axis (error 15), the servo off (error 5) or a target
outside 0-15 um (error 7) moves nothing, as the controller. A query's reply lists
one ``AXIS=VALUE`` per line, every line but the last ending in a space (GCS).
Unknown commands set error 2 and get no reply.

Faults for tests and the CLI (:class:`GcsFaults`): the N-th ``MOV`` raises a GCS
error (``gcs-error:N``), switches the servo off (``servo-off:N``) or never reaches
its target (``stuck:N``).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

#: Micrometres per stage volt (8 V/um).
UM_PER_V = 1.0 / 8.0
#: The controller's axes, in stage order (x, y).
GCS_AXES: tuple[str, ...] = ("1", "2")
#: The closed-loop travel of each axis (um).
TRAVEL_UM = (0.0, 15.0)
#: GCS error codes the subset sets.
ERR_UNKNOWN_COMMAND = 2
ERR_SERVO_OFF = 5
ERR_OUT_OF_LIMITS = 7
ERR_STOPPED = 10
ERR_ILLEGAL_AXIS = 15
_NUMBER = re.compile(r"^[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?$")


@dataclass(frozen=True)
class GcsFaults:
    """Faults of the emulated GCS controller, each at the N-th ``MOV`` (1-based; 0: never).

    Attributes:
        error_at_mov: that MOV is refused with :data:`ERR_STOPPED` (``ERR?`` reports it).
        servo_off_at_mov: the servo of axis 1 drops just before that MOV (error 5).
        stuck_at_mov: that MOV never comes on target (``ONT?`` stays 0).
    """

    error_at_mov: int = 0
    servo_off_at_mov: int = 0
    stuck_at_mov: int = 0

    @classmethod
    def parse(cls, texts: tuple[str, ...]) -> GcsFaults:
        """``gcs-error:N``, ``servo-off:N``, ``stuck:N`` (repeatable).

        Raises:
            ValueError: an unknown kind or a bad N (named in the message).
        """
        kinds = {"gcs-error": "error_at_mov", "servo-off": "servo_off_at_mov",
                 "stuck": "stuck_at_mov"}
        values: dict[str, int] = {}
        for text in texts:
            kind, _, number = text.partition(":")
            if kind not in kinds:
                raise ValueError(f"GCS fault {text!r}: unknown kind {kind!r}; expected "
                                 "gcs-error:N, servo-off:N or stuck:N")
            if not number.isdigit() or int(number) < 1:
                raise ValueError(f"GCS fault {text!r}: MOV index {number!r}; expected an "
                                 "integer >= 1")
            values[kinds[kind]] = int(number)
        return cls(**values)


class GcsController:
    """The GCS dialogue over a card: answers commands, moves the card through callbacks.

    Args:
        move_to: moves the card to ``(x_v, y_v)`` stage volts.
        position_v: the card's ``(x_v, y_v)``.
        identity: the ``*IDN?`` answer.
        faults: injected faults.
        servo_on: whether the servos start switched on.
        on_move: called before each accepted move (the emulator starts its clock).
    """

    def __init__(
        self,
        move_to: Callable[[float, float], None],
        position_v: Callable[[], tuple[float, float]],
        identity: str,
        faults: GcsFaults | None = None,
        servo_on: bool = False,
        on_move: Callable[[], None] = lambda: None,
    ) -> None:
        self._move_to = move_to
        self._position_v = position_v
        self._identity = identity
        self.faults = faults or GcsFaults()
        self.servo = {axis: servo_on for axis in GCS_AXES}
        self._on_move = on_move
        self._error = 0
        self._movs = 0
        self._stuck = False
        self._target_um = {axis: um for axis, um in zip(GCS_AXES, self._position_um())}

    def _position_um(self) -> tuple[float, float]:
        x_v, y_v = self._position_v()
        return (x_v * UM_PER_V, y_v * UM_PER_V)

    def respond(self, command: str) -> str | None:
        """The reply to ``command`` (None: no reply; errors go to ``ERR?``)."""
        head, _, rest = command.strip().partition(" ")
        head = head.upper()
        words = rest.split()
        handlers: dict[str, Callable[[list[str]], str | None]] = {
            "*IDN?": lambda _: self._identity, "CSV?": lambda _: "2.0",
            "SAI?": lambda _: " \n".join(GCS_AXES),
            "HLP?": lambda _: "*IDN? CSV? SAI? SVO SVO? MOV MOV? POS? ONT? VOL? ERR?",
            "ERR?": lambda _: self._take_error(),
            "SVO": self._set_servo, "MOV": self._mov,
            "SVO?": lambda a: self._per_axis(a, lambda axis: str(int(self.servo[axis]))),
            "MOV?": lambda a: self._per_axis(a, lambda axis: f"{self._target_um[axis]:.6f}"),
            "POS?": lambda a: self._per_axis(a, self._pos_text),
            "ONT?": lambda a: self._per_axis(a, lambda axis: "0" if self._stuck else "1"),
            "VOL?": lambda a: self._per_axis(a, self._vol_text),
        }
        handler = handlers.get(head)
        if handler is None:
            self._error = ERR_UNKNOWN_COMMAND
            return None
        return handler(words)

    def _take_error(self) -> str:
        code, self._error = self._error, 0
        return str(code)

    def _pos_text(self, axis: str) -> str:
        return f"{self._position_um()[GCS_AXES.index(axis)]:.6f}"

    def _vol_text(self, axis: str) -> str:
        return f"{self._position_v()[GCS_AXES.index(axis)]:.4f}"

    def _per_axis(self, words: list[str], value: Callable[[str], str]) -> str | None:
        axes = words or list(GCS_AXES)
        if any(axis not in GCS_AXES for axis in axes):
            self._error = ERR_ILLEGAL_AXIS
            return None
        return " \n".join(f"{axis}={value(axis)}" for axis in axes)

    def _pairs(self, words: list[str]) -> dict[str, float] | None:
        if not words or len(words) % 2 or any(not _NUMBER.match(v) for v in words[1::2]):
            self._error = 1  # parameter syntax error
            return None
        pairs = {axis: float(value) for axis, value in zip(words[::2], words[1::2])}
        if any(axis not in GCS_AXES for axis in pairs):
            self._error = ERR_ILLEGAL_AXIS
            return None
        return pairs

    def _set_servo(self, words: list[str]) -> None:
        pairs = self._pairs(words)
        if pairs is not None:
            self.servo.update({axis: bool(int(v)) for axis, v in pairs.items()})

    def _mov(self, words: list[str]) -> None:
        pairs = self._pairs(words)
        if pairs is None:
            return
        self._movs += 1
        if self._movs == self.faults.servo_off_at_mov:
            self.servo["1"] = False
        if self._movs == self.faults.error_at_mov:
            self._error = ERR_STOPPED
            return
        if not all(self.servo[axis] for axis in pairs):
            self._error = ERR_SERVO_OFF
            return
        if not all(TRAVEL_UM[0] <= um <= TRAVEL_UM[1] for um in pairs.values()):
            self._error = ERR_OUT_OF_LIMITS
            return
        self._target_um.update(pairs)
        self._stuck = self._movs == self.faults.stuck_at_mov
        self._on_move()
        if not self._stuck:
            x_um, y_um = (self._target_um[axis] for axis in GCS_AXES)
            self._move_to(x_um / UM_PER_V, y_um / UM_PER_V)
        return
