"""Piezo physics of the simulated card: P-I hysteresis, its inverse, creep and drift.

The paper's card is open loop (section 2.4): each piezo axis follows a
Prandtl-Ishlinskii (P-I) hysteresis that the controller linearises with an
inverse model, and a drift table corrects the creep after a step. This module
models one axis as the flexure really moves, and the controller's view of it.

**Play operator** (mechanical backlash of half-width ``r`` V): the output ``z``
follows the input ``v`` only once it is pushed, ``z <- max(v - r, min(v + r, z))``.
After a monotone excursion of ``2 r`` the operator forgets its history
(``z = v - r`` rising, ``v + r`` falling): the *wipe-out* the approach strategy uses.

**P-I model**: ``y = sum_i w_i (z_i - r_i)`` over play operators with thresholds
``0 = r_0 < r_1 < ...`` and weights ``w_i > 0`` (Kuhnen & Janocha). The card starts,
and every reset to 0 V leaves it, in the *reset state* ``z_i = r_i`` (each operator
on its falling boundary at 0 V), where ``y = 0``. From there the rising branch is
``y_up(v) = sum_i w_i max(v - 2 r_i, 0)``: convex, with weights normalised so that
``y_up(120 V) = 120 V`` (the output is in volts of the ideal 8 V/um stage).

**Realistic default** (:data:`REALISTIC`): ten operators ``r_i = 6 i`` V
(``i = 0..9``, so every operator engages on a full stroke), weights ``w_0 = 1``
and ``w_i = 0.06`` before normalisation. Measured by :func:`loop_width_ratio`
(max loop width / loop stroke, 0 V -> peak -> 0 V from the reset state, drive =
command): 11.8 % for the 0-120 V loop, 10.2 % for 0-100 V, 4.5 % for 0-40 V and
2.3 % for 0-20 V; open-loop piezo hysteresis is 10-15 % of the stroke for large
moves and about 2 % for small ones (paper 2.4 and 3.2.1: ~15 % at 120 V, 2-4 %
for 20-40 V). A P-I minor loop *after a reversal* is wider (23 % for 60 -> 64 ->
60 V): at a turn only ``w_0`` moves until the input has come back ``2 r_1``;
this is why a move that lowers an axis needs a reset, an approach or the
inverse.

**Asymmetry** (optional): a static quadratic output map
``S(y) = y + a y (y - L) / L`` (``L = 120`` V, ``|a| < 1``) after the P-I, the
one-parameter analogue of Kuhnen's modified P-I (P-I followed by a dead-zone
superposition): the rising and falling branches no longer mirror each other.
It has the analytic inverse of a quadratic.

**Compensation** (the NH regimes): the inverse of a P-I model is a P-I model
(Kuhnen 2003): ``r'_i = sum_{j<=i} w_j (r_i - r_j)``, ``w'_0 = 1 / w_0``,
``w'_i = -w_i / ((w_0 + ... + w_i)(w_0 + ... + w_{i-1}))``, initial states
``z'_i = Y_0 + r'_i`` with ``Y_0 = sum_i w_i r_i``. The controller's model has
weights ``w_i (1 + e g_i)`` (``e`` = ``model_error``, ``g_i`` standard normal,
seeded per axis; renormalised to the stroke; the asymmetry ``a (1 + e g)``), so
the compensated regimes land within that residual, exactly when ``e = 0``:
measured over random 0-120 V targets, the error stays below ``15 e`` V
(RMS ``3 e`` V; 0.14 V max at the realistic ``e = 1 %``) and below
``(15 + 70 |a|) e`` V with asymmetry.

**Reset and approach** (the H and A regimes): no branch-switching compensation;
the controller trusts its calibrated *rising branch* (``forward_calibration``:
drive = the model's ``y_up`` inverse of the commanded position, the paper's
"well-characterised forward path"; without it the drive is the commanded
voltage). A reset to 0 V puts every operator in the reset state; an approach
from ``margin_v`` below wipes out every operator whose ``2 r`` the drive
excursion covers, so a margin of at least
:attr:`PhysicsConfig.wipeout_margin_v` (``2 r_max`` in drive volts; 110.6 V of
position for the realistic model) lands exactly where the reset lands.

**Creep** (optional): after a step of static size ``d`` the flexure keeps moving
logarithmically, ``x(t) = x_start + d (1 + gamma log10(t / t0))`` (Physik
Instrumente's creep law; ``gamma`` 1-2 % per decade), for the last step only.
The calibration holds at ``t0``; the stage is read ``settle_s`` after the step
ends, on the regime's own clock (a reset's last step is the one from 0 V).

**Drift** (optional): the coupling peak moves at ``drift_um_per_min`` in a
seeded direction; the clock is the motion time of the moves so far (compute
time is not on the stage's clock).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictBool, ValidationError, model_validator

from algorithms.motion import MotionModel
from algorithms.stage import STAGE_MAX_V, STAGE_MIN_V
from algorithms.yaml_files import read_yaml
from tuner.errors import PhysicsConfigError

#: Volts of drive per micrometre of travel (0-120 V = 15 um).
V_PER_UM = 8.0
STROKE_V = STAGE_MAX_V - STAGE_MIN_V


def play(v: float, z: float, r: float) -> float:
    """One step of the play (backlash) operator of half-width ``r`` V.

    Args:
        v: new input in volts.
        z: operator output before the step.
        r: threshold (half-width) in volts, ``>= 0``.

    Returns:
        The new output ``max(v - r, min(v + r, z))``.
    """
    return max(v - r, min(v + r, z))


class PrandtlIshlinskii:
    """A P-I model ``y = sum_i w_i z_i`` over play operators, with its own state.

    Args:
        thresholds_v: ``r_0 = 0 < r_1 < ...`` in volts.
        weights: ``w_i``, one per threshold (partial sums must be positive).
        state: initial operator outputs ``z_i``; default the reset state ``z_i = r_i``.
        offset: subtracted from the raw sum (the forward model uses ``Y_0`` so that
            the reset state reads 0 V).
    """

    def __init__(
        self,
        thresholds_v: Sequence[float],
        weights: Sequence[float],
        state: Sequence[float] | None = None,
        offset: float = 0.0,
    ) -> None:
        self.thresholds_v = [float(r) for r in thresholds_v]
        self.weights = [float(w) for w in weights]
        self.state = list(self.thresholds_v if state is None else state)
        self.offset = offset

    def step(self, v: float) -> float:
        """Advance every operator to input ``v`` and return the output."""
        total = 0.0
        state = self.state
        for i, (r, w) in enumerate(zip(self.thresholds_v, self.weights)):
            z = max(v - r, min(v + r, state[i]))
            state[i] = z
            total += w * z
        return total - self.offset


def forward_model(thresholds_v: Sequence[float], weights: Sequence[float]) -> PrandtlIshlinskii:
    """The physical axis in its reset state, output 0 V there."""
    offset = sum(w * r for w, r in zip(weights, thresholds_v))
    return PrandtlIshlinskii(thresholds_v, weights, offset=offset)


class InversePI:
    """The analytic inverse (Kuhnen) of :func:`forward_model`, in the matching state.

    Feed :meth:`step` commanded positions in volts; it returns the drive that
    makes the forward model with the same thresholds and weights output them.
    Thresholds ``r'_i = sum_{j<=i} w_j (r_i - r_j)``, weights ``w'_0 = 1 / w_0``,
    ``w'_i = -w_i / (W_i W_{i-1})`` with ``W_i = w_0 + ... + w_i``; the inverse reads
    the forward model's raw output ``y + Y_0`` and starts at ``z'_i = Y_0 + r'_i``
    (the reset state, where it outputs 0 V).
    """

    def __init__(self, thresholds_v: Sequence[float], weights: Sequence[float]) -> None:
        r = [float(v) for v in thresholds_v]
        w = [float(v) for v in weights]
        cumulative = np.cumsum(w)
        self.thresholds_v = [sum(w[j] * (r[i] - r[j]) for j in range(i + 1))
                             for i in range(len(r))]
        self.weights = [1.0 / w[0]] + [
            float(-w[i] / (cumulative[i] * cumulative[i - 1])) for i in range(1, len(w))
        ]
        self._y0 = sum(wi * ri for wi, ri in zip(w, r))
        self.operators = PrandtlIshlinskii(
            self.thresholds_v, self.weights, state=[self._y0 + ri for ri in self.thresholds_v]
        )

    def step(self, target_v: float) -> float:
        """The drive in volts for commanded position ``target_v``."""
        return self.operators.step(target_v + self._y0)


def rising_branch_v(thresholds_v: Sequence[float], weights: Sequence[float], v: float) -> float:
    """``y_up(v) = sum_i w_i max(v - 2 r_i, 0)``: the rising branch from the reset state."""
    return sum(w * max(v - 2.0 * r, 0.0) for r, w in zip(thresholds_v, weights))


class RisingBranchInverse:
    """The exact inverse of :func:`rising_branch_v` (piecewise linear, breakpoints ``2 r_i``)."""

    def __init__(self, thresholds_v: Sequence[float], weights: Sequence[float]) -> None:
        self._knots_v = [2.0 * r for r in thresholds_v]
        self._values_v = [rising_branch_v(thresholds_v, weights, k) for k in self._knots_v]
        self._slopes = list(np.cumsum(weights))

    def __call__(self, y_v: float) -> float:
        k = max(bisect.bisect_right(self._values_v, y_v) - 1, 0)
        return self._knots_v[k] + (y_v - self._values_v[k]) / self._slopes[k]


def _asym(a: float, y: float) -> float:
    return y + a * y * (y - STROKE_V) / STROKE_V


def _asym_inverse(a: float, s: float) -> float:
    if a == 0.0:
        return s
    b = 1.0 - a
    return (-b + math.sqrt(max(b * b + 4.0 * a * s / STROKE_V, 0.0))) * STROKE_V / (2.0 * a)


class PhysicsConfig(BaseModel):
    """The piezo model of the simulated card (YAML-loadable; see the module docstring).

    ``ideal`` is the paper's card (exact positions); :data:`REALISTIC` the default
    realistic model.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    name: str = Field("custom", description="label recorded with results and exports")
    hysteresis: StrictBool = Field(False, description="P-I hysteresis on (False: linear axis)")
    thresholds_v: tuple[float, ...] = Field(
        (0.0,), description="play thresholds r_i in V, r_0 = 0, strictly increasing"
    )
    weights: tuple[float, ...] = Field(
        (1.0,), description="P-I weights before normalisation to the 120 V stroke, > 0"
    )
    asymmetry: float = Field(0.0, gt=-1.0, lt=1.0, description="quadratic output map a")
    model_error: float = Field(
        0.0, ge=0.0, le=0.5, description="relative error of the controller's P-I weights"
    )
    forward_calibration: StrictBool = Field(
        True, description="reset/approach drive through the model's rising-branch inverse"
    )
    creep_gamma: float = Field(0.0, ge=0.0, le=0.1, description="creep per decade of time")
    creep_t0_s: float = Field(0.1, gt=0.0, description="time the calibration holds at, s")
    drift_um_per_min: float = Field(0.0, ge=0.0, description="coupling-peak drift, um/min")
    seed: int = Field(0, ge=0, description="seed of the controller's model error")

    @model_validator(mode="after")
    def _check_operators(self) -> PhysicsConfig:
        r, w = self.thresholds_v, self.weights
        if len(r) != len(w):
            raise ValueError(
                f"thresholds_v has {len(r)} values but weights has {len(w)}; expected equal lengths"
            )
        if r[0] != 0.0:
            raise ValueError(f"thresholds_v must start at 0 V, got {r[0]!r}")
        for low, high in zip(r, r[1:]):
            if not high > low:
                raise ValueError(f"thresholds_v must increase strictly, got {low!r} then {high!r}")
        if 2.0 * r[-1] >= STROKE_V:
            raise ValueError(f"thresholds_v must stay below 60 V, got {r[-1]!r}")
        for value in w:
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"weights must be finite and > 0, got {value!r}")
        return self

    @property
    def is_ideal(self) -> bool:
        """No hysteresis, creep, drift or asymmetry: the paper's card."""
        return (not self.hysteresis and self.asymmetry == 0.0 and self.creep_gamma == 0.0
                and self.drift_um_per_min == 0.0)

    def normalised_weights(self, weights: Sequence[float] | None = None) -> list[float]:
        """Weights scaled so that the rising branch reaches 120 V at 120 V."""
        w = list(self.weights if weights is None else weights)
        scale = STROKE_V / rising_branch_v(self.thresholds_v, w, STROKE_V)
        return [wi * scale for wi in w]

    def operator_weights(self, weights: Sequence[float] | None = None) -> list[float]:
        """The normalised weights in use (``[1.0]``, exact, without hysteresis)."""
        return self.normalised_weights(weights) if self.hysteresis else [1.0]

    @property
    def r_max_v(self) -> float:
        """The largest threshold (drive volts); a drive excursion of twice it wipes out all."""
        return self.thresholds_v[-1] if self.hysteresis else 0.0

    @property
    def wipeout_margin_v(self) -> float:
        """Approach margin (position volts) that wipes out every operator at any target.

        A margin ``m`` below ``t`` is a drive excursion ``u(t) - u(t - m)`` through the
        rising-branch inverse ``u``; it reaches ``2 r_max`` everywhere once
        ``m >= 120 - y_up(120 - 2 r_max)`` (the branch is convex, steepest at the top).
        """
        if not self.hysteresis:
            return 0.0
        w = self.normalised_weights()
        return STROKE_V - rising_branch_v(self.thresholds_v, w, STROKE_V - 2.0 * self.r_max_v)


IDEAL = PhysicsConfig(name="ideal")
REALISTIC = PhysicsConfig(
    name="realistic",
    hysteresis=True,
    thresholds_v=tuple(6.0 * i for i in range(10)),
    weights=(1.0, *(0.06,) * 9),
    model_error=0.01,
    creep_gamma=0.01,
    creep_t0_s=0.1,
    drift_um_per_min=0.05,
)
PRESETS: dict[str, PhysicsConfig] = {"ideal": IDEAL, "realistic": REALISTIC}


def load_physics(spec: str | Path | PhysicsConfig | None) -> PhysicsConfig:
    """``ideal``, ``realistic``, a YAML file of :class:`PhysicsConfig` fields, or a config.

    Raises:
        PhysicsConfigError: unknown name, unreadable file or a bad value (named).
    """
    if spec is None:
        return IDEAL
    if isinstance(spec, PhysicsConfig):
        return spec
    text = str(spec)
    if text in PRESETS:
        return PRESETS[text]
    path = Path(text)
    if not path.is_file():
        raise PhysicsConfigError(
            f"physics {text!r} is neither 'ideal', 'realistic' nor a YAML file"
        )
    data: Any = read_yaml(path, "physics file", PhysicsConfigError)
    if not isinstance(data, dict):
        raise PhysicsConfigError(f"physics file {text!r} must hold a mapping, got "
                                 f"{type(data).__name__}")
    keys = [k for k in data if not isinstance(k, str)]
    if keys:
        raise PhysicsConfigError(f"physics file {text!r}: key {keys[0]!r} is not a field name; "
                                 f"expected some of {', '.join(PhysicsConfig.model_fields)}")
    data.setdefault("name", path.stem)
    try:
        return PhysicsConfig(**data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "physics"
        raise PhysicsConfigError(
            f"physics file {text!r}: {where}: {first['msg']} (got {first.get('input')!r})"
        ) from None


def loop_width_ratio(config: PhysicsConfig, peak_v: float, start_v: float = 0.0,
                     points: int = 241) -> float:
    """Max loop width / loop stroke of the uncompensated axis, start -> peak -> start.

    The axis starts in the reset state, walks to ``start_v`` and runs the loop
    with drive = commanded voltage.
    """
    axis = PiezoAxis(config, axis=0)
    axis.actuate(start_v)
    grid = np.linspace(start_v, peak_v, points)
    up = [axis.actuate(float(v)) for v in grid]
    down = [axis.actuate(float(v)) for v in grid[::-1]][::-1]
    stroke = up[-1] - up[0]
    return float(max(d - u for u, d in zip(up, down)) / stroke)


class PiezoAxis:
    """One axis: the physical P-I (plus asymmetry) and the controller's model of it.

    Args:
        config: the physics.
        axis: axis index (seeds the controller's model error).
    """

    def __init__(self, config: PhysicsConfig, axis: int) -> None:
        self.config = config
        # Without hysteresis the axis is linear: one operator of threshold 0.
        r = config.thresholds_v if config.hysteresis else (0.0,)
        w = config.operator_weights()
        rng = np.random.default_rng([config.seed, axis])
        errors = rng.standard_normal(len(w))
        w_model = config.operator_weights([wi * (1.0 + config.model_error * g)
                                          for wi, g in zip(w, errors)])
        self._a = config.asymmetry
        self._a_model = config.asymmetry * (1.0 + config.model_error * float(rng.standard_normal()))
        self._plant = forward_model(r, w)
        self._inverse = InversePI(r, w_model)
        self._branch_inverse = RisingBranchInverse(r, w_model)
        self.drive_v = 0.0
        self.static_v = 0.0

    def actuate(self, drive_v: float) -> float:
        """Apply a drive voltage; return the static position in (ideal) volts."""
        self.drive_v = min(max(drive_v, STAGE_MIN_V), STAGE_MAX_V)
        self.static_v = _asym(self._a, self._plant.step(self.drive_v))
        return self.static_v

    def command(self, target_v: float, compensated: bool) -> float:
        """Drive to commanded ``target_v`` under the controller's strategy; static position."""
        if compensated:
            y = _asym_inverse(self._a_model, target_v)
            drive_v = self._inverse.step(y)
        elif self.config.forward_calibration:
            drive_v = self._branch_inverse(_asym_inverse(self._a_model, target_v))
        else:
            drive_v = target_v
        return self.actuate(drive_v)


def axis_path(current_v: float, target_v: float, lowers: bool, motion: MotionModel,
              ) -> list[float]:
    """The commanded points an axis walks through for one move (rate-independent: turns only)."""
    if not lowers or motion.hysteresis == "compensated":
        return [target_v]
    if motion.hysteresis == "reset":
        return [STAGE_MIN_V, target_v]
    if target_v < current_v:
        return [max(target_v - motion.margin_v, STAGE_MIN_V), target_v]
    return [target_v]


#: Shortest time after a step the creep law is evaluated at (a zero settle time).
MIN_CREEP_TIME_S = 1e-3


class PiezoCard:
    """Both axes of the card under one regime: where the flexure really goes.

    Args:
        config: the physics.
        motion: the regime's motion model (hysteresis strategy, margin, clock).
        seed: seed of the drift direction (the run's seed).
    """

    def __init__(self, config: PhysicsConfig, motion: MotionModel, seed: int = 0) -> None:
        self.config = config
        self.motion = motion
        self.axes = (PiezoAxis(config, axis=0), PiezoAxis(config, axis=1))
        self.clock_s = 0.0
        self._commanded_v = (STAGE_MIN_V, STAGE_MIN_V)
        self.actual_v = (STAGE_MIN_V, STAGE_MIN_V)
        angle = float(np.random.default_rng([seed, 1_000_003]).uniform(0.0, 2.0 * math.pi))
        rate_v_per_s = config.drift_um_per_min * V_PER_UM / 60.0
        self._drift_v_per_s = (rate_v_per_s * math.cos(angle), rate_v_per_s * math.sin(angle))
        tau_s = max(motion.settle_s, MIN_CREEP_TIME_S)
        self._creep_factor = 1.0 + config.creep_gamma * math.log10(tau_s / config.creep_t0_s)

    def move(self, x_v: float, y_v: float) -> tuple[float, float]:
        """Command ``(x_v, y_v)``; return the actual position when the stage is read."""
        current = self._commanded_v
        target = (x_v, y_v)
        lowers = x_v < current[0] or y_v < current[1]
        compensated = self.motion.hysteresis == "compensated"
        actual = []
        for axis, c, t in zip(self.axes, current, target):
            start_v = axis.static_v
            for point in axis_path(c, t, lowers, self.motion):
                start_v = axis.static_v
                axis.command(point, compensated)
            moved = axis.static_v - start_v
            actual.append(min(max(start_v + moved * self._creep_factor, STAGE_MIN_V), STAGE_MAX_V))
        self.clock_s += float(self.motion.costs_from_s(current, np.array([target]))[0])
        self._commanded_v = target
        self.actual_v = (actual[0], actual[1])
        return self.actual_v

    def drift_v(self) -> tuple[float, float]:
        """How far the coupling peak has moved since the run began, ``(dx, dy)`` V."""
        return (self._drift_v_per_s[0] * self.clock_s, self._drift_v_per_s[1] * self.clock_s)
