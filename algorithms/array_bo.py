"""Array BO: Bayesian optimisation of the array pose in three dimensions (beyond the paper).

``array_bo`` (:class:`ArrayBO`): the shared first-light cross scan at zero tilt
(:func:`~algorithms.array_aligners.array_cross_seed`), then a BoTorch
``SingleTaskGP`` over the pose ``(x_v, y_v, d_v)`` in a box around the seed's
best point (``+-box_half_width_v`` in x and y, ``+-max_tilt_mrad`` in tilt),
fitted to a scalarised objective of every channel's reading:

* ``"worst_log"``: ``min_k log(P_k / ref_k)``, the worst channel relative to its
  best reading so far (the success criterion's shape);
* ``"sum_log"``: ``mean_k log(P_k / ref_k) - uniformity_weight * (max_k - min_k)``
  of the same logs (sum of log powers with a uniformity penalty).

The references ``ref_k`` are recomputed from all readings before every fit,
so the targets of earlier points move as better readings arrive. Expected
Improvement is maximised on a 3-D candidate grid (exact GP posterior, the same
formulae as :mod:`algorithms.bo_surrogate`'s grid strategy), skipping infeasible
poses and the candidate nearest each reading; the run stops after
``patience`` iterations without improvement and moves to the best reading.
"""

from __future__ import annotations

import math
import warnings
from typing import Literal

import numpy as np
import torch
from botorch.exceptions.errors import ModelFittingError
from botorch.exceptions.warnings import InputDataWarning, OptimizationWarning
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from gpytorch.mlls import ExactMarginalLogLikelihood
from pydantic import Field
from scipy.stats import qmc

from algorithms.array_aligners import ArrayAligner, ArraySampler, array_cross_seed, mean_log_score
from algorithms.array_stage import ArrayStage
from algorithms.base import register
from algorithms.bo_surrogate import DTYPE
from algorithms.botorch_compat import ei_helper, lean_fitting
from algorithms.cross import CrossSeedParams

_LOG_FLOOR_REL = 1e-4


def scalarise(
    powers_w: np.ndarray,
    objective: Literal["worst_log", "sum_log"],
    uniformity_weight: float = 0.5,
) -> np.ndarray:
    """The BO target of each reading ``(n, N)``: see the module docstring."""
    ref = np.maximum(powers_w.max(axis=0), 1e-300)
    logs = np.log(np.maximum(powers_w, _LOG_FLOOR_REL * ref) / ref)
    if objective == "worst_log":
        return logs.min(axis=1)
    return logs.mean(axis=1) - uniformity_weight * (logs.max(axis=1) - logs.min(axis=1))


class _Surrogate3D:
    """A warm-started SingleTaskGP on the unit cube of the pose box, EI on a grid."""

    def __init__(self, low_v: np.ndarray, span_v: np.ndarray, grid_v: np.ndarray,
                 fit_maxiter: int) -> None:
        self._low = torch.as_tensor(low_v, dtype=DTYPE)
        self._span = torch.as_tensor(span_v, dtype=DTYPE)
        self._grid = (torch.as_tensor(grid_v, dtype=DTYPE) - self._low) / self._span
        self._fit_maxiter = fit_maxiter
        self._state: dict[str, torch.Tensor] | None = None

    def acquisition(self, poses_v: np.ndarray, targets: np.ndarray) -> torch.Tensor:
        """Fit to ``(poses, targets)``; EI of every grid candidate."""
        train_x = (torch.as_tensor(poses_v, dtype=DTYPE) - self._low) / self._span
        train_y = torch.as_tensor(targets, dtype=DTYPE).unsqueeze(-1)
        with lean_fitting(), warnings.catch_warnings():
            warnings.simplefilter("ignore", InputDataWarning)
            warnings.simplefilter("ignore", OptimizationWarning)  # capped warm-started fits
            model = SingleTaskGP(train_x, train_y, outcome_transform=Standardize(m=1))
            options = {}
            if self._state is not None:
                model.load_state_dict(self._state, strict=False)
                options = {"options": {"maxiter": self._fit_maxiter}}
            try:
                fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model),
                                 optimizer_kwargs=options)
            except ModelFittingError:
                model.eval()
        self._state = {n: v.detach().clone() for n, v in model.named_parameters()}
        mean, var = _mean_variance(model, self._grid)
        sigma = var.sqrt().squeeze(-1)
        return sigma * ei_helper((mean.squeeze(-1) - train_y.max()) / sigma)


@torch.no_grad()
def _mean_variance(model: SingleTaskGP, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact posterior mean and variance at ``points`` (outcome units), as bayesian.py's grid."""
    train_x = model.train_inputs[0]
    prior = model.likelihood(model.forward(train_x))
    chol = torch.linalg.cholesky(prior.covariance_matrix)
    alpha = torch.cholesky_solve((model.train_targets - prior.mean).unsqueeze(-1), chol)
    cross = model.covar_module(points, train_x).to_dense()
    mean = model.mean_module(points).unsqueeze(-1) + cross @ alpha
    v = torch.linalg.solve_triangular(chol, cross.T, upper=False)
    var = (model.covar_module(points, diag=True) - v.square().sum(0)).clamp_min(1e-12)
    return model.outcome_transform.untransform(mean, var.unsqueeze(-1))


@register
class ArrayBO(ArrayAligner):
    """BO in (x, y, tilt) on a scalarised GP of every channel (see the module docstring)."""

    name = "array_bo"
    stochastic = True
    expensive = True

    class Params(CrossSeedParams):
        """Array BO hyperparameters (beyond the paper)."""

        objective: Literal["worst_log", "sum_log"] = Field(
            "worst_log", description="Scalarisation: worst channel, or sum of logs - penalty."
        )
        uniformity_weight: float = Field(
            0.5, ge=0.0, le=10.0, description="sum_log: weight of the (max - min) log penalty."
        )
        box_half_width_v: float = Field(
            16.0, gt=0.0, le=60.0, description="Half width (V) of the box in x and y."
        )
        max_tilt_mrad: float = Field(
            6.0, gt=0.0, le=15.0, description="Half range (mrad) of the box in tilt."
        )
        n_initial: int = Field(
            10, ge=1, le=200, description="Latin-hypercube points in the box before EI."
        )
        max_iterations: int = Field(60, ge=0, le=500, description="Maximum EI iterations.")
        patience: int = Field(
            15, ge=1, le=200, description="Stop after this many iterations without improvement."
        )
        candidate_step_v: float = Field(
            2.0, gt=0.0, le=30.0, description="Candidate grid spacing (V) in x and y."
        )
        candidate_d_step_v: float = Field(
            4.0, gt=0.0, le=60.0, description="Candidate grid spacing (V) in d = y2 - y1."
        )
        fit_maxiter: int = Field(
            20, ge=1, le=1000, description="L-BFGS-B iteration cap of each warm-started fit."
        )

    def _search(self, stage: ArrayStage, rng: np.random.Generator) -> None:
        p = self.params
        measure = ArraySampler(stage)
        array_cross_seed(measure, p)
        powers = measure.powers_w
        centre = measure.poses_v[int(np.argmax(mean_log_score(powers, powers.max(axis=0))))]
        low_b, high_b = stage.bounds_v
        d_half = min(stage.geometry.d_v(p.max_tilt_mrad * 1e-3), high_b - low_b)
        half = np.array([p.box_half_width_v, p.box_half_width_v, d_half])
        low = np.maximum(centre - half, [low_b, low_b, -d_half])
        high = np.minimum(centre + half, [high_b, high_b, d_half])
        grid = _feasible_grid(low, high, p, stage.bounds_v)
        design = qmc.scale(qmc.LatinHypercube(d=3, rng=rng).random(p.n_initial), low, high)
        for pose in design:
            measure(*pose)
        surrogate = _Surrogate3D(low, np.maximum(high - low, 1e-9), grid, p.fit_maxiter)
        stale = 0
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(rng.integers(2**62)))
            for _ in range(p.max_iterations):
                targets = scalarise(measure.powers_w, p.objective, p.uniformity_weight)
                in_box = np.all((measure.poses_v >= low - 1e-9) & (measure.poses_v <= high + 1e-9),
                                axis=1)
                best_before = float(targets.max())
                values = surrogate.acquisition(measure.poses_v[in_box], targets[in_box])
                values[_nearest(grid, measure.poses_v[in_box], high - low)] = -math.inf
                measure(*grid[int(torch.argmax(values))])
                new = scalarise(measure.powers_w, p.objective, p.uniformity_weight)
                stale = 0 if new[-1] > best_before else stale + 1
                if stale >= p.patience:
                    break
        targets = scalarise(measure.powers_w, p.objective, p.uniformity_weight)
        measure.move(*measure.poses_v[int(np.argmax(targets))])

    def max_steps(self) -> int:
        p = self.params
        return p.seed_steps() + p.n_initial + p.max_iterations


def _feasible_grid(low: np.ndarray, high: np.ndarray, p: ArrayBO.Params,
                   bounds_v: tuple[float, float]) -> np.ndarray:
    """Candidate poses on the box grid whose actuators lie inside the travel."""
    steps = (p.candidate_step_v, p.candidate_step_v, p.candidate_d_step_v)
    axes = []
    for lo, hi, step in zip(low, high, steps):
        axis = np.arange(lo, hi + 1e-9, step)
        axes.append(axis if hi - axis[-1] <= 1e-9 else np.append(axis, hi))
    x, y, d = np.meshgrid(*axes, indexing="ij")
    ok = (y - 0.5 * np.abs(d) >= bounds_v[0] - 1e-9) & (y + 0.5 * np.abs(d) <= bounds_v[1] + 1e-9)
    return np.column_stack([x[ok], y[ok], d[ok]])


def _nearest(grid: np.ndarray, poses_v: np.ndarray, span_v: np.ndarray) -> torch.Tensor:
    """Index of the grid candidate nearest each pose (scaled by the box span)."""
    scale = np.maximum(span_v, 1e-9)
    distance = (((grid[None, :, :] - poses_v[:, None, :]) / scale) ** 2).sum(axis=2)
    return torch.as_tensor(np.unique(distance.argmin(axis=1)))
