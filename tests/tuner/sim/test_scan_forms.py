"""Tests of scans as instruments write them.

Units from column names, the matrix layout, ``scans convert`` and ``scans show``.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tuner.cli.main import main
from tuner.errors import ScanFormatError
from tuner.sim.scans import Scan, bundled_scans_dir, read_scan, read_scan_layout

UM = 8.0  # V per um


def dbm(power_w: float) -> float:
    return 10.0 * math.log10(power_w / 1e-3)


def points_text(scan: Scan, x: str = "x_um", y: str = "y_um", power: str = "power_dbm") -> str:
    """``scan`` as points with the named columns, converted to their units."""
    to_axis = (lambda v: v / UM) if x.endswith("_um") else (lambda v: v)
    to_power = {"power_dbm": dbm, "power_mw": lambda p: p * 1e3}.get(power, lambda p: p)
    rows = [f"{to_axis(a)!r},{to_axis(b)!r},{to_power(p)!r}"
            for a, b, p in zip(scan.x_v.tolist(), scan.y_v.tolist(), scan.power_w.tolist())]
    return f"{x},{y},{power}\n" + "\n".join(rows) + "\n"


def matrix_text(scan: Scan) -> str:
    """``scan`` as a dBm matrix in um: x along the first row, y down the first column."""
    xs_v, ys_v = np.unique(scan.x_v), np.unique(scan.y_v)
    power = {(a, b): p for a, b, p in zip(scan.x_v, scan.y_v, scan.power_w)}
    lines = ["# exported by a probe station", "# power_dbm",
             "y_um\\x_um," + ",".join(repr(v / UM) for v in xs_v.tolist())]
    for y_v in ys_v.tolist():
        lines.append(repr(y_v / UM) + "," + ",".join(repr(dbm(power[(x_v, y_v)]))
                                                   for x_v in xs_v.tolist()))
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def bundled() -> Scan:
    return read_scan(bundled_scans_dir() / "scan_01.csv")


def write(folder: Path, text: str, name: str = "scan_01.csv") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(text, encoding="utf-8")
    return folder / name


@pytest.mark.parametrize("form", ["um_dbm_points", "dbm_matrix", "mw_points", "v_w_points"])
def test_every_form_reads_as_the_canonical_scan(bundled: Scan, form: str, tmp_path: Path) -> None:
    text = {"um_dbm_points": lambda: points_text(bundled),
            "dbm_matrix": lambda: matrix_text(bundled),
            "mw_points": lambda: points_text(bundled, "x_v", "y_v", "power_mw"),
            "v_w_points": lambda: points_text(bundled, "X_V", "Y_V", "Power_W")}[form]()
    scan, layout = read_scan_layout(write(tmp_path, text))
    order = np.lexsort((bundled.x_v, bundled.y_v))  # a matrix reads row by row: y outer
    mine = np.lexsort((scan.x_v, scan.y_v))
    np.testing.assert_array_equal(scan.x_v[mine], bundled.x_v[order])
    np.testing.assert_array_equal(scan.y_v[mine], bundled.y_v[order])
    np.testing.assert_allclose(scan.power_w[mine], bundled.power_w[order], rtol=1e-12, atol=0)
    assert layout.layout == ("matrix" if form == "dbm_matrix" else "points")
    assert layout.units["power"] == {"um_dbm_points": "dBm", "dbm_matrix": "dBm",
                                     "mw_points": "mW", "v_w_points": "W"}[form]


def scenarios_csv(folder: Path, capsys: pytest.CaptureFixture) -> pd.DataFrame:
    assert main(["scenarios", "--scans", str(folder), "--format", "csv"]) == 0
    return pd.read_csv(io.StringIO(capsys.readouterr().out))


def test_the_same_scan_in_three_forms_gives_identical_scenarios(
    bundled: Scan, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture,
) -> None:
    monkeypatch.setenv("ALIGNTUNE_CACHE_DIR", str(tmp_path / "cache"))
    canonical = tmp_path / "canonical"
    write(canonical, (bundled_scans_dir() / "scan_01.csv").read_text())
    write(tmp_path / "points", points_text(bundled))
    write(tmp_path / "matrix", matrix_text(bundled))
    reference = scenarios_csv(canonical, capsys)
    assert len(reference) == 9
    for form in ("points", "matrix"):
        table = scenarios_csv(tmp_path / form, capsys)
        assert table["scenario_id"].tolist() == reference["scenario_id"].tolist()
        np.testing.assert_allclose(table["max_power_w"], reference["max_power_w"], rtol=1e-9)
        assert table[["peak_x", "peak_y"]].equals(reference[["peak_x", "peak_y"]])


GOOD_ROWS = [f"{i * 1.25},{j * 1.25},{-40 - i - j}" for j in range(5) for i in range(5)]


@pytest.mark.parametrize(
    ("lines", "fragments"),
    [
        (["x_um,y_v,power", *GOOD_ROWS], ("line 1", "'x_um' and 'y_v' mix units")),
        (["x,x_um,y,power", *[r + ",1" for r in GOOD_ROWS]],
         ("line 1", "'x' and 'x_um' both give x")),
        (["x,y,power_nw", *GOOD_ROWS], ("line 1", "'power_nw' has an unknown unit",
                                        "power_dbm")),
        (["x_um,y_um,power_dbm", *GOOD_ROWS[:3], "16,2.5,-40", *GOOD_ROWS[3:]],
         ("line 5", "x_um '16' um = 128 V lies outside 0-120 V")),
        (["x_um,y_um,power_dbm", *GOOD_ROWS[:3], "2,2,31", *GOOD_ROWS[3:]],
         ("line 5", "power_dbm '31' dBm is above +30 dBm")),
        (["x_um,y_um,power_mw", *GOOD_ROWS], ("line 2", "power_mw '-40' mW is negative")),
        (["x_um,y_um,power_dbm", *GOOD_ROWS[:1], "1,2,nan"], ("line 3", "'nan' is not finite")),
    ],
)
def test_bad_point_files_are_refused_with_line_and_value(
    lines: list[str], fragments: tuple[str, ...], tmp_path: Path
) -> None:
    path = write(tmp_path, "\n".join(lines) + "\n", "bad.csv")
    with pytest.raises(ScanFormatError) as info:
        read_scan(path)
    message = str(info.value)
    assert "bad.csv" in message and "\n" not in message
    for fragment in fragments:
        assert fragment in message, message


MATRIX_HEAD = ["# power_dbm", "y_um\\x_um,0,1,2,3,4"]
MATRIX_ROWS = [f"{j},-40,-41,-42,-43,-44" for j in range(5)]


@pytest.mark.parametrize(
    ("lines", "fragments"),
    [
        ([*MATRIX_HEAD, *MATRIX_ROWS[:2], "2,-40,-41,-42", *MATRIX_ROWS[3:]],
         ("line 5", "3 readings after the y value; expected 5", "rectangular")),
        (MATRIX_HEAD[1:] + MATRIX_ROWS, ("comment line naming its power unit", "found none")),
        (["# power_dbm", "# power_w", *MATRIX_HEAD[1:], *MATRIX_ROWS],
         ("comment line naming its power unit", "power_dbm", "power_w")),
        (["# power_dbm", "a\\b,0,1,2,3,4", *MATRIX_ROWS], ("line 2", "top-left cell 'a\\\\b'")),
        (["# power_dbm", "y_um\\x_v,0,1,2,3,4", *MATRIX_ROWS], ("line 2", "mix units")),
        ([*MATRIX_HEAD, *MATRIX_ROWS[:4], "16,-40,-41,-42,-43,-44"],
         ("line 7", "y_um '16' um = 128 V lies outside 0-120 V")),
        (["# power_dbm", "y_um\\x_um,0,1,2,3,15.5", *MATRIX_ROWS],
         ("line 2", "x_um '15.5' um = 124 V lies outside")),
        ([*MATRIX_HEAD, "0,-40,-41,-42,-43,30.5", *MATRIX_ROWS[1:]],
         ("line 3", "'30.5' dBm is above +30 dBm")),
        ([*MATRIX_HEAD, *MATRIX_ROWS, "4,-40,-41,-42,-43,-44"],
         ("line 8", "duplicates line 7")),
    ],
)
def test_bad_matrix_files_are_refused_with_line_and_value(
    lines: list[str], fragments: tuple[str, ...], tmp_path: Path
) -> None:
    path = write(tmp_path, "\n".join(lines) + "\n", "grid.csv")
    with pytest.raises(ScanFormatError) as info:
        read_scan(path)
    message = str(info.value)
    assert "grid.csv" in message
    for fragment in fragments:
        assert fragment in message, message


def test_a_small_matrix_reads_row_by_row(tmp_path: Path) -> None:
    path = write(tmp_path, "\n".join([*MATRIX_HEAD, *MATRIX_ROWS]) + ",\n", "grid.csv")
    scan, layout = read_scan_layout(path)
    assert scan.x_v[:6].tolist() == [0.0, 8.0, 16.0, 24.0, 32.0, 0.0]
    assert scan.y_v[:6].tolist() == [0.0] * 5 + [8.0]
    assert scan.power_w[1] == pytest.approx(1e-3 * 10 ** (-41 / 10), rel=1e-12)
    assert layout.columns == {"x": "x_um", "y": "y_um", "power": "power_dbm"}


def test_cli_convert_writes_the_canonical_csv(
    bundled: Scan, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    source = write(tmp_path / "in", matrix_text(bundled))
    out = tmp_path / "out" / "scan_01.csv"
    out.parent.mkdir()
    assert main(["scans", "convert", str(source), "--out", str(out)]) == 0
    assert "read as matrix x_um (um), y_um (um), power_dbm (dBm)" in capsys.readouterr().out
    assert out.read_text().startswith("x,y,power\n")
    converted = read_scan(out)
    assert converted.x_v.tolist() == bundled.x_v.tolist()  # both row-major, y outer
    np.testing.assert_allclose(converted.power_w, bundled.power_w, rtol=1e-12, atol=0)
    assert main(["scans", "convert", str(source), "--out", str(source)]) == 2
    assert "is the input file" in capsys.readouterr().err


def test_cli_show_prints_what_was_read(
    bundled: Scan, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    path = write(tmp_path, points_text(bundled))
    assert main(["scans", "show", str(path)]) == 0
    out = capsys.readouterr().out
    peak = int(np.argmax(bundled.power_w))
    for fragment in ("layout: points: x_um (um), y_um (um), power_dbm (dBm)",
                     "31 x 31 rectangular grid, step 4 V (0.5 um)",
                     "x: 0 - 120 V (0 - 15 um)",
                     f"peak: {bundled.power_w[peak]:.4g} W ({dbm(bundled.power_w[peak]):.2f} dBm)"
                     f" at x {bundled.x_v[peak]:g} V", "floor: ", "5th percentile"):
        assert fragment in out, out
    bad = write(tmp_path, "x_um,y_um,power_dbm\n1,1,40\n", "hot.csv")
    assert main(["scans", "show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "hot.csv: line 2" in err and "'40' dBm" in err
