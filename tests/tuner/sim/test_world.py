"""Tests of tuner.sim.world: reproducibility, each family's claimed property, files, split.

The properties are measured on the written rasters (31 x 31 at 4 V, noisy), with
estimators derived here, not with the generator's formulas: a peak's width from
the area above half maximum of a cubic spline of log power (exact for a
Gaussian, whose log is quadratic), maxima with a disk maximum filter, widths
and axes from a quadratic fit of log power, fringes from a least-squares cosine.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from scipy.interpolate import RectBivariateSpline

from tuner.sim.scans import Scan, bundled_scans_dir, read_scan
from tuner.sim.synthetic import BUNDLED_SEED, BUNDLED_SPECS
from tuner.sim.world import (
    FAMILIES,
    MANIFEST_NAME,
    WorldError,
    WorldSpec,
    generate_world,
    generate_world_scan,
    world_power_w,
)
from tuner.sim.world_files import (
    manifest_frame,
    read_manifest,
    split_by_family,
    write_tuning_suite,
    write_world,
)

AXIS_V = np.arange(0.0, 121.0, 4.0)
#: Scans drawn per family for the property tests.
PER_FAMILY = 12


def family_world(
    family: str, seed: int = 11, n: int = PER_FAMILY
) -> list[tuple[Scan, WorldSpec]]:
    return [(scan, WorldSpec.model_validate(row["params"]))
            for scan, row in generate_world(n, seed, [family])]


def grid_w(scan: Scan) -> np.ndarray:
    """Power as ``grid[iy, ix]`` on the 0-120 V axes (checks the raster's layout)."""
    order = np.lexsort((scan.x_v, scan.y_v))
    x_v, y_v = scan.x_v[order].reshape(31, 31), scan.y_v[order].reshape(31, 31)
    assert np.array_equal(x_v[0], AXIS_V) and np.array_equal(y_v[:, 0], AXIS_V)
    return scan.power_w[order].reshape(31, 31)


def log_spline(scan: Scan) -> RectBivariateSpline:
    return RectBivariateSpline(AXIS_V, AXIS_V, np.log(np.maximum(grid_w(scan), 1e-15)))


def fine_log_power(scan: Scan, step_v: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    axis_v = np.arange(0.0, 120.0 + step_v / 2, step_v)
    return axis_v, log_spline(scan)(axis_v, axis_v)  # [iy, ix]


def fwhm_v(scan: Scan) -> float:
    """Area-equivalent FWHM ``2 sqrt(A / pi)`` of the region above half max holding the max."""
    axis_v, log_p = fine_log_power(scan)
    labels, _ = ndimage.label(log_p >= log_p.max() - math.log(2.0))
    iy, ix = np.unravel_index(np.argmax(log_p), log_p.shape)
    area_v2 = np.count_nonzero(labels == labels[iy, ix]) * (axis_v[1] - axis_v[0]) ** 2
    return 2.0 * math.sqrt(area_v2 / math.pi)


def local_maxima(
    scan: Scan, threshold_rel: float, radius_v: float
) -> list[tuple[float, float, float]]:
    """``(x_v, y_v, power_w)`` of raster points topping a disk of ``radius_v`` and the threshold."""
    grid = grid_w(scan)
    r = int(radius_v // 4)
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    footprint = xx**2 + yy**2 <= r**2
    top = ndimage.maximum_filter(grid, footprint=footprint, mode="constant", cval=-np.inf)
    peaks = np.argwhere((grid == top) & (grid >= threshold_rel * grid.max()))
    found = [(AXIS_V[ix], AXIS_V[iy], float(grid[iy, ix])) for iy, ix in peaks]
    return sorted(found, key=lambda p: -p[2])


def log_fit_points(scan: Scan, level_rel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    grid = grid_w(scan)
    iy, ix = np.nonzero(grid >= level_rel * grid.max())
    return AXIS_V[ix], AXIS_V[iy], np.log(grid[iy, ix])


def quadratic_design(x_v: np.ndarray, y_v: np.ndarray) -> np.ndarray:
    return np.column_stack([np.ones_like(x_v), x_v, y_v, x_v**2, x_v * y_v, y_v**2])


# ---- reproducibility and files


@pytest.mark.parametrize("family", list(FAMILIES))
def test_each_family_is_byte_reproducible_per_seed(family: str, tmp_path: Path) -> None:
    for folder in ("a", "b"):
        write_world(tmp_path / folder, 3, seed=7, families=[family])
    write_world(tmp_path / "c", 3, seed=8, families=[family])
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert len(names) == 4 and MANIFEST_NAME in names
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    csv_a = sorted((tmp_path / "a").glob("*.csv"))
    csv_c = sorted((tmp_path / "c").glob("*.csv"))
    assert all(a.read_bytes() != c.read_bytes() for a, c in zip(csv_a, csv_c))


def test_a_spec_without_mode_term_gives_the_bundled_generators_bytes(tmp_path: Path) -> None:
    """The world's noise and rounding are tuner.scans.generate_scan's: scan_01 comes out."""
    spec = WorldSpec.model_validate(BUNDLED_SPECS[0].model_dump())
    scan = generate_world_scan(spec, seed=BUNDLED_SEED)
    from tuner.sim.scans import write_scan

    write_scan(scan, tmp_path / "scan_01.csv")
    bundled = (bundled_scans_dir() / "scan_01.csv").read_bytes()
    assert (tmp_path / "scan_01.csv").read_bytes() == bundled


def test_a_world_is_the_prefix_of_a_larger_one() -> None:
    small, large = generate_world(5, 3), generate_world(11, 3)
    for (scan_s, row_s), (scan_l, row_l) in zip(small, large):
        assert row_s == row_l and np.array_equal(scan_s.power_w, scan_l.power_w)
    assert [row["family"] for _, row in large] == [*FAMILIES, *list(FAMILIES)[:2]]


def test_written_files_read_back_and_match_the_manifest(tmp_path: Path) -> None:
    manifest = write_world(tmp_path, 12, seed=4)
    rows = read_manifest(manifest)
    assert sorted(p.name for p in tmp_path.glob("*.csv")) == sorted(r["file"] for r in rows)
    for row in rows:
        scan = read_scan(tmp_path / row["file"])
        assert scan.name == row["dataset"] and row["dataset"].startswith(row["family"] + "_s4_")
        assert scan.power_w.size == 961 and np.all(scan.power_w >= 0) and scan.power_w.max() < 1e-3
        spec = WorldSpec.model_validate(row["params"])  # the manifest rebuilds the scan
        assert spec.family == row["family"]
        again = generate_world_scan(spec, row["noise_seed"])
        assert np.array_equal(again.power_w, scan.power_w)
    frame = manifest_frame(tmp_path)
    assert list(frame["dataset"]) == [r["dataset"] for r in rows]
    assert {"family", "params.mfd_um", "params.meter_noise_rel"} <= set(frame.columns)


def test_write_world_refuses_a_folder_of_other_scans(tmp_path: Path) -> None:
    (tmp_path / "mine.csv").write_text("x,y,power\n")
    with pytest.raises(WorldError, match="mine.csv"):
        write_world(tmp_path, 2, seed=0)
    write_world(tmp_path / "w", 2, seed=0)
    write_world(tmp_path / "w", 2, seed=0)  # rewriting its own files is fine


@pytest.mark.parametrize("bad", [dict(n=0, seed=1), dict(n=2, seed=-1),
                                 dict(n=2, seed=1, families=["nope"]),
                                 dict(n=2, seed=1, families=[])])
def test_bad_requests_name_the_value(bad: dict) -> None:
    with pytest.raises(WorldError):
        generate_world(**bad)


def test_tuning_suite_holds_the_bundled_eight_and_the_world(tmp_path: Path) -> None:
    rows = read_manifest(write_tuning_suite(tmp_path, n=9, seed=5))
    assert len(list(tmp_path.glob("*.csv"))) == 17
    assert [r["family"] for r in rows[:8]] == ["bundled"] * 8
    for spec in BUNDLED_SPECS:
        name = f"{spec.name}.csv"
        assert (tmp_path / name).read_bytes() == (bundled_scans_dir() / name).read_bytes()


# ---- each family's claim


@pytest.mark.parametrize("family, low_v, high_v", [("grating", 26.6, 50.0), ("edge", 8.33, 16.65)])
def test_peak_width_matches_the_mode_field_diameter(
    family: str, low_v: float, high_v: float
) -> None:
    """FWHM = sqrt(ln 2)/2 x MFD (8 V/um): 8-15 um -> 26.6-50 V, 2.5-5 um -> 8.3-16.7 V."""
    for scan, spec in family_world(family):
        width_v = fwhm_v(scan)
        expected_v = math.sqrt(math.log(2.0)) / 2.0 * spec.mfd_um * 8.0
        assert width_v == pytest.approx(expected_v, rel=0.12), scan.name
        assert 0.9 * low_v <= width_v <= 1.1 * high_v, scan.name


def test_grating_scans_have_one_maximum() -> None:
    for scan, _ in family_world("grating"):
        assert len(local_maxima(scan, 0.3, 12.0)) == 1, scan.name


def test_elliptic_widths_follow_ellipticity_and_rotation() -> None:
    """log P ~ -4 (u^2 / (w^2 e) + v^2 e / w^2): Hessian eigenvalues in ratio e^2.

    The major axis (smallest curvature) lies along the rotation angle.
    """
    for scan, spec in family_world("elliptic"):
        x_v, y_v, log_p = log_fit_points(scan, 0.3)
        c = np.linalg.lstsq(quadratic_design(x_v, y_v), log_p, rcond=None)[0]
        hessian = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
        values, vectors = np.linalg.eigh(-hessian)  # ascending curvature: major axis first
        ratio = math.sqrt(values[1] / values[0])
        assert ratio == pytest.approx(spec.ellipticity, rel=0.12), scan.name
        assert 1.3 * 0.88 <= ratio <= 2.0 * 1.12
        major_deg = math.degrees(math.atan2(vectors[1, 0], vectors[0, 0]))
        off_deg = (major_deg - spec.rotation_deg + 90.0) % 180.0 - 90.0
        assert abs(off_deg) < 8.0, scan.name


def test_two_lobe_scans_have_two_maxima_at_the_peak_and_the_lobe() -> None:
    for scan, spec in family_world("two_lobe"):
        maxima = local_maxima(scan, 0.3, 12.0)
        assert len(maxima) >= 2, scan.name
        lobe = spec.secondary_lobe
        sites = [(spec.peak_x_v, spec.peak_y_v),
                 (spec.peak_x_v + lobe.dx_v, spec.peak_y_v + lobe.dy_v)]
        for site in sites:
            assert min(math.dist(site, m[:2]) for m in maxima[:2]) < 8.0, scan.name
        assert math.dist(maxima[0][:2], maxima[1][:2]) >= 1.6 * spec.loopback_radius_v * 0.8


@pytest.mark.parametrize("peak_v", [(60.0, 60.0), (31.0, 89.0), (88.0, 32.0)])
def test_a_wide_two_lobe_mode_near_the_centre_still_gets_a_lobe_inside(peak_v) -> None:
    """MFD 15 um (42 V radius): a 2.2-radii lobe (93 V) fits no direction from the centre."""
    from tuner.sim.world import VOLTS_PER_UM, _two_lobe

    knobs = {"mfd_um": 15.0, "peak_x_v": peak_v[0], "peak_y_v": peak_v[1]}
    radius_v = 0.5 * 15.0 * VOLTS_PER_UM / math.sqrt(2.0)
    for seed in range(20):
        trial = dict(knobs)
        _two_lobe(np.random.default_rng(seed), trial)
        lobe = trial["secondary_lobe"]
        x_v, y_v = peak_v[0] + lobe.dx_v, peak_v[1] + lobe.dy_v
        assert 6.0 <= x_v <= 114.0 and 6.0 <= y_v <= 114.0, seed
        assert 1.6 * radius_v <= math.hypot(lobe.dx_v, lobe.dy_v) <= 2.2 * radius_v, seed


def test_world_seed_8675309_draws_every_spec() -> None:
    """The seed that hit the old 'no lobe direction' error: all 45 specs draw, lobes inside."""
    from tuner.sim.world import resolve_families

    families = resolve_families(None)
    for index in range(45):
        family = families[index % len(families)]
        spec = family.sample(np.random.default_rng([8675309, index, 0]))
        if spec.secondary_lobe is not None:
            assert 6.0 <= spec.peak_x_v + spec.secondary_lobe.dx_v <= 114.0
            assert 6.0 <= spec.peak_y_v + spec.secondary_lobe.dy_v <= 114.0


def test_higher_order_scans_have_two_equal_maxima_around_a_saddle() -> None:
    """Maxima at u = +-r sqrt(s/2), s = 1 - (1 - f)/(f e); centre (1 - f) x fundamental."""
    for scan, spec in family_world("higher_order"):
        maxima = local_maxima(scan, 0.5, 8.0)
        assert len(maxima) >= 2, scan.name
        (x1, y1, p1), (x2, y2, p2) = maxima[:2]
        assert p2 / p1 > 0.8, scan.name
        f = spec.higher_order.fraction
        s = 1.0 - (1.0 - f) / (f * math.e)
        separation_v = 2.0 * spec.loopback_radius_v * math.sqrt(s / 2.0)
        assert math.dist((x1, y1), (x2, y2)) == pytest.approx(separation_v, rel=0.3, abs=4.0)
        centre_w = math.exp(float(log_spline(scan)(spec.peak_y_v, spec.peak_x_v)[0, 0]))
        assert centre_w < 0.9 * p1, scan.name


def test_fringes_have_the_specified_period_and_depth() -> None:
    """log(1 - d/2 + d/2 cos t) has first-harmonic amplitude 2q, q = (A - sqrt(A^2 - B^2)) / B."""
    for scan, spec in family_world("fringes"):
        x_v, y_v, log_p = log_fit_points(scan, 0.05)
        alpha = math.radians(spec.ripple_angle_deg)
        phase = 2 * math.pi * (math.cos(alpha) * x_v + math.sin(alpha) * y_v) / spec.ripple_period_v
        design = np.column_stack([quadratic_design(x_v, y_v), np.cos(phase), np.sin(phase)])
        c = np.linalg.lstsq(design, log_p, rcond=None)[0]
        a, b = 1.0 - spec.ripple_depth / 2.0, spec.ripple_depth / 2.0
        expected = 2.0 * (a - math.sqrt(a * a - b * b)) / b
        assert math.hypot(c[6], c[7]) == pytest.approx(expected, rel=0.3), scan.name


def test_skewed_peaks_fall_slowly_ahead_and_fast_behind() -> None:
    """Along the grating log P falls as u^2 / (1 + a)^2 ahead and u^2 / (1 - a)^2 behind.

    A two-sided quadratic in ``u`` (break point ``u0`` scanned, the rest linear
    least squares) fitted to log power above 20 % of the max: its curvatures are
    in the ratio ((1 + a) / (1 - a))^2.
    """
    for scan, spec in family_world("skew"):
        x_v, y_v, log_p = log_fit_points(scan, 0.2)
        theta = math.radians(spec.rotation_deg)
        u_v = math.cos(theta) * x_v + math.sin(theta) * y_v
        v_v = -math.sin(theta) * x_v + math.cos(theta) * y_v
        best = (math.inf, 0.0, 0.0)
        for u0_v in np.arange(u_v.min(), u_v.max(), 0.25):
            d_v = u_v - u0_v
            design = np.column_stack([np.ones_like(d_v), np.where(d_v >= 0, d_v**2, 0.0),
                                      np.where(d_v < 0, d_v**2, 0.0), v_v, v_v**2])
            c, residual = np.linalg.lstsq(design, log_p, rcond=None)[:2]
            if residual.size and residual[0] < best[0]:
                best = (float(residual[0]), -c[1], -c[2])
        _, ahead, behind = best
        ratio = (1 + spec.asymmetry) / (1 - spec.asymmetry)
        assert math.sqrt(behind / ahead) == pytest.approx(ratio, rel=0.15), scan.name
        assert 1.6 <= ratio <= 4.0


def test_near_edge_peaks_lie_at_the_edge() -> None:
    for scan, spec in family_world("near_edge", n=24):
        to_edge_v = min(spec.peak_x_v, 120 - spec.peak_x_v, spec.peak_y_v, 120 - spec.peak_y_v)
        assert -6.0 <= to_edge_v <= 10.0
        grid = grid_w(scan)
        iy, ix = np.unravel_index(np.argmax(grid), grid.shape)
        x_v, y_v = AXIS_V[ix], AXIS_V[iy]
        assert min(x_v, 120 - x_v, y_v, 120 - y_v) <= 18.0, scan.name


def test_dim_peaks_stand_a_few_times_above_the_floor() -> None:
    for scan, spec in family_world("dim"):
        grid = grid_w(scan)
        assert 3.0 <= grid.max() / spec.noise_floor_w <= 40.0, scan.name
        assert grid.max() / np.percentile(grid, 5) < 200.0


@pytest.mark.parametrize("family", [f for f in FAMILIES if f != "dim"])
def test_meter_noise_lies_in_its_range(family: str) -> None:
    """Relative residual against the noise-free power where the dark floor is negligible."""
    ratios = []
    for scan, spec in family_world(family):
        clean_w = world_power_w(spec, scan.x_v, scan.y_v)
        bright = clean_w >= 1000.0 * spec.noise_floor_w
        assert bright.sum() >= 8
        rel = (scan.power_w[bright] - spec.noise_floor_w) / clean_w[bright] - 1.0
        ratios.append(float(np.std(rel)) / spec.meter_noise_rel)
        assert 0.003 <= spec.meter_noise_rel <= 0.03
    assert np.median(ratios) == pytest.approx(1.0, abs=0.2)
    assert 0.4 <= min(ratios) and max(ratios) <= 1.7


# ---- the family-aware split


def test_family_holdout_never_leaks_a_family(tmp_path: Path) -> None:
    rows = read_manifest(write_tuning_suite(tmp_path, n=27, seed=3))
    family_of = {r["dataset"]: r["family"] for r in rows}
    families = sorted(set(family_of.values()))
    for seed in range(12):
        held = list(np.random.default_rng(seed).choice(families, 1 + seed % 3, replace=False))
        split = split_by_family(rows, held, holdout_scans=seed % 4, seed=seed)
        assert not {family_of[d] for d in split.train} & set(held)
        assert {d for d, f in family_of.items() if f in held} <= set(split.heldout)
        assert sorted(split.train + split.heldout) == sorted(family_of)
        assert len(split.heldout) == sum(f in held for f in family_of.values()) + seed % 4
    named = split_by_family(manifest_frame(tmp_path), ["dim"], ["scan_01"])
    assert "scan_01" in named.heldout and named.heldout_families == ["dim"]


@pytest.mark.parametrize("families, scans", [(["nope"], 0), ([], 99), ([], ["nope_s1_000"])])
def test_bad_splits_are_refused(families: list, scans: object, tmp_path: Path) -> None:
    rows = read_manifest(write_world(tmp_path, 9, seed=1))
    with pytest.raises(WorldError):
        split_by_family(rows, families, scans)
    with pytest.raises(WorldError, match="no scan to train"):
        split_by_family(rows, sorted(FAMILIES))


# ---- the CLI functions


def parse(argv: list[str]) -> argparse.Namespace:
    from tuner.cli.scans import add_parser

    parser = argparse.ArgumentParser(prog="aligntune")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


def test_cli_generates_and_plots_a_world(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    args = parse(["scans", "generate", "--n", "4", "--seed", "2", "--families", "edge,dim",
                  "--out", str(tmp_path / "w")])
    assert args.func(args) == 0
    assert [r["family"] for r in read_manifest(tmp_path / "w")] == ["edge", "dim"] * 2
    args = parse(["scans", "plot", "--scans", str(tmp_path / "w"), "--per-family", "2",
                  "--out", str(tmp_path / "w.png")])
    assert args.func(args) == 0 and (tmp_path / "w.png").read_bytes()[:4] == b"\x89PNG"
    assert "wrote 4 scans" in capsys.readouterr().out


def test_cli_refuses_an_unknown_family(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit_info:
        parse(["scans", "generate", "--n", "2", "--seed", "1", "--families", "edge,nope",
               "--out", "x"])
    assert exit_info.value.code == 2 and "nope" in capsys.readouterr().err
