"""The wafer-level predictor: where the next die's optimum is, from the dies so far.

Three priors (``--prior``):

- ``none``: no hint; every die is searched from scratch (the paper).
- ``affine``: per axis, least squares of the found optimum on
  ``1, x, y, t`` (die centre scaled by the wafer radius, probe time in hours):
  offset, rotation and scale, tilt's linear part and a linear drift. The
  uncertainty is the residual standard deviation times the prediction's
  leverage, ``s sqrt(1 + f^T (X^T X)^-1 f)``.
- ``gp``: the affine fit as the mean and a scikit-learn
  ``GaussianProcessRegressor`` (RBF over ``x, y, t`` + white noise) on its
  residuals: the bow and the non-linear part of the drift. Its hyperparameters
  are refitted every ``refit_every`` dies, the data conditioned every die.

With fewer than ``min_fit_dies`` trusted dies, the hint is the mean of those
seen (at least ``min_dies``) with ``sigma = max(spread, start_sigma_v)``; with
fewer than ``min_dies``, no hint. A die is trusted (used for training) when its
best measured power is at least ``trust_fraction`` of the median so far: the
predictor never sees the ground truth. After a die whose optimum was found
outside the hinted pattern (the hint missed: the aligner fell back to its
unhinted search or climbed out), the next hint's uncertainty is multiplied by
``widen`` (compounding until a hit, capped at ``max_sigma_v``).

The hints' patterns: ``points_per_line`` points per line over
``+- span_sigma * sigma`` (3 over +-2.5 sigma: measured on peak_fit, HS-NH,
one 200-die wafer: 84 a.u. against 102 a.u. with 5 points over +-1.5 sigma).

Units: die coordinates in mm, time in hours, positions and sigmas in volts.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from algorithms.hints import SearchHint
from tuner.errors import CliError

PRIORS = ("none", "affine", "gp")


@dataclass
class PredictorSettings:
    """Knobs of :class:`Predictor` (see the module docstring)."""

    min_dies: int = 2
    min_fit_dies: int = 6
    start_sigma_v: float = 8.0
    min_sigma_v: float = 1.5
    max_sigma_v: float = 40.0
    widen: float = 2.0
    trust_fraction: float = 0.5
    refit_every: int = 10
    radius_mm: float = 147.0
    span_sigma: float = 2.5
    points_per_line: int = 3


@dataclass
class Predictor:
    """Predicts each die's optimum from the dies observed so far.

    Args:
        prior: ``"none"``, ``"affine"`` or ``"gp"``.
        settings: the knobs.
    """

    prior: str = "affine"
    settings: PredictorSettings = field(default_factory=PredictorSettings)
    _features: list[list[float]] = field(default_factory=list)
    _found: list[tuple[float, float]] = field(default_factory=list)
    _powers: list[float] = field(default_factory=list)
    _widen: float = 1.0
    _kernels: list = field(default_factory=list)
    _fits: int = 0

    def __post_init__(self) -> None:
        if self.prior not in PRIORS:
            raise CliError(f"--prior {self.prior!r} is not one of {', '.join(PRIORS)}")

    def _feature(self, x_mm: float, y_mm: float, time_h: float) -> list[float]:
        r = self.settings.radius_mm
        return [1.0, x_mm / r, y_mm / r, time_h]

    @property
    def n_trusted(self) -> int:
        """Dies used for training so far."""
        return len(self._found)

    def predict(self, x_mm: float, y_mm: float, time_h: float) -> SearchHint | None:
        """The hint for a die at ``(x_mm, y_mm)`` probed at ``time_h``, or ``None``."""
        s = self.settings
        n = len(self._found)
        if self.prior == "none" or n < s.min_dies:
            return None
        found = np.asarray(self._found)
        power_w = float(np.median(self._powers))
        if n < s.min_fit_dies:
            centre = found.mean(axis=0)
            spread = float(np.sqrt(found.var(axis=0, ddof=1).mean())) if n > 1 else 0.0
            return self._hint(centre, max(spread, s.start_sigma_v), power_w)
        x = np.asarray(self._features)
        f = np.asarray(self._feature(x_mm, y_mm, time_h))
        coef, *_ = np.linalg.lstsq(x, found, rcond=None)
        mean = f @ coef
        residual = found - x @ coef
        dof = max(n - x.shape[1], 1)
        leverage = float(f @ np.linalg.pinv(x.T @ x) @ f)
        sigma = math.sqrt(float((residual**2).sum(axis=0).mean()) / dof * (1.0 + leverage))
        if self.prior == "gp" and n >= s.min_fit_dies + 2:
            from threadpoolctl import threadpool_limits

            with threadpool_limits(1):  # tiny matrices: threads only contend
                gp_mean, gp_sigma = self._gp(x[:, 1:], residual, f[1:])
            mean, sigma = mean + gp_mean, gp_sigma
        return self._hint(mean, sigma, power_w)

    def _hint(self, centre: np.ndarray, sigma_v: float, power_w: float) -> SearchHint:
        s = self.settings
        sigma_v = min(max(sigma_v, s.min_sigma_v) * self._widen, s.max_sigma_v)
        return SearchHint(float(centre[0]), float(centre[1]), sigma_v, power_w=power_w,
                          span_sigma=s.span_sigma, points_per_line=s.points_per_line)

    def _gp(self, x: np.ndarray, residual: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, float]:
        """GP mean (per axis) and sigma (rms over axes) of the affine residuals at ``f``."""
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

        refit = not self._kernels or self._fits % self.settings.refit_every == 0
        self._fits += 1
        means, variances = [], []
        for axis in (0, 1):
            if refit:
                kernel = ConstantKernel(4.0, (1e-2, 1e3)) * RBF(
                    [0.5, 0.5, 1.0], [(0.05, 10.0), (0.05, 10.0), (0.05, 100.0)]
                ) + WhiteKernel(1.0, (1e-3, 1e2))
                optimizer = "fmin_l_bfgs_b"
            else:
                kernel, optimizer = self._kernels[axis], None
            gp = GaussianProcessRegressor(kernel, optimizer=optimizer, normalize_y=False)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                gp.fit(x, residual[:, axis])
            if refit:
                if len(self._kernels) < 2:
                    self._kernels.append(gp.kernel_)
                else:
                    self._kernels[axis] = gp.kernel_
            mu, std = gp.predict(f[None, :], return_std=True)
            means.append(float(mu[0]))
            variances.append(float(std[0]) ** 2)
        return np.asarray(means), math.sqrt(sum(variances) / 2.0)

    def observe(
        self, x_mm: float, y_mm: float, time_h: float, found_v: tuple[float, float],
        best_power_w: float, hint: SearchHint | None,
    ) -> bool:
        """Record a die's outcome; return whether it was trusted for training.

        A die whose best measured power is below ``trust_fraction`` of the
        median so far is left out (a failed or dark die); a hint that missed
        (the found optimum outside its pattern) widens the next one.
        """
        if hint is not None:
            miss = max(abs(found_v[0] - hint.x_v), abs(found_v[1] - hint.y_v)) > hint.half_span_v
            self._widen = min(self._widen * self.settings.widen, 64.0) if miss else 1.0
        if self._powers and best_power_w < self.settings.trust_fraction * float(
            np.median(self._powers)
        ):
            return False
        self._features.append(self._feature(x_mm, y_mm, time_h))
        self._found.append((float(found_v[0]), float(found_v[1])))
        self._powers.append(float(best_power_w))
        return True
