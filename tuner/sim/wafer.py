"""A simulated wafer: a die map, a probe order and a seeded wafer-level field.

The dies of one wafer share one design (a grating coupler drawn from the scan
world's ``grating`` family, :mod:`tuner.sim.world`); each die varies its peak
power, mode-field diameter and ellipticity, and its optimum sits at the
recipe's nominal position displaced by the wafer-level field (:class:`WaferField`).

Field (micrometres at the fiber; x8 V/um on the stage), with the reasoning
behind each default of :class:`WaferParams`:

- **offset** ``N(0, 2 um)`` per axis: wafer placement after the prober's
  optical alignment (repeatability 1-2 um) plus the recipe's teach error.
- **rotation** ``N(0, 20 urad)``: theta residual after alignment
  (10-50 urad); 20 urad over a 150 mm radius is 3 um at the edge.
- **scale** ``N(0, 5 ppm)`` per axis: stepping-pitch calibration and the
  wafer's thermal expansion against the chuck's (Si 2.6 ppm/K); 5 ppm is
  0.75 um at the edge.
- **bow and tilt**: a height ``z = bow (r / R)^2 + tilt . (x, y)`` with
  ``bow ~ N(0, 8 um)`` (a chucked wafer's residual bow) and tilt
  ``N(0, 10 urad)`` per axis (chuck planarity, 1.5 um at the edge); a
  grating coupler emits about 8 deg off normal, so a height change ``dz``
  moves the lateral optimum along the grating (x) by ``tan(8 deg) dz``
  (0.14 dz: about 1 um at the edge).
- **drift** 0.5 um/hour in a seeded direction: thermal drift of card and
  chuck (0.1-1 um/hour); probe time is ``order * die_period_s`` with 20 s a
  die (index, alignment, test), so a 200-die wafer drifts about 0.6 um.
- **scatter** ``N(0, 0.5 um)`` per axis and die: stepping repeatability of
  the stage and die-to-die placement.

The total stays well inside the 15 um window: its standard deviation at the
edge is about 3.5 um (28 V) per axis, and each displacement is clipped to
``max_shift_um`` (5.5 um = 44 V), so the optimum stays at least 16 V from the
window's edges around the nominal (60, 60) V.

Ground truth: each die's noise-free loopback (:func:`tuner.sim.world.world_power_w`
of its spec) on the 1 V grid of the 120 V window, plus the design's dark
floor, as :mod:`tuner.sim.array_card` does (milliseconds a die; no RBF).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from algorithms.stage import VOLTS_PER_UM
from tuner.sim.probe_card import MeterNoise
from tuner.sim.scenarios import WINDOW_V, Scenario
from tuner.sim.world import FAMILIES, WorldSpec, world_power_w


class WaferParams(BaseModel):
    """The wafer, its die map and its field (defaults and reasons: module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    diameter_mm: float = Field(300.0, gt=0.0, le=450.0, description="Wafer diameter (mm).")
    die_w_mm: float = Field(17.0, gt=0.5, description="Die width (mm), x.")
    die_h_mm: float = Field(17.0, gt=0.5, description="Die height (mm), y.")
    edge_exclusion_mm: float = Field(3.0, ge=0.0, description="Unusable rim (mm).")
    order: str = Field("serpentine", pattern="^(serpentine|raster)$",
                       description="Probe order: serpentine (rows alternate) or raster.")
    nominal_x_v: float = Field(60.0, ge=20.0, le=100.0, description="Recipe optimum X (V).")
    nominal_y_v: float = Field(60.0, ge=20.0, le=100.0, description="Recipe optimum Y (V).")
    offset_um: float = Field(2.0, ge=0.0, description="Sigma of the wafer offset per axis (um).")
    rotation_urad: float = Field(20.0, ge=0.0, description="Sigma of the rotation residual.")
    scale_ppm: float = Field(5.0, ge=0.0, description="Sigma of the scale error per axis (ppm).")
    bow_um: float = Field(8.0, ge=0.0, description="Sigma of the centre-to-edge bow (um).")
    tilt_urad: float = Field(10.0, ge=0.0, description="Sigma of the chuck tilt per axis.")
    lateral_per_height: float = Field(
        0.14, ge=0.0, le=1.0, description="Lateral optimum shift (x) per um of height: tan 8 deg."
    )
    drift_um_per_h: float = Field(0.5, ge=0.0, description="Thermal drift speed (um/hour).")
    die_period_s: float = Field(20.0, gt=0.0, description="Probe time per die (s).")
    scatter_um: float = Field(0.5, ge=0.0, description="Sigma of the die scatter per axis (um).")
    max_shift_um: float = Field(5.5, gt=0.0, le=7.0, description="Clip of each displacement.")
    mfd_sigma_um: float = Field(0.2, ge=0.0, description="Die-to-die sigma of the MFD (um).")
    ellipticity_sigma: float = Field(0.02, ge=0.0, description="Sigma of the ellipticity.")
    power_sigma_rel: float = Field(0.1, ge=0.0, le=1.0,
                                   description="Log-normal sigma of the peak power.")
    meter_noise: bool = Field(True, description="Stage meter noise from the design's spec.")


@dataclass(frozen=True)
class Die:
    """One die: grid position, centre on the wafer and place in the probe order.

    Attributes:
        index: die number in map order (row-major from the top-left).
        col: column index (x).
        row: row index (y, 0 at the top).
        x_mm: centre X from the wafer centre (mm).
        y_mm: centre Y from the wafer centre (mm).
        order: position in the probe order (0 first).
    """

    index: int
    col: int
    row: int
    x_mm: float
    y_mm: float
    order: int


def die_map(params: WaferParams = WaferParams()) -> list[Die]:
    """Every die wholly inside the usable disc, in probe order.

    The grid is aligned with the wafer centre on a die corner; rows run from the
    top (largest y); ``serpentine`` reverses every other row.
    """
    radius = 0.5 * params.diameter_mm - params.edge_exclusion_mm
    w, h = params.die_w_mm, params.die_h_mm
    nx, ny = math.ceil(radius / w), math.ceil(radius / h)
    cells = []
    for row, j in enumerate(range(ny - 1, -ny - 1, -1)):
        for col, i in enumerate(range(-nx, nx)):
            corners = [(x, y) for x in (i * w, (i + 1) * w) for y in (j * h, (j + 1) * h)]
            if all(math.hypot(x, y) <= radius for x, y in corners):
                cells.append((row, col, (i + 0.5) * w, (j + 0.5) * h))
    top, left = min(c[0] for c in cells), min(c[1] for c in cells)
    cells = [(r - top, c - left, x, y) for r, c, x, y in cells]
    index = {(r, c): k for k, (r, c, _, _) in enumerate(cells)}
    rows = sorted({r for r, *_ in cells})
    ordered = []
    for k, r in enumerate(rows):
        line = sorted((c for rr, c, *_ in cells if rr == r), reverse=(
            params.order == "serpentine" and k % 2 == 1))
        ordered += [(r, c) for c in line]
    order = {rc: n for n, rc in enumerate(ordered)}
    dies = [Die(index[(r, c)], c, r, x, y, order[(r, c)]) for r, c, x, y in cells]
    return sorted(dies, key=lambda d: d.order)


@dataclass(frozen=True)
class WaferField:
    """One wafer's field: where each die's optimum is, relative to the nominal (um).

    Attributes:
        offset_um: ``(dx, dy)`` offset.
        rotation_rad: rotation residual.
        scale: ``(sx, sy)`` relative scale errors.
        bow_um: centre-to-edge height of the bow.
        tilt_rad: ``(tx, ty)`` chuck tilt.
        drift_um_per_h: ``(vx, vy)`` drift velocity.
        radius_mm: usable radius (mm) the bow is normalised by.
        lateral_per_height: x shift per um of height.
    """

    offset_um: tuple[float, float]
    rotation_rad: float
    scale: tuple[float, float]
    bow_um: float
    tilt_rad: tuple[float, float]
    drift_um_per_h: tuple[float, float]
    radius_mm: float
    lateral_per_height: float

    def height_um(self, x_mm: float, y_mm: float) -> float:
        """Surface height (um) of the bow and tilt at ``(x_mm, y_mm)``."""
        r2 = (x_mm * x_mm + y_mm * y_mm) / (self.radius_mm * self.radius_mm)
        return self.bow_um * r2 + 1e3 * (self.tilt_rad[0] * x_mm + self.tilt_rad[1] * y_mm)

    def shift_um(self, x_mm: float, y_mm: float, time_h: float) -> tuple[float, float]:
        """Displacement (um) of the optimum of a die at ``(x_mm, y_mm)`` probed at ``time_h``."""
        th, (sx, sy) = self.rotation_rad, self.scale
        dx = self.offset_um[0] + 1e3 * (sx * x_mm - th * y_mm)
        dy = self.offset_um[1] + 1e3 * (th * x_mm + sy * y_mm)
        dx += self.lateral_per_height * self.height_um(x_mm, y_mm)
        return (dx + self.drift_um_per_h[0] * time_h, dy + self.drift_um_per_h[1] * time_h)


def sample_field(params: WaferParams, rng: np.random.Generator) -> WaferField:
    """Draw one wafer's field from ``params``' distributions."""
    angle = rng.uniform(-math.pi, math.pi)
    return WaferField(
        offset_um=tuple(float(v) for v in rng.normal(0.0, params.offset_um, 2)),
        rotation_rad=float(rng.normal(0.0, params.rotation_urad * 1e-6)),
        scale=tuple(float(v) for v in rng.normal(0.0, params.scale_ppm * 1e-6, 2)),
        bow_um=float(rng.normal(0.0, params.bow_um)),
        tilt_rad=tuple(float(v) for v in rng.normal(0.0, params.tilt_urad * 1e-6, 2)),
        drift_um_per_h=(params.drift_um_per_h * math.cos(angle),
                        params.drift_um_per_h * math.sin(angle)),
        radius_mm=0.5 * params.diameter_mm - params.edge_exclusion_mm,
        lateral_per_height=params.lateral_per_height,
    )


def design_spec(seed: int) -> WorldSpec:
    """The campaign's design: one draw of the scan world's ``grating`` family."""
    return FAMILIES["grating"].sample(np.random.default_rng([seed, 0, 7]), name=f"gc_s{seed}")


@dataclass(frozen=True)
class WaferDie:
    """One die of a simulated wafer, ready to run.

    Attributes:
        die: its place on the map and in the probe order.
        time_h: probe time (hours from the wafer's first die).
        optimum_v: ``(x, y)`` of its optimum in the window (V).
        spec: its world spec (the design with this die's variation).
        noise: the stage's meter noise (or ``None``).
    """

    die: Die
    time_h: float
    optimum_v: tuple[float, float]
    spec: WorldSpec
    noise: MeterNoise | None

    def scenario(self) -> Scenario:
        """The die's 120 V window on the 1 V grid (cached per spec)."""
        return _die_scenario(self.spec, f"d{self.die.index:03d}")


@lru_cache(maxsize=512)
def _die_scenario(spec: WorldSpec, die_id: str) -> Scenario:
    axis = np.arange(WINDOW_V + 1, dtype=float)
    x_v, y_v = np.meshgrid(axis, axis, indexing="ij")
    grid_w = world_power_w(spec, x_v, y_v) + spec.noise_floor_w
    grid_w.flags.writeable = False
    ix, iy = np.unravel_index(int(np.argmax(grid_w)), grid_w.shape)
    return Scenario(f"{spec.name}_{die_id}", spec.name, 0, 0, grid_w,
                    float(grid_w[ix, iy]), float(ix), float(iy))


def make_wafer(
    seed: int, wafer: int, params: WaferParams = WaferParams(), dies: int | None = None
) -> list[WaferDie]:
    """The dies of wafer ``wafer`` of campaign ``seed``, in probe order.

    The design depends on ``seed`` only (one design a campaign); the field and
    the die variation on ``(seed, wafer)``. ``dies`` keeps the first ``dies``
    of the probe order (all by default).
    """
    design = design_spec(seed)
    rng = np.random.default_rng([seed, wafer, 11])
    field = sample_field(params, rng)
    chosen = die_map(params)[:dies]
    scatter = rng.normal(0.0, params.scatter_um, (len(chosen), 2))
    mfd = rng.normal(design.mfd_um, params.mfd_sigma_um, len(chosen))
    ellipticity = rng.normal(design.ellipticity, params.ellipticity_sigma, len(chosen))
    power = design.peak_power_w * np.exp(rng.normal(0.0, params.power_sigma_rel, len(chosen)))
    noise = MeterNoise(design.meter_noise_rel, design.noise_floor_w * design.floor_noise_rel) \
        if params.meter_noise else None
    out = []
    for k, die in enumerate(chosen):
        time_h = die.order * params.die_period_s / 3600.0
        dx, dy = field.shift_um(die.x_mm, die.y_mm, time_h)
        dx, dy = dx + scatter[k, 0], dy + scatter[k, 1]
        length = math.hypot(dx, dy)
        if length > params.max_shift_um:
            dx, dy = dx * params.max_shift_um / length, dy * params.max_shift_um / length
        x_v = params.nominal_x_v + VOLTS_PER_UM * dx
        y_v = params.nominal_y_v + VOLTS_PER_UM * dy
        spec = design.model_copy(update={
            "name": f"{design.name}_w{wafer}",
            "peak_x_v": float(x_v), "peak_y_v": float(y_v),
            "mfd_um": float(np.clip(mfd[k], 2.0, 20.0)),
            "ellipticity": float(np.clip(ellipticity[k], 1.0, 4.0)),
            "peak_power_w": float(min(power[k], 1e-3)),
        })
        out.append(WaferDie(die, time_h, (float(x_v), float(y_v)), spec, noise))
    return out
