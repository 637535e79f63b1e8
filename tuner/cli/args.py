"""What every ``aligntune`` command shares: the one-line-error parser and argument types.

Every error the user can cause prints one line on stderr naming the bad value
and what was expected, and exits with status :data:`EXIT_USAGE` (no traceback).
"""

from __future__ import annotations

import argparse
import errno
import math
from collections.abc import Callable
from typing import NoReturn, TypeVar

from tuner.tracking.uris import mask_uri

T = TypeVar("T")

EXIT_USAGE = 2
DEFAULT_STORAGE = "sqlite:///runs/optuna.db"


def one_line(text: str) -> str:
    """``text`` on one line (line breaks become ``"; "``), passwords masked.

    The last guard of the CLI contract: whatever an error message holds (a
    library's multi-line text, a URL with a password), the user sees one line
    without secrets.
    """
    lines = [line.strip() for line in str(text).splitlines() if line.strip()]
    return mask_uri("; ".join(lines))


#: errno values of a write the machine refused: no space, quota, read-only, permission.
_DISK_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG)
#: What SQLite (through SQLAlchemy) says for the same causes.
_DISK_WORDS = ("database or disk is full", "attempt to write a readonly database",
               "disk i/o error")


def disk_problem(exc: BaseException) -> str | None:
    """One line for an error caused by a full or refused disk (in ``exc`` or its causes), else None.

    Names the file when the error does; the work already written elsewhere is kept.
    """
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in _DISK_ERRNOS:
            where = f" writing {str(exc.filename)!r}" if exc.filename else ""
            return (f"{exc.strerror or exc}{where}; expected a writable folder with free space "
                    "(nothing incomplete is left under the final name)")
        text = str(exc).lower()
        word = next((w for w in _DISK_WORDS if w in text), None)
        if word is not None:
            return (f"the database refused a write ({word}); expected a writable folder with "
                    "free space (committed trials and runs are kept)")
        exc = exc.__cause__ or exc.__context__
    return None


class Parser(argparse.ArgumentParser):
    """argparse that reports errors on one line."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"aligntune: error: {one_line(message)} (see '{self.prog} --help')\n")


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``, or one clear line."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"got {value}; expected an integer >= {minimum}")
        return value

    return parse


positive_int = int_at_least(1)
non_negative_int = int_at_least(0)


def non_negative_float(text: str) -> float:
    """An argparse type: a number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"got {value}; expected a number >= 0")
    return value


def finite_non_negative_float(text: str) -> float:
    """An argparse type: a finite number >= 0 (``inf`` and ``nan`` refused)."""
    value = non_negative_float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"got {value}; expected a finite number >= 0")
    return value


def comma_list(text: str) -> list[str]:
    """An argparse type: ``a, b,c`` -> ``["a", "b", "c"]`` (empty items dropped, none at
    all refused).
    """
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"{text!r} names nothing; expected comma-separated names")
    return items


def port_number(text: str) -> int:
    """An argparse type: a TCP port, 0 (any free port) to 65535."""
    value = int_at_least(0)(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"got {value}; expected a TCP port 0-65535")
    return value


def add_truth_option(p: argparse.ArgumentParser) -> None:
    """``--truth generator|scan``: where a generated world's ground truth comes from."""
    p.add_argument("--truth", choices=("generator", "scan"), default="generator",
                   help="ground truth of a generated world (a folder with manifest.yaml): "
                        "generator (default: the die's noise-free light) or scan (the RBF "
                        "rebuild of its noisy CSV, as for real scans, which always use it)")


def number_pair(text: str, convert: Callable[[str], T], expected: str) -> tuple[T, T]:
    """Two comma-separated numbers, ``convert`` ed; else an argparse error ending in
    ``expected``.
    """
    try:
        first, second = (convert(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected {expected}") from None
    return first, second


def noise_pair(text: str) -> tuple[float, float]:
    """An argparse type: ``REL,ABS_W`` meter noise (``0.01,1e-9``: 1 % plus 1 nW), both >= 0."""
    relative, absolute_w = number_pair(
        text, float, "REL,ABS_W, two numbers such as 0.01,1e-9 (1 % plus 1 nW)")
    if not (relative >= 0.0 and absolute_w >= 0.0) or not all(
        v < float("inf") for v in (relative, absolute_w)
    ):
        raise argparse.ArgumentTypeError(f"{text!r}: expected REL,ABS_W both finite and >= 0")
    return relative, absolute_w


#: How aligner compute time enters the alignment time (``--compute``).
COMPUTE_MODES = ("measured", "excluded", "fixed")


def add_compute_option(p: argparse.ArgumentParser) -> None:
    """``--compute measured|excluded|fixed`` (default measured)."""
    p.add_argument("--compute", choices=COMPUTE_MODES, default="measured",
                   help="how aligner compute time enters the alignment time")


def add_escape_cost_option(p: argparse.ArgumentParser) -> None:
    """``--escape-cost-s``: the price of a failure the aligner did not notice."""
    p.add_argument("--escape-cost-s", type=non_negative_float, default=600.0,
                   help="seconds per undetected failed die, one whose verdict was ok: it is "
                        "measured misaligned (default 600)")


def add_tracking_options(p: argparse.ArgumentParser) -> None:
    """``--tracking-uri URI`` and ``--no-tracking``."""
    p.add_argument("--tracking-uri", help="MLflow tracking URI (default sqlite:///runs/mlflow.db)")
    p.add_argument("--no-tracking", action="store_true", help="do not log to MLflow")
