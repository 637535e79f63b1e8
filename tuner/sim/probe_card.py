"""The simulated probe card: a :class:`~algorithms.stage.Stage` over a scenario.

The card separates truth from measurement (like BoTorch's ``evaluate_true`` plus
noise): :meth:`SimulatedStage.true_power_w` is the noise-free bilinear
interpolation of the scenario's 1 V ground-truth grid, used to judge success;
:meth:`SimulatedStage.measure` is what the aligner sees, the truth at the
current position plus optional seeded meter noise.

``true_power_w`` is the tuner's hot path (millions of calls per study), so it is
plain Python arithmetic on a nested list of floats: no per-call numpy overhead
(see ``bench/bench_stage.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from algorithms.errors import ConfigError, StageLimitError
from algorithms.motion import MotionModel
from algorithms.stage import RESOLUTION_V, STAGE_MAX_V, STAGE_MIN_V
from tuner.sim.physics import PhysicsConfig, PiezoCard, load_physics
from tuner.sim.scenarios import Scenario

#: Targets this far outside the travel range (V) are accepted and clamped.
BOUNDS_TOLERANCE_V = 1e-9


@dataclass(frozen=True)
class MeterNoise:
    """Gaussian power-meter noise.

    A reading is ``p + sigma * z`` with ``z ~ N(0, 1)`` and
    ``sigma = sqrt((relative * p)**2 + absolute_w**2)`` (independent
    proportional and additive parts), clipped at 0 W.

    Attributes:
        relative: standard deviation proportional to the true power (0.01 = 1 %).
        absolute_w: additive standard deviation in watts.
    """

    relative: float = 0.0
    absolute_w: float = 0.0

    def __post_init__(self) -> None:
        for name in ("relative", "absolute_w"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"MeterNoise.{name} must be finite and >= 0, got {value!r}")

    def sigma_w(self, power_w: float) -> float:
        """Standard deviation in watts of a reading of true power ``power_w``."""
        return math.hypot(self.relative * power_w, self.absolute_w)


_LOW_V = STAGE_MIN_V - BOUNDS_TOLERANCE_V
_HIGH_V = STAGE_MAX_V + BOUNDS_TOLERANCE_V
#: Standard normals drawn per block by the noise generator (fewer numpy calls).
_NORMALS_PER_BLOCK = 4096


def _limit_error(axis: str, value_v: float) -> StageLimitError:
    return StageLimitError(
        f"move target {axis}={value_v!r} V is outside the stage range "
        f"{STAGE_MIN_V}-{STAGE_MAX_V} V"
    )


def _quantise_v(value_v: float) -> float:
    """Round to the nearest multiple of the 1 nm resolution, kept inside the range."""
    quantised_v = round(value_v / RESOLUTION_V) * RESOLUTION_V
    if quantised_v < STAGE_MIN_V:
        return STAGE_MIN_V
    return STAGE_MAX_V if quantised_v > STAGE_MAX_V else quantised_v


class SimulatedStage:
    """The probe card over one scenario, as an aligner sees it.

    Starts at (0, 0) V. Targets are checked against 0-120 V (with a 1e-9 V
    tolerance) and quantised to the 1 nm (0.008 V) resolution.

    With ``physics`` (not ideal) the flexure does not land where it is told:
    :class:`tuner.sim.physics.PiezoCard` walks each move along the path of the
    regime's hysteresis strategy (``motion``) and returns the actual position;
    :meth:`measure` reads the power there (the coupling peak drifted by the
    card's clock), :attr:`position_v` stays the commanded position (what the
    trace records) and :attr:`actual_position_v` is where the flexure is. With
    ``physics`` None or ideal nothing of this runs: the stage is the paper's.

    Args:
        scenario: the window whose ground truth the stage reads.
        noise: meter noise added by :meth:`measure`; ``None`` for exact readings.
        seed: seed of the noise generator (used only when ``noise`` is set) and
            of the drift direction.
        physics: ``None``, ``"ideal"``, ``"realistic"``, a YAML path or a
            :class:`~tuner.sim.physics.PhysicsConfig`.
        motion: the regime's motion model; required with non-ideal physics.

    Attributes:
        bounds_v: ``(0.0, 120.0)`` V on both axes.
        scenario: the scenario.
        noise: the meter noise (or ``None``).
        moves: number of :meth:`move_to` calls that succeeded.
        measurements: number of :meth:`measure` calls.
    """

    def __init__(
        self,
        scenario: Scenario,
        noise: MeterNoise | None = None,
        seed: int = 0,
        physics: PhysicsConfig | str | None = None,
        motion: MotionModel | None = None,
    ) -> None:
        shape = np.shape(scenario.grid_w)
        if len(shape) != 2 or shape[0] < 2 or shape[1] < 2:
            raise ValueError(f"scenario grid must be 2-D, at least 2 x 2; got shape {shape}")
        self.bounds_v: tuple[float, float] = (STAGE_MIN_V, STAGE_MAX_V)
        self.scenario = scenario
        self.noise = noise
        self.moves = 0
        self.measurements = 0
        self._rows: list[list[float]] = scenario.grid_rows
        self._last_ix = shape[0] - 2
        self._last_iy = shape[1] - 2
        self._rng = np.random.default_rng(seed)
        self._normals: list[float] = []
        self._x_v = STAGE_MIN_V
        self._y_v = STAGE_MIN_V
        self.physics = load_physics(physics)
        self.card: PiezoCard | None = None
        if not self.physics.is_ideal:
            if motion is None:
                raise ConfigError(
                    f"physics {self.physics.name!r} needs the regime's motion model "
                    "(motion=regime.motion), got None"
                )
            self.card = PiezoCard(self.physics, motion, seed)
            # Instance attributes shadow the ideal methods: the ideal path is untouched.
            self.move_to = self._move_to_physical  # type: ignore[method-assign]
            self.measure = self._measure_physical  # type: ignore[method-assign]

    @property
    def position_v(self) -> tuple[float, float]:
        """Current commanded ``(x, y)`` in volts (quantised)."""
        return (self._x_v, self._y_v)

    @property
    def actual_position_v(self) -> tuple[float, float]:
        """Where the flexure really is, ``(x, y)`` V (the commanded position when ideal)."""
        return (self._x_v, self._y_v) if self.card is None else self.card.actual_v

    def true_power_at_actual_w(self) -> float:
        """Noise-free power in watts where the flexure really is (peak drift included)."""
        if self.card is None:
            return self.true_power_w(self._x_v, self._y_v)
        return self._power_at_actual_w()

    def _power_at_actual_w(self) -> float:
        x_v, y_v = self.card.actual_v  # type: ignore[union-attr]
        dx_v, dy_v = self.card.drift_v()  # type: ignore[union-attr]
        x_v = min(max(x_v - dx_v, 0.0), self._last_ix + 1.0)
        y_v = min(max(y_v - dy_v, 0.0), self._last_iy + 1.0)
        return self.true_power_w(x_v, y_v)

    def _move_to_physical(self, x_v: float, y_v: float) -> None:
        SimulatedStage.move_to(self, x_v, y_v)
        self.card.move(self._x_v, self._y_v)  # type: ignore[union-attr]

    def _measure_physical(self) -> float:
        self.measurements += 1
        power_w = self._power_at_actual_w()
        if self.noise is None:
            return power_w
        if not self._normals:
            self._normals = self._rng.standard_normal(_NORMALS_PER_BLOCK).tolist()
        noisy_w = power_w + self.noise.sigma_w(power_w) * self._normals.pop()
        return noisy_w if noisy_w > 0.0 else 0.0

    def move_to(self, x_v: float, y_v: float) -> None:
        """Move to ``(x_v, y_v)`` V, quantised to the 1 nm resolution.

        Raises:
            StageLimitError: a coordinate is NaN or outside 0-120 V (the stage
                does not move).
        """
        if not _LOW_V <= x_v <= _HIGH_V:  # also catches NaN
            raise _limit_error("x", x_v)
        if not _LOW_V <= y_v <= _HIGH_V:
            raise _limit_error("y", y_v)
        self._x_v = _quantise_v(float(x_v))
        self._y_v = _quantise_v(float(y_v))
        self.moves += 1

    def true_power_w(self, x_v: float, y_v: float) -> float:
        """Noise-free power in watts at local ``(x_v, y_v)`` V (bilinear, 1 V grid).

        Raises:
            ValueError: a coordinate is NaN or outside the grid.
        """
        if not (0.0 <= x_v <= self._last_ix + 1 and 0.0 <= y_v <= self._last_iy + 1):
            raise ValueError(
                f"ground truth queried at ({x_v!r}, {y_v!r}) V; expected 0-{self._last_ix + 1} V "
                f"in x and 0-{self._last_iy + 1} V in y"
            )
        ix = int(x_v)
        iy = int(y_v)
        if ix > self._last_ix:
            ix = self._last_ix
        if iy > self._last_iy:
            iy = self._last_iy
        fx = x_v - ix
        fy = y_v - iy
        row0 = self._rows[ix]
        row1 = self._rows[ix + 1]
        low_w = row0[iy] + (row0[iy + 1] - row0[iy]) * fy
        high_w = row1[iy] + (row1[iy + 1] - row1[iy]) * fy
        return low_w + (high_w - low_w) * fx

    def measure(self) -> float:
        """Power in watts the meter reads at the current position (truth + noise, >= 0)."""
        self.measurements += 1
        power_w = self.true_power_w(self._x_v, self._y_v)
        if self.noise is None:
            return power_w
        if not self._normals:
            self._normals = self._rng.standard_normal(_NORMALS_PER_BLOCK).tolist()
        noisy_w = power_w + self.noise.sigma_w(power_w) * self._normals.pop()
        return noisy_w if noisy_w > 0.0 else 0.0
