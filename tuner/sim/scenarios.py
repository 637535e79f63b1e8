"""Scenarios: 120 x 120 V windows of a surface, and the suite of every scan's windows.

Nine 120 x 120 V windows at offsets {0, 60, 120} V per axis turn each surface
into nine scenarios (:func:`windows`, paper section 3.3.2); the bundled eight
scans give the paper's 72 (:func:`build_suite`). Arrays are indexed x first:
``grid_w[ix, iy]`` is the power at local ``(ix, iy)`` volts of the window.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from tuner.errors import ScanFormatError, UnknownScenarioError
from tuner.sim.scans import bundled_scans_dir, list_scan_files, read_scan
from tuner.sim.surfaces import (
    DOMAIN_V,
    TRUTH_SOURCES,
    ReconstructionParams,
    Surface,
    TruthSource,
    cached_surface,
    default_cache_dir,
)
from tuner.sim.world import MANIFEST_NAME
from tuner.sim.world_files import manifest_specs

#: Window size and sliding step, in volts (paper 3.3.2).
WINDOW_V = 120
WINDOW_STEP_V = 60


@dataclass(frozen=True, eq=False)
class Scenario:
    """One 120 x 120 V window of a surface: what one simulated run sees.

    Attributes:
        scenario_id: ``f"{dataset}_x{offset_x:03d}_y{offset_y:03d}"``.
        dataset: the scan's name.
        offset_x: global X in volts of the window's local origin.
        offset_y: global Y in volts of the window's local origin.
        grid_w: power in watts, shape ``(121, 121)``, ``grid_w[ix, iy]`` at
            local ``(ix, iy)`` V, 0..120 V at 1 V (read-only).
        max_power_w: the maximum of ``grid_w`` (the success reference).
        peak_x: local X in volts of that maximum.
        peak_y: local Y in volts of that maximum.
        scan_peak_w: the brightest reading of the scan the window was cut from, in
            watts (:attr:`Surface.measured_peak_w`; None: unknown, the window is
            then taken as lit).
        scan_floor_w: that scan's floor in watts (the percentile of its readings
            the reconstruction tapers to; 0 when unknown).
    """

    scenario_id: str
    dataset: str
    offset_x: int
    offset_y: int
    grid_w: np.ndarray
    max_power_w: float
    peak_x: float
    peak_y: float
    scan_peak_w: float | None = None
    scan_floor_w: float = 0.0

    @cached_property
    def grid_rows(self) -> list[list[float]]:
        """``grid_w`` as nested Python floats, made once per scenario.

        The simulated stage interpolates with plain float arithmetic on these
        (its hot path); converting the grid for every run would cost as much
        as a whole Fix-Grad run.
        """
        return np.asarray(self.grid_w, dtype=float).tolist()


def window_offsets_v(size_v: int = WINDOW_V, step_v: int = WINDOW_STEP_V) -> list[int]:
    """Window origins along one axis: 0, step, ... up to ``240 - size`` V."""
    if not (isinstance(size_v, int) and 0 < size_v <= DOMAIN_V):
        raise ValueError(f"window size must be an int in 1-{DOMAIN_V} V, got {size_v!r}")
    if not (isinstance(step_v, int) and step_v > 0):
        raise ValueError(f"window step must be a positive int (V), got {step_v!r}")
    return list(range(0, DOMAIN_V - size_v + 1, step_v))


def make_scenario(
    surface: Surface, offset_x: int, offset_y: int, size_v: int = WINDOW_V,
    scan_floor_w: float = 0.0,
) -> Scenario:
    """Cut the ``size_v`` window with local origin at global ``(offset_x, offset_y)`` V.

    ``scan_floor_w`` is the scan's floor in watts (:attr:`Scenario.scan_floor_w`).
    """
    grid_w = np.array(
        surface.grid_w[offset_x : offset_x + size_v + 1, offset_y : offset_y + size_v + 1]
    )
    if grid_w.shape != (size_v + 1, size_v + 1):
        raise ValueError(
            f"window at offset ({offset_x}, {offset_y}) V of size {size_v} V leaves "
            f"the {DOMAIN_V} V domain"
        )
    grid_w.flags.writeable = False
    ix, iy = np.unravel_index(int(np.argmax(grid_w)), grid_w.shape)
    return Scenario(
        scenario_id=f"{surface.dataset}_x{offset_x:03d}_y{offset_y:03d}",
        dataset=surface.dataset,
        offset_x=offset_x,
        offset_y=offset_y,
        grid_w=grid_w,
        max_power_w=float(grid_w[ix, iy]),
        peak_x=float(ix),
        peak_y=float(iy),
        scan_peak_w=surface.measured_peak_w,
        scan_floor_w=scan_floor_w,
    )


def windows(
    surface: Surface, size_v: int = WINDOW_V, step_v: int = WINDOW_STEP_V,
    scan_floor_w: float = 0.0,
) -> list[Scenario]:
    """The sliding windows of a surface (paper 3.3.2), x offset outer, y inner.

    With the defaults: 9 windows at offsets {0, 60, 120}^2 V. ``scan_floor_w``:
    the scan's floor in watts, given to every window.
    """
    offsets = window_offsets_v(size_v, step_v)
    return [make_scenario(surface, ox, oy, size_v, scan_floor_w)
            for ox in offsets for oy in offsets]


def reading_floor_w(
    power_w: np.ndarray, params: ReconstructionParams | None = None
) -> float:
    """A scan's floor in watts: the percentile of its readings the reconstruction tapers to.

    The same rule as :func:`tuner.eval.windows.scan_floor_w` at the default
    ``floor_percentile`` (5).
    """
    percentile = (params or ReconstructionParams()).floor_percentile
    return float(np.percentile(np.asarray(power_w, dtype=float), percentile))


_SUITE_MEMO: dict[tuple, tuple[Scenario, ...]] = {}


def _suite_memo_key(files: list[Path], params: ReconstructionParams, cache_dir: Path,
                    truth: str = "scan") -> tuple:
    stats = tuple((str(f.resolve()), f.stat().st_mtime_ns, f.stat().st_size) for f in files)
    return (stats, params, str(cache_dir.resolve()), truth)


def _truth_specs(directory: Path, truth: str, names: list[str]) -> tuple[dict, str]:
    """The generator specs by scan name (empty for real scans or ``truth="scan"``), and
    the truth source that applies (``"generator"`` only with a manifest).

    Raises:
        ValueError: ``truth`` is not one of :data:`TRUTH_SOURCES`.
        ScanFormatError: a scan of a generated world is missing from its manifest.
    """
    if truth not in TRUTH_SOURCES:
        raise ValueError(f"truth {truth!r} is not one of {', '.join(TRUTH_SOURCES)}")
    specs = manifest_specs(directory) if truth == "generator" else None
    if specs is None:
        return {}, "scan"
    unlisted = [n for n in names if n not in specs]
    if unlisted:
        raise ScanFormatError(
            f"{directory / MANIFEST_NAME} does not list {', '.join(unlisted[:3])}"
            f"{', ...' if len(unlisted) > 3 else ''}; expected every scan CSV of a generated "
            "world in its manifest (or --truth scan to rebuild every truth from its scan)"
        )
    return specs, "generator"


def build_suite(
    scans_dir: Path | str | None = None,
    cache_dir: Path | str | None = None,
    params: ReconstructionParams | None = None,
    truth: TruthSource = "generator",
) -> list[Scenario]:
    """Read every scan CSV, build its ground-truth surface and cut its 9 windows.

    A generated world (a folder with ``manifest.yaml``) takes its truth from the
    generator's noise-free landscape (:func:`tuner.sim.surfaces.render_truth`)
    unless ``truth="scan"``; real scans (no manifest) and ``truth="scan"`` are
    rebuilt from the measured raster (:func:`tuner.sim.surfaces.reconstruct`).
    Surfaces are cached on disk (see :func:`cached_surface`) and the suite is
    memoised in-process, keyed by the files' paths, sizes and mtimes, the
    parameters, the cache folder and the truth source.

    Args:
        scans_dir: folder of scan CSVs; ``None`` for the bundled scans (72 scenarios).
        cache_dir: cache folder; ``None`` for :func:`default_cache_dir`.
        params: reconstruction parameters; ``None`` for the defaults.
        truth: ``"generator"`` (the default; applies only with a manifest) or ``"scan"``.

    Returns:
        9 scenarios per scan, scans in file order, windows as :func:`windows`.

    Raises:
        ScanFormatError: the folder holds no scan, two scans share a name, or a
            generated world's manifest misses one of its scans.
        ValueError: ``truth`` is not one of :data:`~tuner.sim.surfaces.TRUTH_SOURCES`.
    """
    directory = Path(scans_dir) if scans_dir is not None else bundled_scans_dir()
    params = params or ReconstructionParams()
    cache_path = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    files = list_scan_files(directory)
    if not files:
        raise ScanFormatError(f"no scan CSV files in {str(directory)!r}; expected at least one")
    specs, source = _truth_specs(directory, truth, [f.stem for f in files])
    manifest = [directory / MANIFEST_NAME] if source == "generator" else []
    key = _suite_memo_key(files + manifest, params, cache_path, source)
    if key not in _SUITE_MEMO:
        scans = [read_scan(f) for f in files]
        names = [s.name for s in scans]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ScanFormatError(f"scan names {duplicates} repeat in {str(directory)!r}")
        suite: list[Scenario] = []
        for scan in scans:
            suite.extend(windows(cached_surface(scan, params, cache_path, specs.get(scan.name)),
                                 scan_floor_w=reading_floor_w(scan.power_w, params)))
        _SUITE_MEMO[key] = tuple(suite)
    return list(_SUITE_MEMO[key])


def clear_suite_memo() -> None:
    """Forget the in-process suites (tests, or after editing scans in place)."""
    _SUITE_MEMO.clear()


def get_scenario(
    scenario_id: str, scans_dir: Path | str | None = None, cache_dir: Path | str | None = None,
    truth: TruthSource = "generator",
) -> Scenario:
    """The scenario called ``scenario_id`` in the suite of ``scans_dir`` (see :func:`build_suite`).

    Raises:
        UnknownScenarioError: no such id; the message lists a few valid ones.
    """
    suite = build_suite(scans_dir, cache_dir, truth=truth)
    for scenario in suite:
        if scenario.scenario_id == scenario_id:
            return scenario
    examples = ", ".join(s.scenario_id for s in suite[:3])
    raise UnknownScenarioError(
        f"unknown scenario {scenario_id!r}; expected one of the {len(suite)} ids "
        f"of the suite, e.g. {examples}"
    )
