"""Ground-truth surfaces (paper section 3.3.1) and their on-disk cache.

A measured scan is centred on the 240 x 240 V global domain, fitted with a
multiquadric RBF and evaluated on a 1 V grid (:func:`reconstruct`). A scan of a
generated world can instead take the generator's noise-free landscape of its
die over the same grid (:func:`render_truth`). The windows cut from a surface
are :mod:`tuner.sim.scenarios`.

Kernel parametrisation. The paper's basis is ``phi(r) = sqrt(r**2 + eps**2)``
with ``eps = 0.01`` in normalised units (coordinates divided by 240 V). SciPy's
:class:`~scipy.interpolate.RBFInterpolator` ``'multiquadric'`` kernel is
``-sqrt(1 + (e * r)**2)`` with shape parameter ``e``. With ``e = 1 / eps``,
``-sqrt(1 + (r / eps)**2) = -phi(r) / eps``: the same basis up to the constant
factor ``-1 / eps``, which the fitted weights absorb, so the interpolants are
identical (``tests/tuner/sim/test_surfaces.py`` checks both facts numerically).
SciPy adds a constant term (polynomial degree 0, its minimum for this kernel,
which makes the system well-posed); the paper's Eq. 1 shows none.

Arrays are indexed x first: ``grid_w[ix, iy]`` is the power at
``(x, y) = (ix, iy)`` global volts.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.interpolate import RBFInterpolator

from algorithms.files import atomic_write
from tuner.errors import ScanFormatError
from tuner.sim.scans import Scan
from tuner.sim.synthetic import ScanSpec
from tuner.sim.world import world_power_w

#: Size of the global simulation domain per axis, in volts (paper 3.3.1).
DOMAIN_V = 240
#: Centre of the global domain, where the scan's bounding-box centre is put.
CENTRE_V = DOMAIN_V / 2
#: Bump when the reconstruction changes, so stale cache files are never read.
CACHE_VERSION = "surfaces-v1"
CACHE_ENV_VAR = "ALIGNTUNE_CACHE_DIR"

Extrapolation = Literal["taper", "rbf"]
#: Where a surface's ground truth comes from: the generator's noise-free landscape
#: (a generated world's ``manifest.yaml``) or the RBF rebuild of the measured scan.
TruthSource = Literal["generator", "scan"]
TRUTH_SOURCES: tuple[str, ...] = ("generator", "scan")


@dataclass(frozen=True)
class ReconstructionParams:
    """Everything that shapes a reconstructed surface (and its cache key).

    Attributes:
        epsilon: the paper's multiquadric ``eps`` in normalised units (0-1 = 0-240 V).
        smoothing: RBF smoothing (0: exact interpolation of the measured points).
        taper_v: standard deviation in volts of the Gaussian taper towards the
            floor outside the measured box (``extrapolation="taper"``).
        extrapolation: ``"taper"`` or ``"rbf"``; see :func:`reconstruct`.
        floor_percentile: percentile of the measured power used as the floor.
    """

    epsilon: float = 0.01
    smoothing: float = 0.0
    taper_v: float = 20.0
    extrapolation: Extrapolation = "taper"
    floor_percentile: float = 5.0

    def __post_init__(self) -> None:
        if not self.epsilon > 0:
            raise ValueError(f"epsilon must be > 0, got {self.epsilon!r}")
        if not self.smoothing >= 0:
            raise ValueError(f"smoothing must be >= 0, got {self.smoothing!r}")
        if not self.taper_v > 0:
            raise ValueError(f"taper_v must be > 0 V, got {self.taper_v!r}")
        if self.extrapolation not in ("taper", "rbf"):
            raise ValueError(
                f"extrapolation {self.extrapolation!r} is not one of 'taper', 'rbf'"
            )
        if not 0.0 <= self.floor_percentile <= 100.0:
            raise ValueError(
                f"floor_percentile must lie in 0-100, got {self.floor_percentile!r}"
            )


@dataclass(frozen=True, eq=False)
class Surface:
    """A ground-truth power surface on the global domain.

    Attributes:
        dataset: the scan's name.
        grid_w: power in watts, shape ``(241, 241)``, ``grid_w[ix, iy]`` at
            ``(ix, iy)`` V, points 0..240 V inclusive at 1 V.
        measured_box_v: ``(x_low, x_high, y_low, y_high)`` in global volts, the
            scan's bounding box after centring.
        measured_peak_w: the highest measured power in watts.
    """

    dataset: str
    grid_w: np.ndarray
    measured_box_v: tuple[float, float, float, float]
    measured_peak_w: float


def centre_shift_v(scan: Scan) -> tuple[float, float]:
    """Shift in volts that puts the scan's bounding-box centre at (120, 120)."""
    x_v = np.asarray(scan.x_v, dtype=float)
    y_v = np.asarray(scan.y_v, dtype=float)
    return (
        CENTRE_V - 0.5 * (x_v.min() + x_v.max()),
        CENTRE_V - 0.5 * (y_v.min() + y_v.max()),
    )


def fit_rbf(
    points_v: np.ndarray, power_w: np.ndarray, epsilon: float, smoothing: float
) -> RBFInterpolator:
    """Fit the paper's multiquadric RBF to points given in global volts.

    Coordinates are normalised by 240 V; the SciPy shape parameter is ``1 / epsilon``
    (see the module docstring). The returned interpolator takes normalised points.
    """
    return RBFInterpolator(
        np.asarray(points_v, dtype=float) / DOMAIN_V,
        np.asarray(power_w, dtype=float),
        kernel="multiquadric",
        epsilon=1.0 / epsilon,
        smoothing=smoothing,
    )


def _global_axis_v() -> np.ndarray:
    return np.arange(DOMAIN_V + 1, dtype=float)


#: Most scan points :func:`reconstruct` fits: the dense RBF system holds points**2
#: floats, so memory and time grow with the square of the count (docs/bad_input.md).
MAX_SCAN_POINTS = 2500


def reconstruct(
    scan: Scan,
    epsilon: float = 0.01,
    smoothing: float = 0.0,
    taper_v: float = 20.0,
    extrapolation: Extrapolation = "taper",
    floor_percentile: float = 5.0,
) -> Surface:
    """Reconstruct the ground-truth surface of one scan (paper 3.3.1).

    The scan is shifted so its bounding-box centre sits at (120, 120) V, fitted
    with the multiquadric RBF and evaluated on the 241 x 241 grid (0..240 V).
    Power is physical, so the surface is clipped to ``[0, measured peak]``: an
    interpolant may overshoot between samples, and the true maximum is only
    known as well as it was measured.

    Beyond the measured box the data say nothing. The paper evaluates the raw
    RBF there (``extrapolation="rbf"``, clipped as above), which continues the
    edge slopes and can put plateaus or ridges where no light was measured.
    ``"taper"`` (the default) instead takes the surface value at the nearest
    point of the box and blends it towards the scan's floor (its
    ``floor_percentile`` power) with the Gaussian weight
    ``exp(-d**2 / (2 taper_v**2))`` of the distance ``d`` to the box. The
    surface is then continuous at the box edge, never rises outwards, and has
    no maximum outside the box. The default ``taper_v = 20 V`` (2.5 um) decays
    on the scale of a fibre mode-field radius (about 5 um = 40 V for standard
    single-mode fibre: coupled power falls to 1/e at 28 V), and reaches the
    floor within 1 % (3 sigma = 60 V) across the 60 V margin that surrounds a
    centred 120 V scan.

    Args:
        scan: the measured raster (volts, watts).
        epsilon: the paper's multiquadric ``eps`` in normalised units.
        smoothing: RBF smoothing; 0 interpolates the measured points exactly.
        taper_v: Gaussian taper standard deviation in volts.
        extrapolation: ``"taper"`` or ``"rbf"``.
        floor_percentile: percentile (0-100) of the measured power used as the floor.

    Returns:
        The surface, indexed ``grid_w[ix, iy]``.
    """
    params = ReconstructionParams(epsilon, smoothing, taper_v, extrapolation, floor_percentile)
    power_w = np.asarray(scan.power_w, dtype=float)
    if power_w.size > MAX_SCAN_POINTS:
        raise ScanFormatError(
            f"{scan.name}: {power_w.size} points; the RBF ground truth serves at most "
            f"{MAX_SCAN_POINTS} (its memory grows with the square of the count); expected a "
            "coarser raster, e.g. 31 x 31 at 4 V")
    shift_x_v, shift_y_v = centre_shift_v(scan)
    x_v = np.asarray(scan.x_v, dtype=float) + shift_x_v
    y_v = np.asarray(scan.y_v, dtype=float) + shift_y_v
    box_v = (float(x_v.min()), float(x_v.max()), float(y_v.min()), float(y_v.max()))
    peak_w = float(power_w.max())
    rbf = fit_rbf(np.column_stack([x_v, y_v]), power_w, params.epsilon, params.smoothing)

    gx_v, gy_v = np.meshgrid(_global_axis_v(), _global_axis_v(), indexing="ij")
    if params.extrapolation == "rbf":
        grid_w = _evaluate(rbf, gx_v, gy_v)
    else:
        near_x_v = np.clip(gx_v, box_v[0], box_v[1])
        near_y_v = np.clip(gy_v, box_v[2], box_v[3])
        edge_w = np.clip(_evaluate_unique(rbf, near_x_v, near_y_v), 0.0, peak_w)
        floor_w = float(np.percentile(power_w, params.floor_percentile))
        floor_w = min(max(floor_w, 0.0), peak_w)
        distance_v = np.hypot(gx_v - near_x_v, gy_v - near_y_v)
        weight = np.exp(-0.5 * (distance_v / params.taper_v) ** 2)
        grid_w = floor_w + (edge_w - floor_w) * weight
    grid_w = np.clip(grid_w, 0.0, peak_w)
    grid_w.flags.writeable = False
    return Surface(scan.name, grid_w, box_v, peak_w)


def render_truth(scan: Scan, spec: ScanSpec) -> Surface:
    """The generator's noise-free landscape of ``spec`` on the global 241 x 241 grid at 1 V.

    The scan is placed as :func:`reconstruct` places it (bounding-box centre at
    (120, 120) V), and every grid point, inside the measured box and beyond it,
    takes the closed-form power of the die (:func:`tuner.sim.world.world_power_w`)
    plus the mean dark floor ``spec.noise_floor_w``: what the meter reads there on
    average, without its noise. Nothing is extrapolated and nothing is clipped to
    the measured peak.

    Args:
        scan: the written (noisy) raster, in the die's coordinates (V).
        spec: the knobs it was drawn from (its manifest row's ``params``).

    Returns:
        The surface, indexed ``grid_w[ix, iy]``; ``measured_box_v`` and
        ``measured_peak_w`` describe the scan as for :func:`reconstruct`.
    """
    shift_x_v, shift_y_v = centre_shift_v(scan)
    x_v = np.asarray(scan.x_v, dtype=float) + shift_x_v
    y_v = np.asarray(scan.y_v, dtype=float) + shift_y_v
    box_v = (float(x_v.min()), float(x_v.max()), float(y_v.min()), float(y_v.max()))
    gx_v, gy_v = np.meshgrid(_global_axis_v(), _global_axis_v(), indexing="ij")
    grid_w = world_power_w(spec, gx_v - shift_x_v, gy_v - shift_y_v) + spec.noise_floor_w
    grid_w = np.maximum(grid_w, 0.0)
    grid_w.flags.writeable = False
    return Surface(scan.name, grid_w, box_v, float(np.max(scan.power_w)))


def _evaluate(rbf: RBFInterpolator, x_v: np.ndarray, y_v: np.ndarray) -> np.ndarray:
    """Evaluate a normalised-coordinate RBF on volt arrays of any matching shape."""
    points = np.column_stack([x_v.ravel(), y_v.ravel()]) / DOMAIN_V
    return rbf(points).reshape(x_v.shape)


def _evaluate_unique(rbf: RBFInterpolator, x_v: np.ndarray, y_v: np.ndarray) -> np.ndarray:
    """:func:`_evaluate` at each distinct point once (clamped grids repeat the box edge)."""
    points_v = np.column_stack([x_v.ravel(), y_v.ravel()])
    unique_v, inverse = np.unique(points_v, axis=0, return_inverse=True)
    return rbf(unique_v / DOMAIN_V)[inverse.ravel()].reshape(x_v.shape)


def default_cache_dir() -> Path:
    """``$ALIGNTUNE_CACHE_DIR`` if set, else ``runs/cache`` under the current directory."""
    return Path(os.environ.get(CACHE_ENV_VAR) or Path("runs") / "cache")


def cache_key(scan: Scan, params: ReconstructionParams, spec: ScanSpec | None = None) -> str:
    """sha256 over the scan's arrays, the reconstruction parameters, the version and
    the truth source (``scan``, or ``generator`` with the spec's knobs)."""
    digest = hashlib.sha256(CACHE_VERSION.encode())
    digest.update(json.dumps(asdict(params), sort_keys=True).encode())
    truth = {"truth": "scan"} if spec is None else {
        "truth": "generator", "spec": spec.model_dump(mode="json")}
    digest.update(json.dumps(truth, sort_keys=True).encode())
    digest.update(scan.name.encode())
    for array in (scan.x_v, scan.y_v, scan.power_w):
        digest.update(np.ascontiguousarray(array, dtype="<f8").tobytes())
    return digest.hexdigest()


def _load_cached(path: Path, dataset: str) -> Surface | None:
    """Read a cached surface; ``None`` when missing, corrupt or the wrong shape."""
    try:
        with np.load(path, allow_pickle=False) as data:
            grid_w = np.array(data["grid_w"], dtype=float)
            box_v = tuple(float(v) for v in data["measured_box_v"])
            peak_w = float(data["measured_peak_w"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    if grid_w.shape != (DOMAIN_V + 1, DOMAIN_V + 1) or len(box_v) != 4:
        return None
    if not (np.isfinite(grid_w).all() and np.isfinite(box_v).all() and np.isfinite(peak_w)
            and grid_w.min() >= 0.0 and 0.0 <= grid_w.max() <= peak_w):
        return None  # a damaged or planted file: rebuilt, never trusted
    grid_w.flags.writeable = False
    return Surface(dataset, grid_w, box_v, peak_w)  # type: ignore[arg-type]


def _store(path: Path, surface: Surface) -> None:
    """Write a surface to ``path`` atomically (see :func:`algorithms.files.atomic_write`)."""
    atomic_write(path, lambda stream: np.savez(
        stream,
        grid_w=surface.grid_w,
        measured_box_v=np.asarray(surface.measured_box_v),
        measured_peak_w=np.asarray(surface.measured_peak_w),
    ))


def cached_surface(
    scan: Scan, params: ReconstructionParams | None = None, cache_dir: Path | str | None = None,
    spec: ScanSpec | None = None,
) -> Surface:
    """:func:`reconstruct` (or, given the generator's ``spec``, :func:`render_truth`)
    through the on-disk cache (a corrupt file is rebuilt)."""
    params = params or ReconstructionParams()
    directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = directory / f"surface_{cache_key(scan, params, spec)}.npz"
    surface = _load_cached(path, scan.name)
    if surface is None:
        surface = reconstruct(scan, **asdict(params)) if spec is None else render_truth(scan, spec)
        _store(path, surface)
    return surface
