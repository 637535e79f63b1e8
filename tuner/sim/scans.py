"""Scan files: reading and validation (points or matrix, units by name), writing, bundled scans.

The canonical scan file is a CSV with the columns ``x``, ``y`` (drive voltages
in V) and ``power`` (optical power in W, linear); :func:`write_scan` writes it.
:func:`read_scan` also reads what instruments write: positions in micrometres
(``x_um``, ``y_um``, 8 V per um) and power in mW or dBm (``power_mw``,
``power_dbm``), as points or as a matrix (see :func:`read_scan_layout`). The
header is case-insensitive and whitespace-tolerant, extra columns are ignored,
and the scan's name is the file stem. A file it cannot use is refused with a
:class:`~tuner.errors.ScanFormatError` naming the file, the 1-based CSV line
and the value; no row is dropped silently (blank and ``#`` comment lines hold
no data and are skipped). The synthetic scans are drawn by :mod:`tuner.sim.synthetic`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from algorithms.files import atomic_write_text
from algorithms.stage import STAGE_MAX_V, STAGE_MIN_V, VOLTS_PER_UM
from tuner.errors import ScanFormatError


@dataclass(frozen=True, eq=False)
class Scan:
    """One measured (or synthetic) raster of optical power.

    Attributes:
        name: dataset name (the CSV's stem).
        x_v: X drive voltages in volts, shape ``(n,)``.
        y_v: Y drive voltages in volts, shape ``(n,)``.
        power_w: measured optical power in watts (linear), shape ``(n,)``.
    """

    name: str
    x_v: np.ndarray
    y_v: np.ndarray
    power_w: np.ndarray


def bundled_scans_dir() -> Path:
    """The folder of the bundled scan CSVs (``tuner/data``)."""
    return Path(__file__).resolve().parent.parent / "data"


def write_scan(scan: Scan, path: str | Path) -> None:
    """Write ``scan`` as ``x,y,power`` CSV, atomically (temp file + rename).

    Floats are written with ``repr`` (shortest exact round trip).

    Raises:
        ValueError: the scan's arrays differ in length.
    """
    x_v, y_v, power_w = (np.asarray(a, dtype=float).ravel() for a in
                         (scan.x_v, scan.y_v, scan.power_w))
    if not x_v.size == y_v.size == power_w.size:
        raise ValueError(
            f"scan {scan.name!r} has {x_v.size} x, {y_v.size} y and "
            f"{power_w.size} power values; expected equal lengths"
        )
    rows = zip(map(repr, x_v.tolist()), map(repr, y_v.tolist()), map(repr, power_w.tolist()))
    body = "x,y,power\n" + "".join(f"{x},{y},{p}\n" for x, y, p in rows)
    atomic_write_text(path, body)


REQUIRED_COLUMNS = ("x", "y", "power")
#: Fewest distinct points from which a surface is reconstructed.
MIN_SCAN_POINTS = 16
#: The brightest reading a ``power_dbm`` value may give (+30 dBm = 1 W).
MAX_DBM = 30.0
#: Each accepted column name, by quantity: name -> unit (case-insensitive).
COLUMN_UNITS: dict[str, dict[str, str]] = {
    "x": {"x": "V", "x_v": "V", "x_um": "um"},
    "y": {"y": "V", "y_v": "V", "y_um": "um"},
    "power": {"power": "W", "power_w": "W", "power_mw": "mW", "power_dbm": "dBm"},
}
_UNITS = {"x": "V", "y": "V", "power": "W"}


@dataclass(frozen=True)
class ScanLayout:
    """How a scan file was written: what :func:`read_scan_layout` read.

    Attributes:
        layout: ``"points"`` (one row per point) or ``"matrix"`` (a grid of readings).
        columns: the file's name of each quantity, ``{"x": "x_um", "y": "y_um",
            "power": "power_dbm"}`` (lower case).
        units: the unit of each quantity in the file (``V``/``um``, ``W``/``mW``/``dBm``).
    """

    layout: str
    columns: dict[str, str]
    units: dict[str, str]


def _to_canonical(unit: str, value: float) -> float:
    """``value`` in ``unit`` as volts (positions) or watts (power)."""
    if unit == "um":
        return value * VOLTS_PER_UM
    if unit == "mW":
        return value * 1e-3
    if unit == "dBm":
        return 1e-3 * 10.0 ** (value / 10.0)
    return value


def _resolve_columns(path: Path, line: int, names: list[str]) -> dict[str, int]:
    """The index of each quantity's column among ``names`` (lower case), units checked.

    Raises:
        ScanFormatError: a quantity's column is missing, repeated or given twice
            (``x`` and ``x_um``), a name looks like a quantity with an unknown unit
            (``power_nw``), or the two axes use different units (``x_um``, ``y_v``).
    """
    where = f"{path}: line {line}:"
    for name in sorted(set(names)):
        quantity, _, unit = name.partition("_")
        if unit and quantity in COLUMN_UNITS and name not in COLUMN_UNITS[quantity]:
            raise ScanFormatError(
                f"{where} column {name!r} has an unknown unit; expected one of "
                f"{', '.join(COLUMN_UNITS[quantity])}"
            )
    index: dict[str, int] = {}
    for quantity, accepted in COLUMN_UNITS.items():
        found = [n for n in accepted if n in names]
        for name in found:
            if names.count(name) > 1:
                raise ScanFormatError(
                    f"{where} column {name!r} appears {names.count(name)} times; expected it once"
                )
        if len(found) > 1:
            raise ScanFormatError(
                f"{where} columns {' and '.join(map(repr, found))} both give {quantity}; "
                "expected one column per quantity"
            )
        if not found:
            return {"missing": REQUIRED_COLUMNS.index(quantity)}
        index[quantity] = names.index(found[0])
    x_name, y_name = names[index["x"]], names[index["y"]]
    if COLUMN_UNITS["x"][x_name] != COLUMN_UNITS["y"][y_name]:
        raise ScanFormatError(
            f"{where} columns {x_name!r} and {y_name!r} mix units; expected both axes "
            "in V (x, y or x_v, y_v) or both in um (x_um, y_um)"
        )
    return index


def _header_columns(path: Path, line: int, header: list[str]) -> dict[str, int]:
    """Map each quantity (``x``, ``y``, ``power``) to its index in the header (at ``line``)."""
    names = [cell.strip().lower() for cell in header]
    index = _resolve_columns(path, line, names)
    if "missing" in index:
        missing = REQUIRED_COLUMNS[index["missing"]]
        raise ScanFormatError(
            f"{path}: line {line}: missing column {missing!r}; found columns {header!r}, "
            f"expected {', '.join(REQUIRED_COLUMNS)} (case-insensitive; units as in "
            f"{', '.join(COLUMN_UNITS[missing])})"
        )
    return index


def _parse_value(path: Path, line: int, name: str, unit: str, text: str) -> float:
    """Parse one cell of column ``name`` (in ``unit``) into volts or watts, range-checked."""
    where = f"{path}: line {line}: {name}"
    text = text.strip()
    if not text:
        raise ScanFormatError(f"{where} cell is empty; expected a number in {unit}")
    try:
        value = float(text)
    except ValueError:
        raise ScanFormatError(
            f"{where} value {text!r} is not a number; expected a number in {unit}"
        ) from None
    if not math.isfinite(value):
        raise ScanFormatError(f"{where} value {text!r} is not finite; expected a finite number")
    if unit == "dBm" and value > MAX_DBM:
        raise ScanFormatError(
            f"{where} {text!r} dBm is above +{MAX_DBM:g} dBm (1 W); expected a meter reading"
        )
    if unit in ("W", "mW") and value < 0.0:
        raise ScanFormatError(f"{where} {text!r} {unit} is negative; expected power >= 0 {unit}")
    converted = _to_canonical(unit, value)
    if unit in ("V", "um") and not STAGE_MIN_V <= converted <= STAGE_MAX_V:
        as_volts = "" if unit == "V" else f" = {converted:g} V"
        raise ScanFormatError(
            f"{where} {text!r} {unit}{as_volts} lies outside {STAGE_MIN_V:g}-{STAGE_MAX_V:g} V"
            + ("" if unit == "V" else f" ({STAGE_MAX_V / VOLTS_PER_UM:g} um at "
               f"{VOLTS_PER_UM:g} V/um)")
        )
    return converted


def _check_surface(path: Path, x_v: np.ndarray, y_v: np.ndarray) -> None:
    """Refuse too few points, or points all on one line."""
    count = x_v.size
    if count < MIN_SCAN_POINTS:
        raise ScanFormatError(
            f"{path}: {count} distinct points; at least {MIN_SCAN_POINTS} are needed "
            "to reconstruct a surface"
        )
    centred = np.column_stack([x_v - x_v.mean(), y_v - y_v.mean()])
    if np.linalg.matrix_rank(centred) < 2:
        raise ScanFormatError(
            f"{path}: all {count} points lie on one line; a surface needs points "
            "spread over both x and y (not collinear)"
        )


class _Points:
    """Points gathered in file order, refusing a point read twice."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.columns: dict[str, list[float]] = {name: [] for name in REQUIRED_COLUMNS}
        self.seen: dict[tuple[float, float], int] = {}

    def add(self, line: int, x_v: float, y_v: float, power_w: float) -> None:
        point = (x_v, y_v)
        if point in self.seen:
            raise ScanFormatError(
                f"{self.path}: line {line}: point (x={x_v!r} V, y={y_v!r} V) "
                f"duplicates line {self.seen[point]}; expected each point once"
            )
        self.seen[point] = line
        for name, value in zip(REQUIRED_COLUMNS, (x_v, y_v, power_w)):
            self.columns[name].append(value)


def _data_rows(reader: Any) -> Any:
    """``(line, row)`` of every row holding data: blank and ``#`` comment lines are skipped."""
    for row in reader:
        if any(cell.strip() for cell in row) and not row[0].lstrip().startswith("#"):
            yield reader.line_num, row


def _matrix_power_unit(path: Path, comments: list[str]) -> tuple[str, str]:
    """The power column named by a matrix file's ``# power_...`` comment line."""
    named = [c for c in comments if c in COLUMN_UNITS["power"]]
    if len(set(named)) != 1:
        found = f"found {sorted(set(named))}" if named else "found none"
        raise ScanFormatError(
            f"{path}: a matrix needs one comment line naming its power unit, "
            f"{' or '.join('# ' + n for n in COLUMN_UNITS['power'])}; {found}"
        )
    return named[0], COLUMN_UNITS["power"][named[0]]


def _read_matrix(path: Path, reader: Any, line: int, header: list[str],
                 comments: list[str]) -> tuple[_Points, ScanLayout]:
    """A grid: the first row holds x, the first column y, the top-left cell ``y_unit\\x_unit``."""
    y_name, _, x_name = header[0].strip().lower().partition("\\")
    names = [x_name.strip(), y_name.strip()]
    power_name, power_unit = _matrix_power_unit(path, comments)
    index = _resolve_columns(path, line, [*names, power_name])
    if "missing" in index:
        raise ScanFormatError(
            f"{path}: line {line}: top-left cell {header[0].strip()!r}; expected "
            "'y\\x', 'y_v\\x_v' or 'y_um\\x_um' (y down the first column, x along the first row)"
        )
    units = {"x": COLUMN_UNITS["x"][names[0]], "y": COLUMN_UNITS["y"][names[1]],
             "power": power_unit}
    while header and not header[-1].strip():  # a trailing comma
        header = header[:-1]
    xs_v = [_parse_value(path, line, names[0], units["x"], cell) for cell in header[1:]]
    points = _Points(path)
    for row_line, row in _data_rows(reader):
        while len(row) > len(header) and not row[-1].strip():
            row = row[:-1]
        if len(row) != len(header):
            raise ScanFormatError(
                f"{path}: line {row_line}: {len(row) - 1} readings after the y value; "
                f"expected {len(xs_v)}, one per x of line {line} (a rectangular grid)"
            )
        y_v = _parse_value(path, row_line, names[1], units["y"], row[0])
        for x_v, cell in zip(xs_v, row[1:]):
            power_w = _parse_value(path, row_line, power_name, power_unit, cell)
            points.add(row_line, x_v, y_v, power_w)
    layout = ScanLayout("matrix", {"x": names[0], "y": names[1], "power": power_name}, units)
    return points, layout


def _read_rows(path: Path) -> tuple[_Points, ScanLayout]:
    with path.open(newline="", encoding="utf-8-sig") as handle:
        reader = csv.reader(handle)
        comments: list[str] = []
        header = None
        for row in reader:
            first = row[0].strip() if row else ""
            if first.startswith("#"):
                comments.append(" ".join(",".join(row).lstrip("#").split()).lower())
            elif any(cell.strip() for cell in row):
                header = row
                break
        if header is None:
            raise ScanFormatError(
                f"{path}: the file is empty; expected a header 'x,y,power' and data rows"
            )
        line = reader.line_num
        if "\\" in header[0]:
            return _read_matrix(path, reader, line, header, comments)
        index = _header_columns(path, line, header)
        names = {q: header[i].strip().lower() for q, i in index.items()}
        units = {q: COLUMN_UNITS[q][names[q]] for q in REQUIRED_COLUMNS}
        points = _Points(path)
        for row_line, row in _data_rows(reader):
            values = [
                _parse_value(path, row_line, q if units[q] in ("V", "W") else names[q], units[q],
                             row[index[q]] if index[q] < len(row) else "")
                for q in REQUIRED_COLUMNS
            ]
            points.add(row_line, *values)
    return points, ScanLayout("points", names, units)


def read_scan_layout(path: str | Path) -> tuple[Scan, ScanLayout]:
    r"""Read and validate one scan file, and say how it was written.

    Two layouts are accepted (``README.md``, "Your own scans"):

    - points: a header naming one column per quantity, in the units its name
      says: ``x``/``x_v`` and ``y``/``y_v`` in volts or ``x_um``/``y_um`` in
      micrometres (:data:`~algorithms.stage.VOLTS_PER_UM` volts each), and
      ``power``/``power_w`` in watts, ``power_mw`` in milliwatts or
      ``power_dbm`` in dBm; case-insensitive, extra columns ignored.
    - matrix: the top-left cell ``y\x``, ``y_v\x_v`` or ``y_um\x_um``, the
      first row the x values, the first column the y values, the readings
      between; a comment line ``# power_w``, ``# power_mw`` or ``# power_dbm``
      before the grid names the power unit.

    In both, blank lines and lines starting with ``#`` hold no data.

    Args:
        path: the scan file.

    Returns:
        The scan in volts and watts, named after the file stem (rows in file
        order; a matrix row by row), and its :class:`ScanLayout`.

    Raises:
        ScanFormatError: the file is missing, unreadable, empty; lacks a
            column or names one twice or in mixed units; has a bad cell
            (empty, non-numeric, NaN, inf, negative power, a dBm value above
            +30, a position outside 0-120 V after conversion), a matrix row of
            the wrong length, a duplicate point, or too few points to
            reconstruct a surface. The message names the file, line and value.
    """
    path = Path(path)
    try:
        points, layout = _read_rows(path)
    except OSError as error:
        raise ScanFormatError(f"{path}: cannot read the scan file: {error.strerror}") from None
    except UnicodeDecodeError as error:
        raise ScanFormatError(
            f"{path}: not UTF-8 text (byte {error.start}); expected a CSV file"
        ) from None
    except csv.Error as error:
        raise ScanFormatError(f"{path}: malformed CSV: {error}") from None
    x_arr = np.array(points.columns["x"], dtype=float)
    y_arr = np.array(points.columns["y"], dtype=float)
    _check_surface(path, x_arr, y_arr)
    power = np.array(points.columns["power"], dtype=float)
    return Scan(name=path.stem, x_v=x_arr, y_v=y_arr, power_w=power), layout


def read_scan(path: str | Path) -> Scan:
    """Read and validate one scan file (points or matrix, see :func:`read_scan_layout`).

    Returns:
        The scan in volts and watts, named after the file stem, rows in file order.

    Raises:
        ScanFormatError: as :func:`read_scan_layout`, naming the file, line and value.
    """
    return read_scan_layout(path)[0]


def list_scan_files(directory: str | Path) -> list[Path]:
    """The ``*.csv`` files of ``directory``, sorted by name.

    Raises:
        ScanFormatError: the folder does not exist, is not a folder, or holds no CSV.
    """
    folder = Path(directory)
    if not folder.exists():
        raise ScanFormatError(f"scan folder {folder} does not exist")
    if not folder.is_dir():
        raise ScanFormatError(f"scan folder {folder} is not a folder")
    files = sorted(p for p in folder.glob("*.csv") if p.is_file())
    if not files:
        raise ScanFormatError(f"scan folder {folder} holds no *.csv file; expected scan CSVs")
    return files
