"""Tests of a generated world's ground truth: the generator's noise-free landscape, not the RBF."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import tuner.sim.scenarios as scenarios
from tuner.cli.main import main
from tuner.errors import ScanFormatError
from tuner.sim.scans import read_scan, write_scan
from tuner.sim.scenarios import build_suite, windows
from tuner.sim.surfaces import ReconstructionParams, cache_key, reconstruct, render_truth
from tuner.sim.world import MANIFEST_NAME, WorldSpec, generate_world_scan, spec_params
from tuner.sim.world_files import read_manifest, write_world

#: A dim edge coupler far up-right: the window at offset (0, 0) holds none of its light.
DIM = WorldSpec(name="dim_corner", family="dim", mfd_um=3.0, peak_x_v=100.0, peak_y_v=96.0,
                peak_power_w=2.5e-8, noise_floor_w=1.7e-9, floor_noise_rel=0.62,
                meter_noise_rel=0.01)
#: A clean, round, bright grating coupler (no skew, ripple or offset): peak exactly at its knobs.
CLEAN = WorldSpec(name="clean", family="grating", mfd_um=10.0, peak_x_v=47.0, peak_y_v=63.0,
                  peak_power_w=4e-5, noise_floor_w=1e-9, meter_noise_rel=0.01)


@pytest.fixture(autouse=True)
def _fresh_memo():
    scenarios.clear_suite_memo()
    yield
    scenarios.clear_suite_memo()


def write_folder(folder: Path, specs: list[WorldSpec], manifest: bool = True) -> Path:
    """Write each spec's noisy raster (seed = its index) and, optionally, a manifest."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for index, spec in enumerate(specs):
        write_scan(generate_world_scan(spec, seed=index), folder / f"{spec.name}.csv")
        rows.append({"file": f"{spec.name}.csv", "dataset": spec.name, "family": spec.family,
                     "index": index, "params": spec_params(spec)})
    if manifest:
        (folder / MANIFEST_NAME).write_text(yaml.safe_dump({"scans": rows}), encoding="utf-8")
    return folder


def by_id(suite: list) -> dict:
    return {s.scenario_id: s for s in suite}


def test_rendered_truth_peaks_where_and_as_bright_as_the_spec_says(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "w", [CLEAN])
    surface = render_truth(read_scan(folder / "clean.csv"), CLEAN)
    ix, iy = np.unravel_index(int(np.argmax(surface.grid_w)), surface.grid_w.shape)
    # the 0-120 V raster is centred on the 240 V domain: die volts + 60 V
    assert (ix, iy) == (47 + 60, 63 + 60)
    assert surface.grid_w[ix, iy] == pytest.approx(CLEAN.peak_power_w + CLEAN.noise_floor_w,
                                                   rel=1e-12)
    assert surface.grid_w.min() == pytest.approx(CLEAN.noise_floor_w, rel=1e-6)
    suite = by_id(build_suite(folder, cache_dir=tmp_path / "cache"))
    centre = suite["clean_x060_y060"]
    assert (centre.peak_x, centre.peak_y) == (47.0, 63.0)
    assert centre.max_power_w == pytest.approx(CLEAN.peak_power_w + CLEAN.noise_floor_w,
                                               rel=1e-12)


def test_generated_world_truth_matches_each_manifest_row(tmp_path: Path) -> None:
    write_world(tmp_path / "w", 9, seed=5)
    suite = build_suite(tmp_path / "w", cache_dir=tmp_path / "cache")
    for row in read_manifest(tmp_path / "w"):
        spec = WorldSpec.model_validate(row["params"])
        mine = [s for s in suite if s.dataset == row["dataset"]]
        best = max(mine, key=lambda s: s.max_power_w)
        brightest_w = best.max_power_w - spec.noise_floor_w
        if spec.higher_order is None:  # ripple dims the peak by at most its depth, a lobe adds
            assert brightest_w >= spec.peak_power_w * (1 - spec.ripple_depth) * 0.99, row["dataset"]
        if spec.secondary_lobe is None and spec.higher_order is None and spec.asymmetry == 0.0:
            assert brightest_w <= spec.peak_power_w * 1.0001
            assert abs(best.offset_x + best.peak_x - 60.0 - spec.peak_x_v) <= 3.0
            assert abs(best.offset_y + best.peak_y - 60.0 - spec.peak_y_v) <= 3.0
        floor_w = min(float(np.min(s.grid_w)) for s in mine)
        assert floor_w == pytest.approx(spec.noise_floor_w, rel=0.01), row["dataset"]


def test_truth_at_the_raster_points_is_what_the_noisy_scan_read_on_average(
    tmp_path: Path,
) -> None:
    write_world(tmp_path / "w", 8, seed=5)  # every family but dim (too dim to tell)
    for row in read_manifest(tmp_path / "w"):
        spec = WorldSpec.model_validate(row["params"])
        scan = read_scan(tmp_path / "w" / row["file"])
        grid_w = render_truth(scan, spec).grid_w
        truth_w = grid_w[scan.x_v.astype(int) + 60, scan.y_v.astype(int) + 60]
        bright = truth_w > 1000 * spec.noise_floor_w
        ratio = scan.power_w[bright] / truth_w[bright]
        assert bright.sum() >= 20, row["dataset"]
        assert abs(float(np.median(ratio)) - 1.0) < 0.01, row["dataset"]
        assert 0.7 < float(np.std(ratio)) / spec.meter_noise_rel < 1.5, row["dataset"]


def test_a_window_without_the_dies_light_is_flat_at_the_floor(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "w", [DIM])
    dark = by_id(build_suite(folder, cache_dir=tmp_path / "cache"))["dim_corner_x000_y000"]
    assert dark.max_power_w == pytest.approx(DIM.noise_floor_w, rel=1e-9)
    assert np.ptp(dark.grid_w) <= 1e-9 * DIM.noise_floor_w
    lit = by_id(build_suite(folder, cache_dir=tmp_path / "cache"))["dim_corner_x120_y120"]
    assert lit.max_power_w == pytest.approx(DIM.peak_power_w + DIM.noise_floor_w, rel=1e-9)
    # the old truth, the RBF of the noisy raster, puts a bump of the floor's noise there
    rebuilt = by_id(build_suite(folder, cache_dir=tmp_path / "cache", truth="scan"))
    assert rebuilt["dim_corner_x000_y000"].max_power_w > 1.5 * DIM.noise_floor_w


def test_real_scans_and_truth_scan_rebuild_by_rbf(tmp_path: Path) -> None:
    real = write_folder(tmp_path / "real", [DIM], manifest=False)
    world = write_folder(tmp_path / "world", [DIM])
    expected = windows(reconstruct(read_scan(real / "dim_corner.csv")))
    for suite in (build_suite(real, cache_dir=tmp_path / "cache"),
                  build_suite(world, cache_dir=tmp_path / "cache", truth="scan")):
        assert [s.scenario_id for s in suite] == [s.scenario_id for s in expected]
        for got, want in zip(suite, expected):
            np.testing.assert_array_equal(got.grid_w, want.grid_w)


def test_cache_key_and_memo_tell_the_truth_sources_apart(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "w", [DIM])
    scan = read_scan(folder / "dim_corner.csv")
    params = ReconstructionParams()
    keys = {cache_key(scan, params), cache_key(scan, params, DIM),
            cache_key(scan, params, DIM.model_copy(update={"peak_x_v": 99.0}))}
    assert len(keys) == 3
    generated = build_suite(folder, cache_dir=tmp_path / "cache")
    rebuilt = build_suite(folder, cache_dir=tmp_path / "cache", truth="scan")
    assert generated[0].max_power_w != rebuilt[0].max_power_w
    assert build_suite(folder, cache_dir=tmp_path / "cache")[0].max_power_w == \
        generated[0].max_power_w


def test_a_scan_missing_from_the_manifest_is_refused(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "w", [DIM])
    write_scan(generate_world_scan(CLEAN, seed=1), folder / "stray.csv")
    with pytest.raises(ScanFormatError, match=r"does not list stray.*--truth scan"):
        build_suite(folder, cache_dir=tmp_path / "cache")
    assert len(build_suite(folder, cache_dir=tmp_path / "cache", truth="scan")) == 18
    with pytest.raises(ValueError, match="truth 'noise'"):
        build_suite(folder, cache_dir=tmp_path / "cache", truth="noise")  # type: ignore[arg-type]


def test_cli_scenarios_take_truth_from_the_generator_or_the_scan(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.setenv("ALIGNTUNE_CACHE_DIR", str(tmp_path / "cache"))
    folder = write_folder(tmp_path / "w", [DIM])
    rows = {}
    for truth in ("generator", "scan"):
        assert main(["scenarios", "--scans", str(folder), "--format", "csv",
                     "--truth", truth]) == 0
        lines = capsys.readouterr().out.splitlines()
        dark = next(line for line in lines if line.startswith("dim_corner_x000_y000"))
        rows[truth] = float(dark.split(",")[4])
    assert rows["generator"] == pytest.approx(DIM.noise_floor_w, rel=1e-9)
    assert rows["scan"] > 1.5 * DIM.noise_floor_w
    with pytest.raises(SystemExit) as exit_info:
        main(["scenarios", "--scans", str(folder), "--truth", "noise"])
    assert exit_info.value.code == 2 and "noise" in capsys.readouterr().err


def test_tune_carries_the_truth_source_to_its_suite(tmp_path: Path) -> None:
    from tuner.cli.main import build_parser
    from tuner.cli.tune import _config
    from tuner.optimize.config import load_scenarios

    folder = write_folder(tmp_path / "w", [DIM, CLEAN])
    suites = {}
    for truth in ("generator", "scan"):
        args = build_parser().parse_args(
            ["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "1",
             "--scans", str(folder), "--storage", f"sqlite:///{tmp_path / 'o.db'}",
             "--truth", truth])
        config = _config(args, "fix_grad", "HS-H", None)
        assert config.truth == truth
        suites[truth] = by_id(load_scenarios(config))
    assert suites["generator"]["dim_corner_x000_y000"].max_power_w == pytest.approx(
        DIM.noise_floor_w, rel=1e-9)
    assert suites["scan"]["dim_corner_x000_y000"].max_power_w > 1.5 * DIM.noise_floor_w
