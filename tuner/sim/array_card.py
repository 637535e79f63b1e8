"""The simulated fiber-array card: N channels, a placed die, a multichannel meter.

Design (one choice, stated): every channel's coupling landscape is the scan
world's noise-free loopback model, :func:`tuner.scans.clean_power_w` of a
:class:`~tuner.scans.ScanSpec`, evaluated on a 1 V grid (plus the spec's dark
floor). This is the truth the generated scans sample and the RBF reconstruction
approximates, without the reconstruction's cost (an RBF per channel per die
would take seconds; a die here takes milliseconds and is cached in-process).
A die takes one of the bundled designs (:data:`tuner.scans.BUNDLED_SPECS`:
ellipticity, grating angle, skew, ripple, secondary lobes) for all its
couplers, and each channel varies it (:class:`ArrayDieSpec`): its own peak
power, mode-field diameter and fibre-core position error.

Placement: the die's couplers are centred at a seeded ``(peak_x_v, peak_y_v)``
(uniform in ``peak_range_v``) and rotated by a seeded ``die_rotation_rad``
(uniform in +-``max_rotation_mrad``). Channel ``k`` at actuators
``(x, y1, y2)`` sees its landscape at
``(x, (y1 + y2) / 2 + u_k * (tilt - die_rotation) * 8 V/um)``
(:func:`algorithms.array_stage.channel_displacements_v`; the few-mrad rotation
of each coupler's own landscape is neglected). Ideal physics: positions are
exact (quantised to 1 nm), each actuator 0-120 V; timing is the motion model's
(a reset when any actuator lowers in the H regimes).

Readings: ``loopback="per_channel"`` returns one reading per fibre;
``"pairs"`` returns one per loopback pair ``(a, b)`` (light in at ``a``, out at
``b``): with each landscape ``P_k = P0_k eta_k^2``, the pair reads
``sqrt(P_a P_b) = sqrt(P0_a P0_b) eta_a eta_b``; its lateral position is the
pair's mean ``u``. Optional seeded meter noise is
:class:`tuner.sim.probe_card.MeterNoise` applied to every reading.

Ground truth (cached per die, :class:`ArrayTruth`): each reading's own maximum
over every reachable pose, and the pose maximising the worst reading relative
to its own maximum, by a dense pose search (2 V in x and y, 4 V in
``d = y2 - y1``) refined by Nelder-Mead. ``min_accuracy`` at a pose is the
minimum over readings of power / own maximum; ``uniformity_db`` is
``10 log10(max / min)`` of the readings' true powers there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.optimize import minimize

from algorithms.array_stage import ArrayGeometry, channel_u_um, feasible_pose_d
from algorithms.errors import StageLimitError
from algorithms.stage import RESOLUTION_V, STAGE_MAX_V, STAGE_MIN_V
from tuner.sim.probe_card import BOUNDS_TOLERANCE_V, MeterNoise
from tuner.sim.scenarios import Scenario
from tuner.sim.synthetic import BUNDLED_SPECS, clean_power_w

#: Channel-frame Y range (V) of a generated landscape. A fibre with |u_k| <= baseline / 2
#: stays within the actuators' 0-120 V whatever the tilt; the die rotation (<= 8 mrad)
#: adds at most |u_k| * 8 mrad * 8 V/um, 32 V on a 1000 um baseline: 80 V covers it.
GRID_Y_RANGE_V = (-80, 200)
_NORMALS_PER_BLOCK = 4096


class ArrayDieSpec(BaseModel):
    """Knobs of the simulated array and of how dies vary (defaults: 8 channels, +-5 mrad)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    channels: int = Field(8, ge=1, le=64, description="Fibres in the array.")
    pitch_um: float = Field(127.0, gt=0.0, description="Fibre pitch (um).")
    baseline_um: float = Field(1000.0, gt=0.0, description="Y1-Y2 actuator distance (um).")
    loopback: Literal["per_channel", "pairs"] = Field(
        "per_channel", description="One reading per fibre, or one per loopback pair."
    )
    pairs: tuple[tuple[int, int], ...] | None = Field(
        None, description="Loopback pairs (fibre indices); None: (0, 1), (2, 3), ..."
    )
    max_rotation_mrad: float = Field(5.0, ge=0.0, le=8.0, description="Die rotation range (+-).")
    peak_range_v: tuple[float, float] = Field(
        (35.0, 85.0), description="Range (V) of the die's coupler centre, both axes."
    )
    designs: tuple[int, ...] = Field(
        tuple(range(len(BUNDLED_SPECS))), description="Indices of BUNDLED_SPECS to draw from."
    )
    power_spread_rel: float = Field(0.1, ge=0.0, lt=1.0, description="Per-channel peak +-.")
    mfd_spread_um: float = Field(0.3, ge=0.0, le=3.0, description="Per-channel MFD +- (um).")
    core_jitter_um: float = Field(0.2, ge=0.0, le=2.0, description="Core position +- (um).")

    @model_validator(mode="after")
    def _geometry_fits(self) -> ArrayDieSpec:
        span_um = (self.channels - 1) * self.pitch_um
        if span_um > self.baseline_um:
            raise ValueError(
                f"the array spans {span_um:g} um, wider than baseline_um={self.baseline_um:g}; "
                "expected the Y1/Y2 actuators at or beyond the outer fibres"
            )
        for pair in self.pairs or ():
            if len(pair) != 2 or pair[0] == pair[1] or not all(
                0 <= i < self.channels for i in pair
            ):
                raise ValueError(
                    f"loopback pair {pair} is not two distinct fibres in 0-{self.channels - 1}"
                )
        return self


@dataclass(frozen=True, eq=False)
class ChannelLandscape:
    """One fibre's ground truth on a 1 V grid: ``grid_w[ix, iy]`` at ``origin + (ix, iy)`` V."""

    grid_w: np.ndarray
    origin_v: tuple[float, float]

    @cached_property
    def rows(self) -> list[list[float]]:
        return np.asarray(self.grid_w, dtype=float).tolist()

    def power_w(self, x_v: float, y_v: float) -> float:
        """Bilinear power (W) at channel-frame ``(x_v, y_v)``; as SimulatedStage's formula."""
        gx = x_v - self.origin_v[0]
        gy = y_v - self.origin_v[1]
        last_ix = self.grid_w.shape[0] - 2
        last_iy = self.grid_w.shape[1] - 2
        if not (0.0 <= gx <= last_ix + 1 and 0.0 <= gy <= last_iy + 1):
            raise ValueError(
                f"channel truth queried at ({x_v!r}, {y_v!r}) V, outside its grid "
                f"from {self.origin_v} V of shape {self.grid_w.shape}"
            )
        ix = min(int(gx), last_ix)
        iy = min(int(gy), last_iy)
        fx = gx - ix
        fy = gy - iy
        row0 = self.rows[ix]
        row1 = self.rows[ix + 1]
        low_w = row0[iy] + (row0[iy + 1] - row0[iy]) * fy
        high_w = row1[iy] + (row1[iy + 1] - row1[iy]) * fy
        return low_w + (high_w - low_w) * fx

    def powers_w(self, x_v: np.ndarray, y_v: np.ndarray) -> np.ndarray:
        """Vectorised bilinear power (W); points outside the grid clamp to its edge."""
        grid = self.grid_w
        gx = np.clip(np.asarray(x_v, float) - self.origin_v[0], 0.0, grid.shape[0] - 1)
        gy = np.clip(np.asarray(y_v, float) - self.origin_v[1], 0.0, grid.shape[1] - 1)
        ix = np.minimum(gx.astype(int), grid.shape[0] - 2)
        iy = np.minimum(gy.astype(int), grid.shape[1] - 2)
        fx, fy = gx - ix, gy - iy
        low = grid[ix, iy] + (grid[ix, iy + 1] - grid[ix, iy]) * fy
        high = grid[ix + 1, iy] + (grid[ix + 1, iy + 1] - grid[ix + 1, iy]) * fy
        return low + (high - low) * fx


@dataclass(frozen=True)
class ArrayTruth:
    """Ground truth of one die (see the module docstring).

    Attributes:
        own_max_w: each reading's maximum over every reachable pose (W).
        best_pose_v: ``(x_v, y_v, d_v)`` maximising the worst relative reading.
        best_min_accuracy: the worst reading / own maximum at that pose.
        best_uniformity_db: ``10 log10(max / min)`` of the readings there.
    """

    own_max_w: tuple[float, ...]
    best_pose_v: tuple[float, float, float]
    best_min_accuracy: float
    best_uniformity_db: float


@dataclass(frozen=True, eq=False)
class ArrayDie:
    """One placed die under the array: landscapes, geometry, placement.

    Attributes:
        die_id: a name (``die_0007`` or the scenario's id).
        landscapes: one per fibre.
        fibre_u_um: lateral position (um) of each fibre.
        baseline_um: Y1-Y2 actuator distance (um).
        die_rotation_rad: rotation error of the die.
        pairs: loopback pairs (fibre indices), or None for one reading per fibre.
        design: name of the coupler design (bundled spec), or the scenario's dataset.
        centre_v: the die's coupler centre (V), before per-channel jitter.
    """

    die_id: str
    landscapes: tuple[ChannelLandscape, ...]
    fibre_u_um: tuple[float, ...]
    baseline_um: float
    die_rotation_rad: float = 0.0
    pairs: tuple[tuple[int, int], ...] | None = None
    design: str = ""
    centre_v: tuple[float, float] = (60.0, 60.0)

    @cached_property
    def geometry(self) -> ArrayGeometry:
        """Lateral position of each reading (pairs: their mean) and the lever."""
        u = self.fibre_u_um
        if self.pairs is None:
            return ArrayGeometry(tuple(u), self.baseline_um)
        return ArrayGeometry(tuple(0.5 * (u[a] + u[b]) for a, b in self.pairs), self.baseline_um)

    def fibre_ys_v(self, y1_v: float, y2_v: float) -> list[float]:
        """Each fibre's channel-frame Y (V) at actuators ``y1_v, y2_v``."""
        y_v = 0.5 * (y1_v + y2_v)
        d_v = y2_v - y1_v
        vpu = self.geometry.volts_per_um
        rot = self.die_rotation_rad
        return [y_v + (u / self.baseline_um) * d_v - u * rot * vpu for u in self.fibre_u_um]

    def readings_w(self, x_v: float, y1_v: float, y2_v: float) -> list[float]:
        """Noise-free readings (W) at actuators ``(x_v, y1_v, y2_v)``."""
        fibres = [
            land.power_w(x_v, y) for land, y in zip(self.landscapes, self.fibre_ys_v(y1_v, y2_v))
        ]
        if self.pairs is None:
            return fibres
        return [math.sqrt(fibres[a] * fibres[b]) for a, b in self.pairs]

    def readings_at_poses_w(self, poses_v: np.ndarray) -> np.ndarray:
        """``(m, R)`` readings at ``(m, 3)`` poses ``(x_v, y_v, d_v)`` (vectorised)."""
        poses_v = np.asarray(poses_v, float).reshape(-1, 3)
        x_v, y_v, d_v = poses_v.T
        vpu = self.geometry.volts_per_um
        fibres = np.column_stack([
            land.powers_w(x_v, y_v + (u / self.baseline_um) * d_v - u * self.die_rotation_rad * vpu)
            for land, u in zip(self.landscapes, self.fibre_u_um)
        ])
        if self.pairs is None:
            return fibres
        return np.column_stack([np.sqrt(fibres[:, a] * fibres[:, b]) for a, b in self.pairs])

    @cached_property
    def truth(self) -> ArrayTruth:
        """Own maxima and the best worst-reading pose (dense search + Nelder-Mead)."""
        return _truth(self)

    def score(self, x_v: float, y1_v: float, y2_v: float) -> dict[str, float]:
        """``min_accuracy``, ``uniformity_db`` and per-reading accuracy at a final position."""
        powers = np.asarray(self.readings_w(x_v, y1_v, y2_v))
        accuracy = powers / np.asarray(self.truth.own_max_w)
        return {
            "min_accuracy": float(accuracy.min()),
            "uniformity_db": _uniformity_db(powers),
            "accuracies": accuracy.tolist(),
            "powers_w": powers.tolist(),
        }


def _uniformity_db(powers_w: np.ndarray) -> float:
    low, high = float(np.min(powers_w)), float(np.max(powers_w))
    return 10.0 * math.log10(high / low) if low > 0 else math.inf


def _feasible_poses(step_xy_v: float, step_d_v: float) -> np.ndarray:
    axis = np.arange(STAGE_MIN_V, STAGE_MAX_V + 1e-9, step_xy_v)
    d_axis = np.arange(-STAGE_MAX_V, STAGE_MAX_V + 1e-9, step_d_v)
    x, y, d = np.meshgrid(axis, axis, d_axis, indexing="ij")
    ok = (y - 0.5 * np.abs(d) >= STAGE_MIN_V) & (y + 0.5 * np.abs(d) <= STAGE_MAX_V)
    return np.column_stack([x[ok], y[ok], d[ok]])


@lru_cache(maxsize=2)
def _pose_grid(step_xy_v: float, step_d_v: float) -> np.ndarray:
    return _feasible_poses(step_xy_v, step_d_v)


def _refine(die: ArrayDie, objective, start_v: np.ndarray) -> tuple[np.ndarray, float]:
    """Nelder-Mead on a feasibility-clamped pose; returns (pose, objective) maximised."""
    bounds = (STAGE_MIN_V, STAGE_MAX_V)

    def negative(pose: np.ndarray) -> float:
        clamped = np.asarray(feasible_pose_d(*pose, bounds))
        return -objective(die.readings_at_poses_w(clamped)[0])

    result = minimize(
        negative, start_v, method="Nelder-Mead",
        options={"xatol": 1e-3, "fatol": 1e-12, "initial_simplex": start_v + np.vstack(
            [np.zeros(3), np.diag([1.5, 1.5, 3.0])])},
    )
    pose = np.asarray(feasible_pose_d(*result.x, bounds))
    return pose, -float(result.fun)


def _truth(die: ArrayDie) -> ArrayTruth:
    poses = _pose_grid(2.0, 4.0)
    readings = die.readings_at_poses_w(poses)
    own = readings.max(axis=0)
    for r in range(readings.shape[1]):
        start = poses[int(np.argmax(readings[:, r]))]
        _, value = _refine(die, lambda p, r=r: float(p[r]), start)
        own[r] = max(own[r], value)
    relative = (readings / own).min(axis=1)
    best_pose, best_value = poses[int(np.argmax(relative))], float(relative.max())
    for index in np.argsort(relative)[-3:]:
        pose, value = _refine(die, lambda p: float((p / own).min()), poses[index])
        if value > best_value:
            best_pose, best_value = pose, value
    best_powers = die.readings_at_poses_w(best_pose)[0]
    return ArrayTruth(
        own_max_w=tuple(float(v) for v in own),
        best_pose_v=tuple(float(v) for v in best_pose),
        best_min_accuracy=best_value,
        best_uniformity_db=_uniformity_db(best_powers),
    )


@lru_cache(maxsize=256)
def make_die(seed: int, spec: ArrayDieSpec = ArrayDieSpec()) -> ArrayDie:
    """The seeded die ``seed`` of ``spec`` (cached in-process).

    Draws, in order: the design (one of ``spec.designs``), the coupler centre
    (uniform in ``peak_range_v`` per axis), the die rotation (uniform in
    +-``max_rotation_mrad``), then per fibre: peak power
    ``x (1 +- power_spread_rel)``, MFD ``+- mfd_spread_um``, core offset
    ``+- core_jitter_um`` per axis (all uniform).
    """
    rng = np.random.default_rng([seed, 18])
    design = BUNDLED_SPECS[spec.designs[int(rng.integers(len(spec.designs)))]]
    centre = rng.uniform(*spec.peak_range_v, size=2)
    rotation_rad = float(rng.uniform(-1.0, 1.0)) * spec.max_rotation_mrad * 1e-3
    xs = np.arange(STAGE_MIN_V, STAGE_MAX_V + 1.0)
    ys = np.arange(GRID_Y_RANGE_V[0], GRID_Y_RANGE_V[1] + 1.0)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    vpu = 8.0
    landscapes = []
    for _ in range(spec.channels):
        power = design.peak_power_w * (1.0 + spec.power_spread_rel * rng.uniform(-1, 1))
        mfd = float(np.clip(design.mfd_um + spec.mfd_spread_um * rng.uniform(-1, 1), 5.0, 20.0))
        jitter = spec.core_jitter_um * vpu * rng.uniform(-1, 1, size=2)
        channel_spec = design.model_copy(update={
            "peak_x_v": float(centre[0] + jitter[0]), "peak_y_v": float(centre[1] + jitter[1]),
            "peak_power_w": power, "mfd_um": mfd,
        })
        grid = clean_power_w(channel_spec, gx, gy) + design.noise_floor_w
        grid.flags.writeable = False
        landscapes.append(ChannelLandscape(grid, (STAGE_MIN_V, float(GRID_Y_RANGE_V[0]))))
    pairs = None
    if spec.loopback == "pairs":
        pairs = spec.pairs or tuple((k, k + 1) for k in range(0, spec.channels - 1, 2))
    return ArrayDie(
        die_id=f"die_{seed:04d}",
        landscapes=tuple(landscapes),
        fibre_u_um=channel_u_um(spec.channels, spec.pitch_um),
        baseline_um=spec.baseline_um,
        die_rotation_rad=rotation_rad,
        pairs=pairs,
        design=design.name,
        centre_v=(float(centre[0]), float(centre[1])),
    )


def die_from_scenario(scenario: Scenario, baseline_um: float = 1000.0) -> ArrayDie:
    """A one-fibre die whose landscape is ``scenario``'s grid (no rotation).

    Driven through :class:`~algorithms.array_stage.ChannelView` it is the
    single-channel card: same truth, same quantisation, same noise stream.
    """
    return ArrayDie(
        die_id=scenario.scenario_id,
        landscapes=(ChannelLandscape(scenario.grid_w, (0.0, 0.0)),),
        fibre_u_um=(0.0,),
        baseline_um=baseline_um,
        design=scenario.dataset,
    )


def _quantise_v(value_v: float) -> float:
    quantised_v = round(value_v / RESOLUTION_V) * RESOLUTION_V
    return min(max(quantised_v, STAGE_MIN_V), STAGE_MAX_V)


class SimulatedArrayStage:
    """The array card over one die, as an array aligner sees it (an ArrayStage).

    Starts at (0, 0, 0) V; each actuator 0-120 V (1e-9 V tolerance), quantised
    to 1 nm. :meth:`measure` returns every reading at once (truth + noise, >= 0).

    Args:
        die: the placed die.
        noise: meter noise per reading; ``None`` for exact readings.
        seed: seed of the noise generator.
    """

    def __init__(self, die: ArrayDie, noise: MeterNoise | None = None, seed: int = 0) -> None:
        self.die = die
        self.bounds_v: tuple[float, float] = (STAGE_MIN_V, STAGE_MAX_V)
        self.geometry = die.geometry
        self.channels = die.geometry.channels
        self.noise = noise
        self.moves = 0
        self.measurements = 0
        self._rng = np.random.default_rng(seed)
        self._normals: list[float] = []
        self._position_v = (STAGE_MIN_V, STAGE_MIN_V, STAGE_MIN_V)

    @property
    def position_v(self) -> tuple[float, float, float]:
        return self._position_v

    def move_to(self, x_v: float, y1_v: float, y2_v: float) -> None:
        low, high = STAGE_MIN_V - BOUNDS_TOLERANCE_V, STAGE_MAX_V + BOUNDS_TOLERANCE_V
        for axis, value in (("x", x_v), ("y1", y1_v), ("y2", y2_v)):
            if not low <= value <= high:  # also catches NaN
                raise StageLimitError(
                    f"move target {axis}={value!r} V is outside the actuator range "
                    f"{STAGE_MIN_V}-{STAGE_MAX_V} V"
                )
        self._position_v = (_quantise_v(float(x_v)), _quantise_v(float(y1_v)),
                            _quantise_v(float(y2_v)))
        self.moves += 1

    def true_powers_w(self, x_v: float, y1_v: float, y2_v: float) -> list[float]:
        """Noise-free readings (W) at actuators ``(x_v, y1_v, y2_v)``."""
        return self.die.readings_w(x_v, y1_v, y2_v)

    def measure(self) -> tuple[float, ...]:
        """Every reading (W) at the current position, one meter step."""
        self.measurements += 1
        powers = self.die.readings_w(*self._position_v)
        if self.noise is None:
            return tuple(powers)
        noisy = []
        for power_w in powers:
            if not self._normals:
                self._normals = self._rng.standard_normal(_NORMALS_PER_BLOCK).tolist()
            value = power_w + self.noise.sigma_w(power_w) * self._normals.pop()
            noisy.append(value if value > 0.0 else 0.0)
        return tuple(noisy)
