"""The seeded synthetic scan generator and the bundled scans it draws.

The generator models a loopback measurement through two grating couplers on a
4 V raster (paper section 3.2, the Ref-Coarse scan). Its knobs are physical
(:class:`ScanSpec`), and the eight bundled scans in ``tuner/data`` are
:data:`BUNDLED_SPECS` drawn with fixed seeds; ``python -m tuner.sim.synthetic``
regenerates them byte for byte.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from algorithms.stage import STAGE_MAX_V, STAGE_MIN_V, VOLTS_PER_UM
from tuner.sim.scans import Scan, bundled_scans_dir, write_scan

#: One component of the input/output coupler offset, in volts.
OffsetV = Annotated[float, Field(ge=-30.0, le=30.0)]


class SecondaryLobe(BaseModel):
    """A second, weaker coupling maximum added to the main loopback peak.

    Attributes:
        amplitude_rel: lobe peak power relative to ``peak_power_w``.
        dx_v, dy_v: lobe centre relative to the main peak, in volts.
        radius_v: 1/e^2 intensity radius of the lobe, in volts.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    amplitude_rel: float = Field(0.3, gt=0.0, le=2.0)
    dx_v: float = Field(-40.0, ge=-240.0, le=240.0)
    dy_v: float = Field(30.0, ge=-240.0, le=240.0)
    radius_v: float = Field(15.0, gt=0.0, le=240.0)


class ScanSpec(BaseModel):
    """Physical knobs of one synthetic loopback scan (scan coordinates, V).

    Power is ``P_peak * eta(r - d/2) * eta(r + d/2) * ripple + lobe`` plus
    meter noise and a dark floor, where ``eta`` is one grating coupler's
    Gaussian overlap ``exp(-2 |r|^2 / w^2)`` (elliptic, rotated, skewed along
    the grating) and ``d`` is ``io_offset_v``. The two couplers sit ``d/2``
    either side of the peak, so the loopback maximum stays at the peak
    (exactly so when ``asymmetry`` is 0).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(min_length=1, description="Dataset name (CSV stem).")
    mfd_um: float = Field(
        12.0, ge=5.0, le=20.0, description="Mode-field diameter in um (GCs: 10-15)."
    )
    ellipticity: float = Field(
        1.0, ge=1.0, le=4.0, description="Ratio of the along- to across-grating radius."
    )
    rotation_deg: float = Field(
        0.0, ge=-180.0, le=180.0, description="Grating axis angle from +x, degrees."
    )
    peak_x_v: float = Field(60.0, ge=-60.0, le=180.0, description="Peak X in V.")
    peak_y_v: float = Field(60.0, ge=-60.0, le=180.0, description="Peak Y in V.")
    io_offset_v: tuple[OffsetV, OffsetV] = Field(
        (0.0, 0.0), description="Output minus input coupler position (dx, dy), V."
    )
    peak_power_w: float = Field(
        4e-5, gt=0.0, le=1e-3, description="Loopback peak power in W (1e-5 - 1e-4)."
    )
    asymmetry: float = Field(
        0.0, ge=0.0, lt=0.9,
        description="Skew along the grating: radius x(1+a) ahead, x(1-a) behind.",
    )
    ripple_depth: float = Field(
        0.0, ge=0.0, lt=1.0, description="Fabry-Perot peak-to-trough depth (fraction)."
    )
    ripple_period_v: float = Field(20.0, gt=0.0, description="Ripple period in V.")
    ripple_angle_deg: float = Field(
        0.0, ge=-180.0, le=180.0, description="Ripple wave-vector angle from +x."
    )
    ripple_phase_deg: float = Field(
        0.0, ge=-360.0, le=360.0, description="Ripple phase at the peak, degrees."
    )
    secondary_lobe: SecondaryLobe | None = None
    noise_floor_w: float = Field(1e-9, ge=0.0, description="Mean dark floor in W.")
    floor_noise_rel: float = Field(
        0.5, ge=0.0, le=1.0, description="Log-normal sigma of the dark floor."
    )
    meter_noise_rel: float = Field(
        0.005, ge=0.0, le=0.5, description="Relative Gaussian noise of the meter."
    )

    @property
    def field_radius_v(self) -> float:
        """Geometric-mean 1/e^2 field radius ``w = MFD / 2`` in volts."""
        return 0.5 * self.mfd_um * VOLTS_PER_UM


def _spec(name: str, **knobs: object) -> ScanSpec:
    return ScanSpec(name=name, **knobs)


#: The eight bundled scans: five realistic, three hard (06-08).
#: Var-Grad's fixed gain k / P0 is Newton-like for a field radius near 45 V
#: (MFD ~11 um); short-period or deep ripple and scan noise add curvature to the
#: Gaussian's and make it oscillate, so they are kept moderate on most scans.
BUNDLED_SPECS: tuple[ScanSpec, ...] = (
    # Near-round peak close to the centre, faint ripple: the easy baseline.
    _spec("scan_01", mfd_um=11.0, ellipticity=1.1, rotation_deg=10.0,
          peak_x_v=62.0, peak_y_v=57.0, io_offset_v=(2.0, -1.0),
          peak_power_w=4.2e-5, asymmetry=0.10, ripple_depth=0.03,
          ripple_period_v=18.0, ripple_angle_deg=20.0),
    # Mildly elliptic, peak up-left, weak far lobe.
    _spec("scan_02", mfd_um=12.5, ellipticity=1.12, rotation_deg=-25.0,
          peak_x_v=48.0, peak_y_v=70.0, io_offset_v=(-3.0, 2.0),
          peak_power_w=3.1e-5, asymmetry=0.10, ripple_depth=0.02,
          ripple_period_v=22.0, ripple_angle_deg=-30.0, ripple_phase_deg=40.0,
          secondary_lobe=SecondaryLobe(amplitude_rel=0.08, dx_v=-45.0, dy_v=10.0,
                                       radius_v=15.0)),
    # Wider mode (MFD 13 um), peak right of centre, skewed.
    _spec("scan_03", mfd_um=13.0, ellipticity=1.05, rotation_deg=35.0,
          peak_x_v=75.0, peak_y_v=52.0, io_offset_v=(1.5, 3.0),
          peak_power_w=6.5e-5, asymmetry=0.10, ripple_depth=0.04,
          ripple_period_v=25.0, ripple_angle_deg=80.0),
    # Weak, noisier loopback: 15 uW peak, 0.6 % meter noise.
    _spec("scan_04", mfd_um=12.0, ellipticity=1.05, rotation_deg=0.0,
          peak_x_v=56.0, peak_y_v=64.0, io_offset_v=(0.0, 2.0),
          peak_power_w=1.5e-5, asymmetry=0.05, ripple_depth=0.02,
          ripple_period_v=24.0, noise_floor_w=5e-10, meter_noise_rel=0.006),
    # Peak low-left, elliptic at 60 degrees, noticeable ripple.
    _spec("scan_05", mfd_um=13.0, ellipticity=1.08, rotation_deg=60.0,
          peak_x_v=40.0, peak_y_v=44.0, io_offset_v=(-2.0, -2.0),
          peak_power_w=2.4e-5, asymmetry=0.10, ripple_depth=0.03,
          ripple_period_v=20.0, ripple_angle_deg=45.0, ripple_phase_deg=-60.0),
    # HARD for the cross scan: elongated, skewed ridge at 45 degrees, off-centre:
    # a sweep along y = const finds the ridge, not its top.
    _spec("scan_06", mfd_um=11.0, ellipticity=1.3, rotation_deg=45.0,
          peak_x_v=80.0, peak_y_v=40.0, io_offset_v=(4.0, -3.0),
          peak_power_w=5.0e-5, asymmetry=0.20, ripple_depth=0.05,
          ripple_period_v=18.0, ripple_angle_deg=-45.0),
    # HARD for hill climbing: a strong secondary lobe (55 %) and 12 % short-period
    # ripple: local maxima that trap gradient ascent.
    _spec("scan_07", mfd_um=11.5, ellipticity=1.2, rotation_deg=-15.0,
          peak_x_v=70.0, peak_y_v=76.0, io_offset_v=(3.0, 1.0),
          peak_power_w=3.6e-5, asymmetry=0.15, ripple_depth=0.12,
          ripple_period_v=16.0, ripple_angle_deg=0.0, ripple_phase_deg=90.0,
          secondary_lobe=SecondaryLobe(amplitude_rel=0.55, dx_v=-42.0, dy_v=-34.0,
                                       radius_v=17.0)),
    # HARD for both: rotated, skewed ellipse in the upper left, oblique ripple,
    # a lobe off to the right and a large input/output offset.
    _spec("scan_08", mfd_um=12.5, ellipticity=1.25, rotation_deg=-50.0,
          peak_x_v=40.0, peak_y_v=82.0, io_offset_v=(7.0, 5.0),
          peak_power_w=2.0e-5, asymmetry=0.15, ripple_depth=0.06,
          ripple_period_v=24.0, ripple_angle_deg=30.0,
          secondary_lobe=SecondaryLobe(amplitude_rel=0.30, dx_v=55.0, dy_v=-5.0,
                                       radius_v=18.0),
          noise_floor_w=2e-9, meter_noise_rel=0.006),
)


#: Seed of ``BUNDLED_SPECS[i]`` is ``BUNDLED_SEED + i``.
BUNDLED_SEED = 20250


#: Raster pitch of the bundled scans in volts (31 x 31 points over 0-120 V).
BUNDLED_STEP_V = 4.0


#: Significant digits kept of each generated power value (meter resolution);
#: makes the bundled bytes independent of last-ulp differences in ``exp``.
POWER_DIGITS = 10


def raster_v(step_v: float) -> tuple[np.ndarray, np.ndarray]:
    """Row-major raster (y outer, x inner) over the stage range at ``step_v``."""
    span_v = STAGE_MAX_V - STAGE_MIN_V
    count = round(span_v / step_v)
    if step_v <= 0 or not math.isclose(count * step_v, span_v):
        raise ValueError(
            f"step_v={step_v!r} V does not divide the {span_v:g} V stage range"
        )
    axis_v = STAGE_MIN_V + step_v * np.arange(count + 1)
    y_v, x_v = np.meshgrid(axis_v, axis_v, indexing="ij")
    return x_v.ravel(), y_v.ravel()


def _coupler_overlap(spec: ScanSpec, du_v: np.ndarray, dv_v: np.ndarray) -> np.ndarray:
    """One grating coupler's overlap ``exp(-2 (u^2/wu^2 + v^2/wv^2))``.

    ``u`` runs along the grating: its radius is ``wu (1 + a)`` ahead of the
    centre and ``wu (1 - a)`` behind it (a skewed profile, ``a`` = asymmetry).
    """
    w_v = spec.field_radius_v
    wu_v = w_v * math.sqrt(spec.ellipticity)
    wv_v = w_v / math.sqrt(spec.ellipticity)
    side = np.where(du_v >= 0.0, 1.0 + spec.asymmetry, 1.0 - spec.asymmetry)
    return np.exp(-2.0 * ((du_v / (wu_v * side)) ** 2 + (dv_v / wv_v) ** 2))


def _rotate(spec: ScanSpec, dx_v: np.ndarray, dy_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    theta = math.radians(spec.rotation_deg)
    c, s = math.cos(theta), math.sin(theta)
    return c * dx_v + s * dy_v, -s * dx_v + c * dy_v


def _loopback(spec: ScanSpec, dx_v: np.ndarray, dy_v: np.ndarray) -> np.ndarray:
    """``eta_in * eta_out`` at ``(dx_v, dy_v)`` from the peak, couplers ``d/2`` apart."""
    half_x_v, half_y_v = 0.5 * spec.io_offset_v[0], 0.5 * spec.io_offset_v[1]
    eta_in = _coupler_overlap(spec, *_rotate(spec, dx_v + half_x_v, dy_v + half_y_v))
    eta_out = _coupler_overlap(spec, *_rotate(spec, dx_v - half_x_v, dy_v - half_y_v))
    return eta_in * eta_out


def _ripple(spec: ScanSpec, dx_v: np.ndarray, dy_v: np.ndarray) -> np.ndarray:
    """Fabry-Perot factor between ``1 - depth`` and 1 (1 at the peak for phase 0)."""
    alpha = math.radians(spec.ripple_angle_deg)
    distance_v = math.cos(alpha) * dx_v + math.sin(alpha) * dy_v
    phase = 2.0 * math.pi * distance_v / spec.ripple_period_v
    phase = phase + math.radians(spec.ripple_phase_deg)
    return 1.0 - 0.5 * spec.ripple_depth * (1.0 - np.cos(phase))


def clean_power_w(spec: ScanSpec, x_v: np.ndarray, y_v: np.ndarray) -> np.ndarray:
    """Noise-free loopback power of ``spec`` at ``(x_v, y_v)`` volts, in watts.

    The main term is normalised to ``peak_power_w`` at the peak position.
    """
    dx_v = np.asarray(x_v, dtype=float) - spec.peak_x_v
    dy_v = np.asarray(y_v, dtype=float) - spec.peak_y_v
    norm = float(_loopback(spec, np.zeros(1), np.zeros(1))[0])
    relative = _loopback(spec, dx_v, dy_v) / norm * _ripple(spec, dx_v, dy_v)
    lobe = spec.secondary_lobe
    if lobe is not None:
        r2_v2 = (dx_v - lobe.dx_v) ** 2 + (dy_v - lobe.dy_v) ** 2
        relative = relative + lobe.amplitude_rel * np.exp(-2.0 * r2_v2 / lobe.radius_v**2)
    return spec.peak_power_w * relative


def round_sig(values: np.ndarray, digits: int) -> np.ndarray:
    return np.array([float(f"{v:.{digits}g}") for v in values.tolist()])


def generate_scan(
    spec: ScanSpec, seed: int, name: str | None = None, step_v: float = 4.0
) -> Scan:
    """Draw one synthetic raster scan.

    Args:
        spec: the physical knobs.
        seed: seed of the meter and dark-floor noise.
        name: dataset name; ``spec.name`` when ``None``.
        step_v: raster pitch in volts (4 V gives 31 x 31 = 961 points).

    Returns:
        A row-major raster over 0-120 V with non-negative power in watts,
        rounded to :data:`POWER_DIGITS` significant digits.
    """
    x_v, y_v = raster_v(step_v)
    rng = np.random.default_rng(seed)
    meter = 1.0 + spec.meter_noise_rel * rng.standard_normal(x_v.size)
    sigma = spec.floor_noise_rel
    dark = spec.noise_floor_w * np.exp(sigma * rng.standard_normal(x_v.size) - 0.5 * sigma**2)
    power_w = np.maximum(clean_power_w(spec, x_v, y_v) * meter + dark, 0.0)
    return Scan(
        name=spec.name if name is None else name,
        x_v=x_v,
        y_v=y_v,
        power_w=round_sig(power_w, POWER_DIGITS),
    )


def bundled_scans() -> list[Scan]:
    """Generate the eight bundled scans in memory (what the CSVs hold)."""
    return [
        generate_scan(spec, seed=BUNDLED_SEED + i, step_v=BUNDLED_STEP_V)
        for i, spec in enumerate(BUNDLED_SPECS)
    ]


def write_bundled_scans(directory: str | Path | None = None) -> list[Path]:
    """Regenerate the bundled scan CSVs deterministically.

    Args:
        directory: target folder; :func:`bundled_scans_dir` when ``None``.

    Returns:
        The written paths, in :data:`BUNDLED_SPECS` order.
    """
    folder = bundled_scans_dir() if directory is None else Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for scan in bundled_scans():
        path = folder / f"{scan.name}.csv"
        write_scan(scan, path)
        paths.append(path)
    return paths


def main() -> None:
    """Regenerate the bundled scans (``python -m tuner.sim.synthetic``)."""
    for path in write_bundled_scans():
        print(path)


if __name__ == "__main__":
    main()
