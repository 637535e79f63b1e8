"""The scan world: a seeded, documented distribution of the dies a test floor meets.

Each :class:`Family` names one kind of die, documents its parameter ranges (and
why) and claims one property its scans have (``tests/tuner/sim/test_world.py``
measures each claim on the written rasters). A family's :meth:`Family.sample`
draws a :class:`WorldSpec`: a :class:`tuner.scans.ScanSpec` (the bundled
generator's physics, unchanged) plus what it lacks: edge-coupler mode sizes
below 5 um and an LP11-like higher-order mode term.

Units: the stage drives 8 V per um (:data:`algorithms.stage.VOLTS_PER_UM`), so a
mode-field diameter (MFD) of ``m`` um is ``8 m`` V and one coupler's 1/e^2 field
radius is ``w = 4 m`` V. A loopback through two couplers is the product of two
overlaps ``exp(-2 r^2 / w^2)``: a Gaussian of 1/e^2 radius ``w / sqrt(2)`` and
full width at half maximum ``FWHM = sqrt(ln 2) w = 0.4163 x MFD`` (in V with the
MFD in V). Ellipticity, skew and the coupler offset leave the area-equivalent
FWHM unchanged.

Every family draws the bench's nuisances alike: meter noise 0.3-3 % (log-uniform,
median 0.95 %), a dark floor of 0.5-2 nW (log-normal sigma 0.3-0.7), peak
power 10-100 uW (log-uniform), coupler offset +-5 V per axis, rotation of the
grating axis -180..180 degrees, and the peak at 30-90 V per axis (the benchmark's
nine windows per scan then put it anywhere, edges included).

Generation is reproducible per ``(seed, index)``: scan ``i`` of a world draws its
spec from ``default_rng([seed, i, 0])`` and its noise with the seed stored in the
manifest, so the first ``k`` scans of a world of ``n`` are the world of ``k``.
``write_world`` (:mod:`tuner.sim.world_files`) writes 31 x 31 rasters at 4 V (watts)
like the bundled CSVs and
``manifest.yaml`` (YAML, so that ``--scans DIR`` does not read it as a scan).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from algorithms.stage import VOLTS_PER_UM
from tuner.errors import WorldError
from tuner.sim.scans import Scan
from tuner.sim.synthetic import (
    BUNDLED_STEP_V,
    POWER_DIGITS,
    ScanSpec,
    SecondaryLobe,
    clean_power_w,
    raster_v,
    round_sig,
)

#: Bump when a family's sampler changes (written into every manifest).
WORLD_VERSION = "world-v1"
MANIFEST_NAME = "manifest.yaml"
#: FWHM of a loopback peak over its MFD, both in the same unit: ``sqrt(ln 2) / 2``.
FWHM_PER_MFD = math.sqrt(math.log(2.0)) / 2.0


class HigherOrderMode(BaseModel):
    """An LP11-like mode term added to the fundamental loopback.

    Relative power is ``(1 - fraction) * fundamental + fraction * T1`` with
    ``T1 = e * (2 u^2 / r^2) * exp(-2 (u^2 + v^2) / r^2)``, ``u`` along the mode's
    axis, ``r = w / sqrt(2)`` the loopback's 1/e^2 radius; ``T1`` peaks at 1 at
    ``u = +-r / sqrt(2)``. Above ``fraction = 1 / (1 + e) = 0.269`` the centre is a
    saddle between two maxima at ``u = +-r sqrt(s / 2)``, ``s = 1 - (1 - f) / (f e)``.

    Attributes:
        fraction: share of the power in the LP11-like term (0-1).
        axis_deg: angle of the mode's lobe axis from +x, degrees.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    fraction: float = Field(0.5, ge=0.0, le=1.0)
    axis_deg: float = Field(0.0, ge=-180.0, le=180.0)

    def lobe_offset_v(self, radius_v: float) -> float:
        """Distance in V of each maximum from the centre (0 without a saddle)."""
        f = self.fraction
        s = 1.0 - (1.0 - f) / (f * math.e) if f > 0 else 0.0
        return radius_v * math.sqrt(max(s, 0.0) / 2.0)


class WorldSpec(ScanSpec):
    """A :class:`~tuner.scans.ScanSpec` with the physics the bundled generator lacks.

    Attributes:
        family: the :class:`Family` that drew it (``"bundled"`` for the eight).
        mfd_um: as ScanSpec's, but down to 2 um (edge couplers: 2.5-5 um).
        higher_order: an LP11-like mode term, or None.
    """

    family: str = "custom"
    mfd_um: float = Field(12.0, ge=2.0, le=20.0, description="Mode-field diameter in um.")
    higher_order: HigherOrderMode | None = None

    @property
    def loopback_radius_v(self) -> float:
        """1/e^2 radius of the loopback peak in V (``w / sqrt(2)``)."""
        return self.field_radius_v / math.sqrt(2.0)

    @property
    def fwhm_v(self) -> float:
        """Area-equivalent FWHM of the (fundamental) loopback peak in V."""
        return FWHM_PER_MFD * self.mfd_um * VOLTS_PER_UM


def world_power_w(spec: ScanSpec, x_v: np.ndarray, y_v: np.ndarray) -> np.ndarray:
    """Noise-free power of ``spec`` at ``(x_v, y_v)`` V, in W (ScanSpec's plus the mode term)."""
    base_w = clean_power_w(spec, x_v, y_v)
    mode = getattr(spec, "higher_order", None)
    if mode is None or mode.fraction == 0.0:
        return base_w
    r_v = spec.field_radius_v / math.sqrt(2.0)
    dx_v = np.asarray(x_v, dtype=float) - spec.peak_x_v
    dy_v = np.asarray(y_v, dtype=float) - spec.peak_y_v
    a = math.radians(mode.axis_deg)
    u_v = math.cos(a) * dx_v + math.sin(a) * dy_v
    t1 = math.e * (2.0 * u_v**2 / r_v**2) * np.exp(-2.0 * (dx_v**2 + dy_v**2) / r_v**2)
    return (1.0 - mode.fraction) * base_w + mode.fraction * spec.peak_power_w * t1


def generate_world_scan(spec: ScanSpec, seed: int, step_v: float = BUNDLED_STEP_V) -> Scan:
    """Draw one raster exactly as :func:`tuner.scans.generate_scan` does, with the mode term.

    The noise draws (meter first, then the dark floor) and the rounding are
    generate_scan's, so a spec without a mode term gives its bytes.
    """
    x_v, y_v = raster_v(step_v)
    rng = np.random.default_rng(seed)
    meter = 1.0 + spec.meter_noise_rel * rng.standard_normal(x_v.size)
    sigma = spec.floor_noise_rel
    dark = spec.noise_floor_w * np.exp(sigma * rng.standard_normal(x_v.size) - 0.5 * sigma**2)
    power_w = np.maximum(world_power_w(spec, x_v, y_v) * meter + dark, 0.0)
    return Scan(spec.name, x_v, y_v, round_sig(power_w, POWER_DIGITS))


# ---- families


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(math.exp(rng.uniform(math.log(low), math.log(high))))


def _common(rng: np.random.Generator) -> dict[str, Any]:
    """The nuisances every family shares (module docstring); a grating coupler's shape."""
    return {
        "mfd_um": float(rng.uniform(8.0, 15.0)),
        "ellipticity": float(rng.uniform(1.0, 1.3)),
        "rotation_deg": float(rng.uniform(-180.0, 180.0)),
        "peak_x_v": float(rng.uniform(30.0, 90.0)),
        "peak_y_v": float(rng.uniform(30.0, 90.0)),
        "io_offset_v": (float(rng.uniform(-5.0, 5.0)), float(rng.uniform(-5.0, 5.0))),
        "peak_power_w": _log_uniform(rng, 1e-5, 1e-4),
        "asymmetry": float(rng.uniform(0.0, 0.15)),
        "ripple_depth": float(rng.uniform(0.0, 0.05)),
        "ripple_period_v": float(rng.uniform(15.0, 30.0)),
        "ripple_angle_deg": float(rng.uniform(-180.0, 180.0)),
        "ripple_phase_deg": float(rng.uniform(-180.0, 180.0)),
        "noise_floor_w": _log_uniform(rng, 5e-10, 2e-9),
        "floor_noise_rel": float(rng.uniform(0.3, 0.7)),
        "meter_noise_rel": _log_uniform(rng, 0.003, 0.03),
    }


@dataclass(frozen=True)
class Family:
    """One kind of die: a name, what it claims, and its sampler.

    Attributes:
        name: the family's name (manifest, ``--families``, ``--holdout-families``).
        claim: the property every scan of the family has (tested).
        draw: ``draw(rng, knobs)`` edits the common knobs in place (module docstring).
        doc: the ranges and why (the drawing function's docstring).
    """

    name: str
    claim: str
    draw: Callable[[np.random.Generator, dict[str, Any]], None]

    @property
    def doc(self) -> str:
        return (self.draw.__doc__ or "").strip()

    def sample(self, rng: np.random.Generator, name: str | None = None) -> WorldSpec:
        """Draw one spec of this family (named ``name``, default the family's name)."""
        knobs = _common(rng)
        self.draw(rng, knobs)
        return WorldSpec(name=name or self.name, family=self.name, **knobs)


def _grating(rng: np.random.Generator, knobs: dict[str, Any]) -> None:
    """Grating couplers: MFD 8-15 um (64-120 V; FWHM 27-50 V), ellipticity 1-1.3, skew 0-0.15.

    A standard SMF-28 mode is 9-10 um at 1310-1550 nm; grating couplers are
    designed to match it, with apodised or focusing gratings from 8 to 15 um.
    Faint ripple (0-5 %, 15-30 V period), no second lobe: the well-behaved die.
    """


def _edge(rng: np.random.Generator, knobs: dict[str, Any]) -> None:
    """Edge couplers: MFD 2.5-5 um (20-40 V; FWHM 8.3-16.7 V), ellipticity 1-1.5, no skew.

    Lensed fibres and inverse-taper spot-size converters give 2.5-5 um spots: a
    peak only 2-4 raster points wide, whose 95 % region is a disk of 1.1-2.3 V
    radius. Facet reflections add a faint ripple (0-3 %); there is no grating,
    so no skew.
    """
    knobs.update(mfd_um=float(rng.uniform(2.5, 5.0)), ellipticity=float(rng.uniform(1.0, 1.5)),
                 asymmetry=0.0, ripple_depth=float(rng.uniform(0.0, 0.03)))


def _elliptic(rng: np.random.Generator, knobs: dict[str, Any]) -> None:
    """Elliptic modes: ellipticity 1.3-2 (radius ratio along/across) at any rotation, skew <= 0.1.

    Focusing and non-apodised gratings, or a fibre array tilted off its design
    angle, stretch the coupled spot along the grating; a ratio of 2 at 45 degrees
    is the cross scan's worst case (its axis sweeps miss the ridge's top).
    """
    knobs.update(ellipticity=float(rng.uniform(1.3, 2.0)),
                 asymmetry=float(rng.uniform(0.0, 0.1)))


def _two_lobe(rng: np.random.Generator, knobs: dict[str, Any]) -> None:
    """Two lobes: a second maximum of 40-90 % of the main one, 1.6-2.2 loopback radii away.

    A neighbouring coupler of the array, a second grating order or a back-side
    reflection couples a second, weaker maximum; its 1/e^2 radius is 0.5-0.9 of
    the main peak's and its centre lies inside the raster (6-114 V), so both
    maxima are in the scan and a hill climber started near the lobe stays there.
    """
    radius_v = 0.5 * knobs["mfd_um"] * VOLTS_PER_UM / math.sqrt(2.0)
    distance_v = float(rng.uniform(1.6, 2.2)) * radius_v
    for _ in range(1000):  # a random angle that keeps the lobe inside, when one exists
        angle = float(rng.uniform(-math.pi, math.pi))
        dx_v, dy_v = distance_v * math.cos(angle), distance_v * math.sin(angle)
        if 6.0 <= knobs["peak_x_v"] + dx_v <= 114.0 and 6.0 <= knobs["peak_y_v"] + dy_v <= 114.0:
            break
    else:
        dx_v, dy_v = _lobe_toward_farthest_corner_v(
            knobs["peak_x_v"], knobs["peak_y_v"], distance_v)
    knobs["secondary_lobe"] = SecondaryLobe(
        amplitude_rel=float(rng.uniform(0.4, 0.9)), dx_v=dx_v, dy_v=dy_v,
        radius_v=float(rng.uniform(0.5, 0.9)) * radius_v,
    )
    knobs.update(ellipticity=float(rng.uniform(1.0, 1.15)), ripple_depth=0.0)


def _lobe_toward_farthest_corner_v(
    peak_x_v: float, peak_y_v: float, distance_v: float,
) -> tuple[float, float]:
    """The lobe's offset (V) toward the farthest corner of the 6-114 V box, shortened to fit.

    A wide mode (MFD 15 um: 42 V radius, so up to 93 V away) near the centre has no
    direction that keeps its lobe inside; the farthest corner is at least 76 V away
    (the peak lies in 30-90 V), so the shortened lobe still sits >= 1.77 radii off.
    """
    corner_x_v = 6.0 if peak_x_v > 60.0 else 114.0
    corner_y_v = 6.0 if peak_y_v > 60.0 else 114.0
    reach_v = math.hypot(corner_x_v - peak_x_v, corner_y_v - peak_y_v)
    scale = min(distance_v, 0.98 * reach_v) / reach_v
    return scale * (corner_x_v - peak_x_v), scale * (corner_y_v - peak_y_v)


def _higher_order(rng: np.random.Generator, knobs: dict[str, Any]) -> None:
    """Higher-order mode: 45-80 % of the power in an LP11-like term along any axis.

    A few-mode section (a multimode taper, or a fibre used below its cut-off
    wavelength) couples an offset fibre into LP11, whose overlap grows as
    offset^2 before it decays: two maxima 1.05-1.6 loopback radii apart with a
    saddle of 55-20 % of the power at the fundamental's centre. Round-ish mode
    (ellipticity 1-1.15, skew <= 0.1, ripple <= 3 %) so the two lobes are the story.
    """
    knobs.update(ellipticity=float(rng.uniform(1.0, 1.15)),
                 asymmetry=float(rng.uniform(0.0, 0.1)),
                 ripple_depth=float(rng.uniform(0.0, 0.03)))
    knobs["higher_order"] = HigherOrderMode(
        fraction=float(rng.uniform(0.45, 0.8)), axis_deg=float(rng.uniform(-180.0, 180.0))
    )


def _fringes(rng: np.random.Generator, knobs: dict[str, Any]) -> None:
    """Fabry-Perot fringes: depth 10-40 % peak to trough, period 12-30 V (1.5-3.75 um), any angle.

    Reflections between the fibre facet, the cladding and the substrate make a
    cavity whose fringes scale the coupled power by ``1 - depth (1 - cos) / 2``;
    12 V is three raster points per period, the shortest a 4 V scan resolves.
    Skew <= 0.1 and no lobe, so the fringes are the story.
    """
    knobs.update(ripple_depth=float(rng.uniform(0.1, 0.4)),
                 ripple_period_v=float(rng.uniform(12.0, 30.0)),
                 asymmetry=float(rng.uniform(0.0, 0.1)))


def _skew(rng: np.random.Generator, knobs: dict[str, Any]) -> None:
    """Grating asymmetry: skew 0.25-0.6, coupler offset <= 2 V.

    A uniform (non-apodised) grating radiates an exponentially decaying beam:
    the coupled power falls slowly ahead of the peak and fast behind it. The
    half-maximum distances along the grating are in the ratio ``(1 + a) / (1 - a)``
    (1.7-4), so a symmetric search centres itself off the peak.
    """
    knobs.update(asymmetry=float(rng.uniform(0.25, 0.6)),
                 io_offset_v=(float(rng.uniform(-2.0, 2.0)), float(rng.uniform(-2.0, 2.0))))


def _near_edge(rng: np.random.Generator, knobs: dict[str, Any]) -> None:
    """Peak near the raster's edge: 6 V outside to 10 V inside one edge (a corner 1 time in 4).

    A die placed off its nominal position, or a wafer-map offset, puts the peak
    at the edge of the 0-120 V (15 um) range or just beyond it, where the scan
    sees only the peak's flank and the stage limit cuts every search.
    """
    def edge_coordinate() -> float:
        inside_v = float(rng.uniform(-6.0, 10.0))
        return inside_v if rng.random() < 0.5 else 120.0 - inside_v

    corner = rng.random() < 0.25
    axis = "peak_x_v" if rng.random() < 0.5 else "peak_y_v"
    knobs[axis] = edge_coordinate()
    if corner:
        knobs["peak_y_v" if axis == "peak_x_v" else "peak_x_v"] = edge_coordinate()


def _dim(rng: np.random.Generator, knobs: dict[str, Any]) -> None:
    """Dim dies: peak power 3-30 x the mean dark floor (about 1.5-60 nW, 5-15 dB).

    A broken waveguide, a contaminated coupler or a die at the wafer's rim
    couples little light: the peak stands only a few times above the meter's
    dark floor, whose log-normal spread (sigma 0.3-0.7) dominates the flanks.
    """
    knobs["peak_power_w"] = _log_uniform(rng, 3.0, 30.0) * knobs["noise_floor_w"]


FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family("grating", "FWHM = 0.4163 x MFD (27-50 V); one maximum above 30 %", _grating),
        Family("edge", "FWHM = 0.4163 x MFD (8.3-16.7 V)", _edge),
        Family("elliptic", "principal-width ratio 1.3-2, major axis at the rotation", _elliptic),
        Family("two_lobe", "two maxima above 30 %, at the peak and at the lobe", _two_lobe),
        Family("higher_order", "two equal maxima around a saddle at the centre", _higher_order),
        Family("fringes", "a log-power fringe of the spec's period and depth", _fringes),
        Family("skew", "curvature ahead/behind along the grating gives (1+a)/(1-a)", _skew),
        Family("near_edge", "the raster's maximum within 18 V of an edge", _near_edge),
        Family("dim", "measured maximum 3-40 x the mean dark floor", _dim),
    )
}


def resolve_families(families: Sequence[str] | None) -> list[Family]:
    """The named families in the given order (all of :data:`FAMILIES` for None).

    Raises:
        WorldError: an unknown or repeated name, or an empty list.
    """
    names = list(FAMILIES) if families is None else [str(f).strip() for f in families]
    unknown = [n for n in names if n not in FAMILIES]
    if unknown:
        raise WorldError(f"unknown scan families {unknown}; expected some of {sorted(FAMILIES)}")
    if not names or len(set(names)) != len(names):
        raise WorldError(f"families {names}; expected a non-empty list without repeats")
    return [FAMILIES[n] for n in names]


# ---- worlds


def noise_seed(seed: int, index: int) -> int:
    """The noise seed of scan ``index`` of world ``seed`` (a 32-bit integer)."""
    return int(np.random.SeedSequence([seed, index, 1]).generate_state(1)[0])


def scan_name(family: str, seed: int, index: int) -> str:
    """Dataset name of scan ``index`` of world ``seed``: ``f"{family}_s{seed}_{index:03d}"``."""
    return f"{family}_s{seed}_{index:03d}"


def spec_params(spec: ScanSpec) -> dict[str, Any]:
    """The spec's knobs as plain YAML/JSON data (``WorldSpec.model_validate`` rebuilds it)."""
    return spec.model_dump(mode="json")


def generate_world(
    n: int, seed: int, families: Sequence[str] | None = None
) -> list[tuple[Scan, dict[str, Any]]]:
    """Draw ``n`` scans, families in turn (scan ``i`` is of family ``i mod len(families)``).

    Args:
        n: number of scans (>= 1).
        seed: world seed (>= 0).
        families: family names (default: all of :data:`FAMILIES`, in that order).

    Returns:
        ``(scan, row)`` pairs; ``row`` holds ``file, dataset, family, index,
        noise_seed`` and ``params`` (the spec's knobs).
    """
    if not (isinstance(n, int) and n >= 1):
        raise WorldError(f"n={n!r} scans; expected an integer >= 1")
    if not (isinstance(seed, int) and seed >= 0):
        raise WorldError(f"seed={seed!r}; expected an integer >= 0")
    chosen = resolve_families(families)
    world = []
    for index in range(n):
        family = chosen[index % len(chosen)]
        name = scan_name(family.name, seed, index)
        spec = family.sample(np.random.default_rng([seed, index, 0]), name)
        scan = generate_world_scan(spec, noise_seed(seed, index))
        row = {"file": f"{name}.csv", "dataset": name, "family": family.name,
               "index": index, "noise_seed": noise_seed(seed, index),
               "params": spec_params(spec)}
        world.append((scan, row))
    return world
