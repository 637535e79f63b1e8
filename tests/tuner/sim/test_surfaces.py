"""Tests of tuner.sim.surfaces and tuner.sim.scenarios.

Reconstruction, windows, the cache and the suite.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

import tuner.sim.scenarios as scenarios
import tuner.sim.surfaces as surfaces
from tuner.errors import UnknownScenarioError
from tuner.sim.scans import Scan
from tuner.sim.scenarios import build_suite, get_scenario, windows
from tuner.sim.surfaces import (
    CACHE_ENV_VAR,
    ReconstructionParams,
    Surface,
    cache_key,
    cached_surface,
    default_cache_dir,
    fit_rbf,
    reconstruct,
)

PEAK_W = 1e-3
FLOOR_W = 2e-6


def gaussian_scan(
    name: str = "synth", peak_x_v: float = 72.0, peak_y_v: float = 52.0, width_v: float = 12.0,
    low_v: float = 0.0, high_v: float = 120.0, step_v: float = 4.0,
) -> Scan:
    """A raster like the bundled scans: Gaussian spot on a small floor."""
    axis_v = np.arange(low_v, high_v + step_v / 2, step_v)
    x_v, y_v = np.meshgrid(axis_v, axis_v, indexing="ij")
    power_w = PEAK_W * np.exp(
        -((x_v - peak_x_v) ** 2 + (y_v - peak_y_v) ** 2) / (2 * width_v**2)
    ) + FLOOR_W
    return Scan(name, x_v.ravel(), y_v.ravel(), power_w.ravel())


@pytest.fixture(scope="module")
def centre_surface() -> Surface:
    return reconstruct(gaussian_scan())


@pytest.fixture(scope="module")
def edge_scan() -> Scan:
    # Peak 2 V inside the measured edge: the raw RBF overshoots and extrapolates.
    return gaussian_scan("edge", peak_x_v=117.0, peak_y_v=60.0, step_v=6.0)


@pytest.fixture(scope="module")
def edge_surfaces(edge_scan) -> dict[str, Surface]:
    return {mode: reconstruct(edge_scan, extrapolation=mode) for mode in ("taper", "rbf")}


@pytest.fixture(autouse=True)
def _fresh_memo():
    scenarios.clear_suite_memo()
    yield
    scenarios.clear_suite_memo()


# --- the kernel ----------------------------------------------------------------


def test_scipy_multiquadric_with_inverse_epsilon_is_the_papers_kernel() -> None:
    rng = np.random.default_rng(3)
    points = rng.uniform(0.25, 0.75, size=(40, 2))
    values = rng.uniform(0.0, 1.0, size=40)
    eps = 0.01
    # Hand-built interpolant with phi(r) = sqrt(r^2 + eps^2) plus a constant
    # (SciPy's degree-0 polynomial), solved as the usual saddle-point system.
    def phi(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        r = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
        return np.sqrt(r**2 + eps**2)

    n = len(points)
    system = np.zeros((n + 1, n + 1))
    system[:n, :n] = phi(points, points)
    system[:n, n] = system[n, :n] = 1.0
    solution = np.linalg.solve(system, np.append(values, 0.0))
    queries = rng.uniform(0.2, 0.8, size=(200, 2))
    expected = phi(queries, points) @ solution[:n] + solution[n]
    scipy_rbf = RBFInterpolator(points, values, kernel="multiquadric", epsilon=1 / eps)
    np.testing.assert_allclose(scipy_rbf(queries), expected, rtol=1e-7, atol=1e-9)
    # The basis itself: -sqrt(1 + (r/eps)^2) == -phi(r) / eps.
    r = np.linspace(0.0, 0.5, 11)
    np.testing.assert_allclose(-np.sqrt(1 + (r / eps) ** 2), -np.sqrt(r**2 + eps**2) / eps)


def test_fit_rbf_uses_normalised_coordinates() -> None:
    scan = gaussian_scan(step_v=20.0)
    points_v = np.column_stack([scan.x_v, scan.y_v])
    rbf = fit_rbf(points_v, scan.power_w, epsilon=0.01, smoothing=0.0)
    np.testing.assert_allclose(rbf(points_v / 240.0), scan.power_w, rtol=1e-6, atol=1e-12)


# --- reconstruction ---------------------------------------------------------------


def test_reconstruction_is_centred_and_reproduces_measured_points(centre_surface) -> None:
    scan = gaussian_scan()
    assert centre_surface.grid_w.shape == (241, 241)
    assert centre_surface.measured_box_v == (60.0, 180.0, 60.0, 180.0)
    assert centre_surface.measured_peak_w == pytest.approx(scan.power_w.max())
    ix = (scan.x_v + 60).astype(int)
    iy = (scan.y_v + 60).astype(int)
    error_w = np.abs(centre_surface.grid_w[ix, iy] - scan.power_w)
    assert error_w.max() / scan.power_w.max() < 1e-6


def test_centring_puts_the_box_centre_at_120_v() -> None:
    scan = gaussian_scan(peak_x_v=40, peak_y_v=40, low_v=10.0, high_v=90.0, step_v=10.0)
    surface = reconstruct(scan)
    x_low, x_high, y_low, y_high = surface.measured_box_v
    assert (x_low + x_high) / 2 == pytest.approx(120.0)
    assert (y_low + y_high) / 2 == pytest.approx(120.0)
    assert x_high - x_low == pytest.approx(80.0)


def test_peak_lands_where_the_scan_put_it(centre_surface) -> None:
    ix, iy = np.unravel_index(np.argmax(centre_surface.grid_w), (241, 241))
    assert (ix, iy) == (72 + 60, 52 + 60)


@pytest.mark.parametrize("extrapolation", ["taper", "rbf"])
def test_surface_is_physical_everywhere(edge_scan, edge_surfaces, extrapolation) -> None:
    raw = fit_rbf(
        np.column_stack([edge_scan.x_v + 60, edge_scan.y_v + 60]), edge_scan.power_w, 0.01, 0.0
    )
    axis = np.arange(241.0)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    raw_w = raw(np.column_stack([gx.ravel(), gy.ravel()]) / 240.0)
    peak_w = edge_scan.power_w.max()
    assert raw_w.max() > peak_w and raw_w.min() < 0  # the clipping is doing work
    surface = edge_surfaces[extrapolation]
    assert surface.grid_w.min() >= 0.0
    assert surface.grid_w.max() <= peak_w


def test_taper_is_continuous_at_the_box_edge_and_decays_to_the_floor(
    edge_scan, edge_surfaces
) -> None:
    surface = edge_surfaces["taper"]  # taper_v = 20 V
    grid_w, peak_w = surface.grid_w, surface.measured_peak_w
    floor_w = np.percentile(edge_scan.power_w, 5.0)
    # One volt outwards of the x_high edge the Gaussian weight is exp(-1/800):
    # no jump, only the slow taper.
    outward_step_w = np.abs(grid_w[181, 60:181] - grid_w[180, 60:181])
    assert outward_step_w.max() <= (1 - np.exp(-1 / 800)) * peak_w + 1e-15
    # 60 V (3 sigma) from the box the surface is within 1.2 % of the floor.
    assert abs(grid_w[240, 120] - floor_w) <= 0.012 * peak_w
    # Outside the box the surface never rises outwards, so the maximum is inside.
    assert np.all(np.diff(grid_w[180:, 120]) <= 1e-15)
    ix, iy = np.unravel_index(np.argmax(grid_w), grid_w.shape)
    assert 60 <= ix <= 180 and 60 <= iy <= 180


def test_rbf_mode_differs_from_taper_only_outside_the_box(edge_surfaces) -> None:
    taper = edge_surfaces["taper"].grid_w
    raw = edge_surfaces["rbf"].grid_w
    np.testing.assert_allclose(taper[60:181, 60:181], raw[60:181, 60:181])
    assert np.abs(taper[200:, :] - raw[200:, :]).max() > 1e-5


def test_bad_reconstruction_parameters_name_the_value() -> None:
    with pytest.raises(ValueError, match="'spline'"):
        reconstruct(gaussian_scan(step_v=20.0), extrapolation="spline")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="-1"):
        ReconstructionParams(taper_v=-1.0)


# --- windows -----------------------------------------------------------------------


def test_nine_windows_in_order_with_local_coordinates(centre_surface) -> None:
    scenarios = windows(centre_surface)
    offsets = [(s.offset_x, s.offset_y) for s in scenarios]
    assert offsets == [(ox, oy) for ox in (0, 60, 120) for oy in (0, 60, 120)]
    assert scenarios[1].scenario_id == "synth_x000_y060"
    for s in scenarios:
        assert s.grid_w.shape == (121, 121)
        np.testing.assert_array_equal(
            s.grid_w,
            centre_surface.grid_w[s.offset_x : s.offset_x + 121, s.offset_y : s.offset_y + 121],
        )
        assert s.max_power_w == s.grid_w.max()
        assert s.grid_w[int(s.peak_x), int(s.peak_y)] == s.max_power_w
    centred = scenarios[4]  # offset (60, 60): peak at global (132, 112) -> local (72, 52)
    assert (centred.peak_x, centred.peak_y) == (72.0, 52.0)
    assert centred.max_power_w == pytest.approx(PEAK_W + FLOOR_W)
    assert not scenarios[0].grid_w.flags.writeable


def test_window_arguments_are_validated(centre_surface) -> None:
    assert len(windows(centre_surface, size_v=120, step_v=120)) == 4
    with pytest.raises(ValueError, match="0"):
        windows(centre_surface, step_v=0)


# --- cache -------------------------------------------------------------------------


def test_cache_key_depends_on_data_and_parameters() -> None:
    scan = gaussian_scan()
    params = ReconstructionParams()
    assert cache_key(scan, params) == cache_key(gaussian_scan(), params)
    assert cache_key(scan, params) != cache_key(scan, ReconstructionParams(taper_v=10.0))
    assert cache_key(scan, params) != cache_key(gaussian_scan(peak_x_v=73), params)


def test_default_cache_dir_follows_the_environment(monkeypatch, tmp_path) -> None:
    monkeypatch.delenv(CACHE_ENV_VAR, raising=False)
    assert default_cache_dir() == Path("runs") / "cache"
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    assert default_cache_dir() == tmp_path


def test_second_build_hits_the_cache_and_corrupt_files_are_rebuilt(monkeypatch, tmp_path):
    scan = gaussian_scan(step_v=8.0)
    first = cached_surface(scan, cache_dir=tmp_path)
    (path,) = tmp_path.glob("*.npz")
    assert not list(tmp_path.glob("*.tmp"))

    def fail(*args, **kwargs):
        raise AssertionError("reconstruct called although the cache holds the surface")

    monkeypatch.setattr(surfaces, "reconstruct", fail)
    second = cached_surface(scan, cache_dir=tmp_path)
    np.testing.assert_array_equal(first.grid_w, second.grid_w)
    assert second.measured_box_v == first.measured_box_v
    assert second.measured_peak_w == first.measured_peak_w

    monkeypatch.undo()
    path.write_bytes(b"not an npz file")
    rebuilt = cached_surface(scan, cache_dir=tmp_path)
    np.testing.assert_array_equal(rebuilt.grid_w, first.grid_w)
    with np.load(path) as data:  # the file was rewritten and is valid again
        assert data["grid_w"].shape == (241, 241)


@pytest.fixture
def fake_reader(monkeypatch, tmp_path):
    """Stand-in CSV reader so the suite logic is tested independently of tuner.sim.scans."""
    scans = {
        "alpha": gaussian_scan("alpha", step_v=8.0),
        "beta": gaussian_scan("beta", 32, 88, step_v=8.0),
    }
    folder = tmp_path / "scans"
    folder.mkdir()
    for name in scans:
        (folder / f"{name}.csv").write_text("x,y,power\n")
    reads: list[str] = []

    def list_scan_files(directory):
        return sorted(Path(directory).glob("*.csv"))

    def read_scan(path):
        reads.append(Path(path).stem)
        return scans[Path(path).stem]

    monkeypatch.setattr(scenarios, "list_scan_files", list_scan_files, raising=False)
    monkeypatch.setattr(scenarios, "read_scan", read_scan, raising=False)
    monkeypatch.setattr(scenarios, "bundled_scans_dir", lambda: folder, raising=False)
    return folder, reads


def test_suite_has_nine_scenarios_per_scan_and_is_memoised(fake_reader, tmp_path) -> None:
    folder, reads = fake_reader
    suite = build_suite(folder, cache_dir=tmp_path / "cache")
    assert len(suite) == 18
    assert suite[0].scenario_id == "alpha_x000_y000"
    assert suite[-1].scenario_id == "beta_x120_y120"
    assert len({s.scenario_id for s in suite}) == 18
    again = build_suite(folder, cache_dir=tmp_path / "cache")
    assert [s.scenario_id for s in again] == [s.scenario_id for s in suite]
    assert reads == ["alpha", "beta"]  # read once: the memo served the second call
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 2
    assert build_suite(cache_dir=tmp_path / "cache")[0].scenario_id == "alpha_x000_y000"


def test_get_scenario_finds_ids_and_names_unknown_ones(fake_reader, tmp_path) -> None:
    folder, _ = fake_reader
    cache = tmp_path / "cache"
    scenario = get_scenario("beta_x060_y120", folder, cache)
    assert (scenario.dataset, scenario.offset_x, scenario.offset_y) == ("beta", 60, 120)
    with pytest.raises(UnknownScenarioError, match=r"'gamma_x000_y000'.*alpha_x000_y000"):
        get_scenario("gamma_x000_y000", folder, cache)


def test_bundled_suite_has_72_physical_scenarios(tmp_path) -> None:
    suite = build_suite(cache_dir=tmp_path)
    assert len(suite) == 72
    assert len({s.scenario_id for s in suite}) == 72
    assert all(s.grid_w.min() >= 0 and s.max_power_w > 0 for s in suite)
    assert os.listdir(tmp_path)
