"""Tests of tuner.sim.scans (reading, validation, writing) and tuner.sim.synthetic.

The synthetic module is the generator of the bundled scans.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from tuner.errors import ScanFormatError
from tuner.sim.scans import (
    MIN_SCAN_POINTS,
    Scan,
    bundled_scans_dir,
    list_scan_files,
    read_scan,
    write_scan,
)
from tuner.sim.synthetic import (
    BUNDLED_SPECS,
    ScanSpec,
    SecondaryLobe,
    clean_power_w,
    generate_scan,
    write_bundled_scans,
)


def grid_rows(n: int = 5, step_v: float = 10.0) -> list[str]:
    """Data rows of an n x n raster with a simple positive power."""
    return [
        f"{i * step_v},{j * step_v},{1e-6 * (1 + i + j)}"
        for j in range(n)
        for i in range(n)
    ]


def write_csv(folder: Path, lines: list[str], name: str = "bad.csv") -> Path:
    path = folder / name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def expect_error(path: Path, *fragments: str) -> str:
    with pytest.raises(ScanFormatError) as info:
        read_scan(path)
    message = str(info.value)
    assert path.name in message
    for fragment in fragments:
        assert fragment in message, message
    return message


# ----- reading -------------------------------------------------------------


def test_read_good_scan_keeps_rows_in_order(tmp_path: Path) -> None:
    path = write_csv(tmp_path, ["x,y,power", *grid_rows()], name="die_7.csv")
    scan = read_scan(path)
    assert scan.name == "die_7"
    assert scan.x_v.shape == scan.y_v.shape == scan.power_w.shape == (25,)
    assert scan.x_v[:3].tolist() == [0.0, 10.0, 20.0]
    assert scan.y_v[5] == 10.0
    assert scan.power_w[1] == pytest.approx(2e-6)


def test_header_is_case_insensitive_and_extra_columns_are_ignored(tmp_path: Path) -> None:
    rows = [f"{r},note{k},7" for k, r in enumerate(grid_rows())]
    reordered = [",".join(r.split(",")[i] for i in (2, 0, 1, 3, 4)) for r in rows]
    path = write_csv(tmp_path, [" Power , X,y ,comment,Extra", *reordered])
    scan = read_scan(path)
    assert scan.x_v[:2].tolist() == [0.0, 10.0]
    assert scan.power_w[2] == pytest.approx(3e-6)


def test_utf8_bom_and_blank_lines_are_accepted(tmp_path: Path) -> None:
    path = tmp_path / "bom.csv"
    text = "x,y,power\n" + "\n".join(grid_rows()[:10]) + "\n\n" + "\n".join(grid_rows()[10:])
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert read_scan(path).x_v.size == 25


def test_missing_column_is_named_with_the_columns_found(tmp_path: Path) -> None:
    path = write_csv(tmp_path, ["x,Y,pwr", *grid_rows()])
    expect_error(path, "line 1", "missing column 'power'", "'pwr'", "'Y'")


def test_duplicate_header_column(tmp_path: Path) -> None:
    path = write_csv(tmp_path, ["x,y,power,X", *[r + ",1" for r in grid_rows()]])
    expect_error(path, "line 1", "'x' appears 2 times")


@pytest.mark.parametrize(
    ("row", "fragments"),
    [
        ("10,abc,1e-6", ("line 4", "y value 'abc' is not a number")),
        ("10,,1e-6", ("line 4", "y cell is empty")),
        ("10,20", ("line 4", "power cell is empty")),
        ("10,20,nan", ("line 4", "'nan' is not finite")),
        ("10,20,inf", ("line 4", "'inf' is not finite")),
        ("10,20,-1e-7", ("line 4", "'-1e-7' W is negative")),
        ("130,20,1e-6", ("line 4", "x '130' V lies outside 0-120 V")),
        ("10,-0.5,1e-6", ("line 4", "y '-0.5' V lies outside 0-120 V")),
    ],
)
def test_bad_cell_names_line_and_value(
    tmp_path: Path, row: str, fragments: tuple[str, ...]
) -> None:
    rows = grid_rows()
    path = write_csv(tmp_path, ["x,y,power", *rows[:2], row, *rows[2:]])
    expect_error(path, *fragments)


def test_line_numbers_count_blank_lines(tmp_path: Path) -> None:
    rows = grid_rows()
    path = write_csv(tmp_path, ["x,y,power", "", rows[0], "", "5,5,oops", *rows[1:]])
    expect_error(path, "line 5", "'oops'")


def test_duplicate_point_names_both_lines(tmp_path: Path) -> None:
    rows = grid_rows()
    path = write_csv(tmp_path, ["x,y,power", *rows, "10.0,0,3e-6"])
    expect_error(path, "line 27", "duplicates line 3", "x=10.0 V", "y=0.0 V")


def test_too_few_points(tmp_path: Path) -> None:
    path = write_csv(tmp_path, ["x,y,power", *grid_rows(n=3)])
    expect_error(path, "9 distinct points", f"at least {MIN_SCAN_POINTS}")


def test_collinear_points(tmp_path: Path) -> None:
    rows = [f"{i * 5.0},{i * 2.5},1e-6" for i in range(20)]
    path = write_csv(tmp_path, ["x,y,power", *rows])
    expect_error(path, "all 20 points lie on one line")


@pytest.mark.parametrize("text", ["", "\n\n", " , \n"])
def test_empty_file(tmp_path: Path, text: str) -> None:
    path = tmp_path / "empty.csv"
    path.write_text(text)
    expect_error(path, "empty")


def test_header_only_file_has_too_few_points(tmp_path: Path) -> None:
    path = write_csv(tmp_path, ["x,y,power"])
    expect_error(path, "0 distinct points")


def test_missing_file_and_non_utf8(tmp_path: Path) -> None:
    expect_error(tmp_path / "nope.csv", "cannot read")
    path = tmp_path / "latin.csv"
    path.write_bytes(b"x,y,power\n1,2,\xff\n")
    expect_error(path, "not UTF-8")


# ----- folders -------------------------------------------------------------


def test_list_and_read_folder(tmp_path: Path) -> None:
    for name in ("b.csv", "a.csv"):
        write_csv(tmp_path, ["x,y,power", *grid_rows()], name=name)
    (tmp_path / "notes.txt").write_text("not a scan")
    assert [p.name for p in list_scan_files(tmp_path)] == ["a.csv", "b.csv"]
    assert [read_scan(p).name for p in list_scan_files(tmp_path)] == ["a", "b"]


def test_list_scan_files_rejects_bad_folders(tmp_path: Path) -> None:
    with pytest.raises(ScanFormatError, match="does not exist"):
        list_scan_files(tmp_path / "missing")
    file_path = write_csv(tmp_path, ["x,y,power"], name="one.csv")
    with pytest.raises(ScanFormatError, match="is not a folder"):
        list_scan_files(file_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ScanFormatError, match=r"empty holds no \*\.csv"):
        list_scan_files(empty)


# ----- writing -------------------------------------------------------------


def test_write_read_round_trip_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    x_v = rng.uniform(0.0, 120.0, 40)
    y_v = rng.uniform(0.0, 120.0, 40)
    power_w = rng.uniform(0.0, 1e-4, 40) * np.pi
    write_scan(Scan("rt", x_v, y_v, power_w), tmp_path / "rt.csv")
    back = read_scan(tmp_path / "rt.csv")
    assert back.name == "rt"
    np.testing.assert_array_equal(back.x_v, x_v)
    np.testing.assert_array_equal(back.y_v, y_v)
    np.testing.assert_array_equal(back.power_w, power_w)
    assert (tmp_path / "rt.csv").read_text().splitlines()[0] == "x,y,power"
    assert [p.name for p in tmp_path.iterdir()] == ["rt.csv"]  # no temp file left


def test_write_scan_rejects_ragged_arrays(tmp_path: Path) -> None:
    scan = Scan("bad", np.zeros(3), np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="3 x, 2 y and 3 power"):
        write_scan(scan, tmp_path / "bad.csv")
    assert not list(tmp_path.iterdir())


# ----- generator -----------------------------------------------------------


def test_generator_is_deterministic_per_seed() -> None:
    spec = BUNDLED_SPECS[6]
    first, again = generate_scan(spec, seed=5), generate_scan(spec, seed=5)
    other = generate_scan(spec, seed=6)
    np.testing.assert_array_equal(first.power_w, again.power_w)
    assert not np.array_equal(first.power_w, other.power_w)


@pytest.mark.parametrize("spec", BUNDLED_SPECS, ids=lambda s: s.name)
def test_generated_scan_shape_and_power(spec: ScanSpec) -> None:
    scan = generate_scan(spec, seed=11)
    assert scan.name == spec.name
    assert scan.power_w.size == 961
    axis_v = 4.0 * np.arange(31)
    np.testing.assert_array_equal(np.unique(scan.x_v), axis_v)
    np.testing.assert_array_equal(np.unique(scan.y_v), axis_v)
    assert len(set(zip(scan.x_v.tolist(), scan.y_v.tolist()))) == 961
    assert np.all(scan.power_w >= 0.0)
    assert 1e-5 <= scan.power_w.max() <= 1e-4


def test_clean_power_peaks_at_the_spec_peak() -> None:
    spec = ScanSpec(name="p", peak_x_v=37.0, peak_y_v=81.0, ellipticity=1.6,
                    rotation_deg=30.0, io_offset_v=(4.0, -2.0), peak_power_w=5e-5)
    axis_v = np.arange(0.0, 120.5, 0.5)
    y_v, x_v = np.meshgrid(axis_v, axis_v, indexing="ij")
    power_w = clean_power_w(spec, x_v, y_v)
    index = np.unravel_index(power_w.argmax(), power_w.shape)
    assert (x_v[index], y_v[index]) == (37.0, 81.0)
    assert power_w.max() == pytest.approx(5e-5)


def test_field_radius_and_rotation_shape_the_peak() -> None:
    spec = ScanSpec(name="e", mfd_um=12.0, ellipticity=2.0, rotation_deg=90.0)
    assert spec.field_radius_v == pytest.approx(48.0)
    along_y = clean_power_w(spec, np.array([60.0]), np.array([80.0]))
    along_x = clean_power_w(spec, np.array([80.0]), np.array([60.0]))
    assert along_y[0] > along_x[0]  # the long axis points along y at 90 degrees


def test_secondary_lobe_adds_a_local_maximum() -> None:
    lobe = SecondaryLobe(amplitude_rel=0.5, dx_v=-45.0, dy_v=0.0, radius_v=12.0)
    spec = ScanSpec(name="l", secondary_lobe=lobe, mfd_um=10.0)
    x_v = np.arange(0.0, 121.0)
    power_w = clean_power_w(spec, x_v, np.full_like(x_v, 60.0))
    interior = (power_w[1:-1] > power_w[:-2]) & (power_w[1:-1] > power_w[2:])
    assert x_v[1:-1][interior].tolist() == [15.0, 60.0]


def test_spec_rejects_unphysical_knobs() -> None:
    with pytest.raises(ValidationError):
        ScanSpec(name="bad", ripple_depth=1.5)
    with pytest.raises(ValidationError):
        ScanSpec(name="bad", wavelength_nm=1550)
    with pytest.raises(ValueError, match="step_v=7.0"):
        generate_scan(ScanSpec(name="s"), seed=0, step_v=7.0)


# ----- bundled scans -------------------------------------------------------


def test_bundled_specs_are_named_in_order() -> None:
    assert [s.name for s in BUNDLED_SPECS] == [f"scan_{i:02d}" for i in range(1, 9)]


def test_bundled_files_exist_parse_and_match_the_generator(tmp_path: Path) -> None:
    shipped = list_scan_files(bundled_scans_dir())
    assert [p.name for p in shipped] == [f"scan_{i:02d}.csv" for i in range(1, 9)]
    scans = [read_scan(p) for p in shipped]
    assert all(s.power_w.size == 961 for s in scans)
    fresh = write_bundled_scans(tmp_path)
    assert [p.name for p in fresh] == [p.name for p in shipped]
    for new, old in zip(fresh, shipped):
        stale = f"{old.name} is stale: run python -m tuner.sim.synthetic"
        assert new.read_bytes() == old.read_bytes(), stale


def test_ripple_modulates_power_by_its_depth() -> None:
    base = ScanSpec(name="r", mfd_um=15.0)
    rippled = base.model_copy(update={"ripple_depth": 0.2, "ripple_period_v": 10.0})
    x_v = np.arange(40.0, 80.0, 0.25)
    y_v = np.full_like(x_v, 60.0)
    ratio = clean_power_w(rippled, x_v, y_v) / clean_power_w(base, x_v, y_v)
    assert ratio.max() == pytest.approx(1.0)
    assert ratio.min() == pytest.approx(0.8)
    assert ratio[np.searchsorted(x_v, 65.0)] == pytest.approx(0.8)  # half a period away


def test_io_offset_is_bounded() -> None:
    with pytest.raises(ValidationError, match="io_offset_v"):
        ScanSpec(name="far", io_offset_v=(0.0, 45.0))
