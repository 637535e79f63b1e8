"""Scan CSV files: reading and validation, writing, and the bundled scans' folder.

A scan file is a CSV with the columns ``x``, ``y`` (drive voltages in V) and
``power`` (optical power in W, linear); the header is case-insensitive and
whitespace-tolerant, extra columns are ignored, and the scan's name is the
file stem. :func:`read_scan` refuses anything it cannot use with a
:class:`~tuner.errors.ScanFormatError` naming the file, the 1-based CSV line
and the value; it never drops a row silently (blank lines hold no data and are
skipped). The synthetic scans are drawn by :mod:`tuner.sim.synthetic`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from algorithms.files import atomic_write_text
from algorithms.stage import STAGE_MAX_V, STAGE_MIN_V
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
_UNITS = {"x": "V", "y": "V", "power": "W"}


def _header_columns(path: Path, line: int, header: list[str]) -> dict[str, int]:
    """Map each required column to its index in the header (at ``line``)."""
    names = [cell.strip().lower() for cell in header]
    for name in REQUIRED_COLUMNS:
        if names.count(name) > 1:
            raise ScanFormatError(
                f"{path}: line {line}: column {name!r} appears {names.count(name)} times; "
                "expected it once"
            )
    missing = [name for name in REQUIRED_COLUMNS if name not in names]
    if missing:
        raise ScanFormatError(
            f"{path}: line {line}: missing column {missing[0]!r}; found columns {header!r}, "
            f"expected {', '.join(REQUIRED_COLUMNS)} (case-insensitive)"
        )
    return {name: names.index(name) for name in REQUIRED_COLUMNS}


def _parse_cell(path: Path, line: int, column: str, row: list[str], index: int) -> float:
    """Parse one numeric cell and check it against the column's range."""
    where = f"{path}: line {line}: {column}"
    if index >= len(row) or not row[index].strip():
        raise ScanFormatError(f"{where} cell is empty; expected a number in {_UNITS[column]}")
    text = row[index].strip()
    try:
        value = float(text)
    except ValueError:
        raise ScanFormatError(
            f"{where} value {text!r} is not a number; expected a number in {_UNITS[column]}"
        ) from None
    if not math.isfinite(value):
        raise ScanFormatError(f"{where} value {text!r} is not finite; expected a finite number")
    if column == "power" and value < 0.0:
        raise ScanFormatError(f"{where} {text!r} W is negative; expected power >= 0 W")
    if column != "power" and not STAGE_MIN_V <= value <= STAGE_MAX_V:
        raise ScanFormatError(
            f"{where} {text!r} V lies outside {STAGE_MIN_V:g}-{STAGE_MAX_V:g} V"
        )
    return value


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


def _read_rows(path: Path) -> tuple[list[float], list[float], list[float]]:
    columns = {name: [] for name in REQUIRED_COLUMNS}
    seen: dict[tuple[float, float], int] = {}
    with path.open(newline="", encoding="utf-8-sig") as handle:
        reader = csv.reader(handle)
        header = next((row for row in reader if any(c.strip() for c in row)), None)
        if header is None:
            raise ScanFormatError(
                f"{path}: the file is empty; expected a header 'x,y,power' and data rows"
            )
        index = _header_columns(path, reader.line_num, header)
        for row in reader:
            if not any(cell.strip() for cell in row):
                continue
            line = reader.line_num
            values = {c: _parse_cell(path, line, c, row, index[c]) for c in REQUIRED_COLUMNS}
            point = (values["x"], values["y"])
            if point in seen:
                raise ScanFormatError(
                    f"{path}: line {line}: point (x={point[0]!r} V, y={point[1]!r} V) "
                    f"duplicates line {seen[point]}; expected each point once"
                )
            seen[point] = line
            for name, value in values.items():
                columns[name].append(value)
    return columns["x"], columns["y"], columns["power"]


def read_scan(path: str | Path) -> Scan:
    """Read and validate one scan CSV.

    Args:
        path: CSV with columns ``x`` (V), ``y`` (V), ``power`` (W).

    Returns:
        The scan, named after the file stem, rows in file order.

    Raises:
        ScanFormatError: the file is missing, unreadable, empty, lacks a
            column, has a bad cell (empty, non-numeric, NaN, inf, negative
            power, voltage outside 0-120 V), a duplicate point, or too few
            points to reconstruct a surface.
    """
    path = Path(path)
    try:
        x_v, y_v, power_w = _read_rows(path)
    except OSError as error:
        raise ScanFormatError(f"{path}: cannot read the scan file: {error.strerror}") from None
    except UnicodeDecodeError as error:
        raise ScanFormatError(
            f"{path}: not UTF-8 text (byte {error.start}); expected a CSV file"
        ) from None
    except csv.Error as error:
        raise ScanFormatError(f"{path}: malformed CSV: {error}") from None
    x_arr, y_arr = np.array(x_v, dtype=float), np.array(y_v, dtype=float)
    _check_surface(path, x_arr, y_arr)
    return Scan(name=path.stem, x_v=x_arr, y_v=y_arr, power_w=np.array(power_w, dtype=float))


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
