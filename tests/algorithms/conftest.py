"""Shared fixtures for the aligner tests: an analytic Gaussian stage.

:class:`GaussianStage` implements the :class:`~algorithms.stage.Stage`
protocol with a closed-form power map, so a test can know the true optimum and
hand-check an aligner's path without the tuner's surfaces.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from algorithms.errors import StageLimitError
from algorithms.stage import RESOLUTION_V, STAGE_MAX_V, STAGE_MIN_V

#: Peak power (W) of the default beam: 50 uW.
DEFAULT_PEAK_W = 5e-5
#: Default Gaussian width (V).
DEFAULT_SIGMA_V = 20.0


@dataclass(frozen=True)
class Lobe:
    """A Gaussian lobe: centre (V), width (V) and peak power (W)."""

    x_v: float
    y_v: float
    sigma_v: float = DEFAULT_SIGMA_V
    peak_w: float = DEFAULT_PEAK_W

    def power_w(self, x_v: float, y_v: float) -> float:
        """Power (W) of this lobe at ``(x_v, y_v)``."""
        r2 = (x_v - self.x_v) ** 2 + (y_v - self.y_v) ** 2
        return self.peak_w * math.exp(-r2 / (2.0 * self.sigma_v * self.sigma_v))


class GaussianStage:
    """A noiseless (or seeded-noise) stage whose power is a sum of Gaussian lobes.

    Starts at (0, 0) V, refuses moves outside 0-120 V with
    :class:`~algorithms.errors.StageLimitError`, quantises positions to
    :data:`~algorithms.stage.RESOLUTION_V`, counts moves and measurements.

    Args:
        lobes: the main lobe first, then any secondary lobes.
        noise_w: standard deviation (W) of additive meter noise (clipped at 0).
        seed: seed of the noise generator.
    """

    bounds_v = (STAGE_MIN_V, STAGE_MAX_V)

    def __init__(self, lobes: list[Lobe], noise_w: float = 0.0, seed: int = 0) -> None:
        self.lobes = list(lobes)
        self.noise_w = noise_w
        self._rng = np.random.default_rng(seed)
        self._position_v = (STAGE_MIN_V, STAGE_MIN_V)
        self.moves = 0
        self.measurements = 0

    @property
    def position_v(self) -> tuple[float, float]:
        return self._position_v

    def move_to(self, x_v: float, y_v: float) -> None:
        low, high = self.bounds_v
        if not (low <= x_v <= high and low <= y_v <= high):
            raise StageLimitError(
                f"move to ({x_v!r}, {y_v!r}) V; expected both within {low}-{high} V"
            )
        self._position_v = (
            round(x_v / RESOLUTION_V) * RESOLUTION_V,
            round(y_v / RESOLUTION_V) * RESOLUTION_V,
        )
        self.moves += 1

    def true_power_w(self, x_v: float, y_v: float) -> float:
        """Noiseless power (W) at ``(x_v, y_v)``."""
        return sum(lobe.power_w(x_v, y_v) for lobe in self.lobes)

    def measure(self) -> float:
        self.measurements += 1
        power_w = self.true_power_w(*self._position_v)
        if self.noise_w > 0.0:
            power_w = max(power_w + self.noise_w * float(self._rng.standard_normal()), 0.0)
        return power_w

    def max_power_w(self, grid_step_v: float = 0.25) -> float:
        """Maximum true power (W) over the window, on a grid (and at each lobe centre)."""
        axis = np.arange(self.bounds_v[0], self.bounds_v[1] + 1e-9, grid_step_v)
        xx, yy = np.meshgrid(axis, axis, indexing="ij")
        total = np.zeros_like(xx)
        for lobe in self.lobes:
            r2 = (xx - lobe.x_v) ** 2 + (yy - lobe.y_v) ** 2
            total += lobe.peak_w * np.exp(-r2 / (2.0 * lobe.sigma_v**2))
        centres = [self.true_power_w(lobe.x_v, lobe.y_v) for lobe in self.lobes
                   if all(self.bounds_v[0] <= c <= self.bounds_v[1] for c in (lobe.x_v, lobe.y_v))]
        return max([float(total.max()), *centres])

    def accuracy(self) -> float:
        """True power at the current position over the window's maximum."""
        return self.true_power_w(*self._position_v) / self.max_power_w()


StageFactory = Callable[..., GaussianStage]


@pytest.fixture
def gaussian_stage_factory() -> StageFactory:
    """Build a :class:`GaussianStage`.

    Call as ``factory(x0_v=60, y0_v=60, sigma_v=20, peak_w=5e-5, lobes=(), noise_w=0,
    seed=0)``; ``lobes`` are extra (secondary) :class:`Lobe` objects.
    """

    def make(
        x0_v: float = 60.0,
        y0_v: float = 60.0,
        sigma_v: float = DEFAULT_SIGMA_V,
        peak_w: float = DEFAULT_PEAK_W,
        lobes: tuple[Lobe, ...] = (),
        noise_w: float = 0.0,
        seed: int = 0,
    ) -> GaussianStage:
        return GaussianStage([Lobe(x0_v, y0_v, sigma_v, peak_w), *lobes], noise_w, seed)

    return make


@pytest.fixture
def gaussian_stage(gaussian_stage_factory: StageFactory) -> GaussianStage:
    """The default stage: one 50 uW Gaussian of width 20 V centred at (60, 60) V."""
    return gaussian_stage_factory()
