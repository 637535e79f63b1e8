"""BoTorch's default ``SingleTaskGP`` in closed form: its fit and its posterior on a grid, fast.

The BO aligners' model is BoTorch's ``SingleTaskGP(train_x, train_y,
outcome_transform=Standardize(m=1))`` on 2-D inputs in the unit square: a
constant mean, an ARD RBF kernel (no output scale), Gaussian noise, the
log-normal priors BoTorch puts on the length scales and the noise, and their
lower bounds (BoTorch 0.18 enforces them as L-BFGS-B bounds on untransformed
parameters, no softplus). Each fit maximises
the same objective as ``fit_gpytorch_mll`` on an ``ExactMarginalLogLikelihood``
(log marginal likelihood plus log priors, divided by ``n``) over the same raw
parameters with the same SciPy L-BFGS-B, but the objective and its gradient are
evaluated here in closed form (Rasmussen & Williams eq. 2.30 and 5.9) with
numpy, far cheaper than through GPyTorch's autograd graph (figures:
``docs/bo_speed.md``, ``bench/bench_bo.py``). The model stays BoTorch's: :func:`botorch_model`
builds the ``SingleTaskGP`` with these hyperparameters, the tests pin that its
posterior, EI and marginal likelihood equal the numbers computed here.

The posterior on a candidate grid (a Cartesian product of two axes) uses the
RBF kernel's separability: the cross-covariance of every grid point with the
data is ``kx[i, k] * ky[j, k]``, so only ``(nx + ny) n`` exponentials are taken
instead of ``nx ny n``, and mean and variance come from two small matrix
products (:meth:`Posterior.on_grid`, rather than forming the cross-covariance
on the whole grid).

The priors and constraints are read from a ``SingleTaskGP`` built once
(:func:`model_spec`), so a BoTorch that changes them changes them here too;
the kernel family is checked there.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch
from scipy.linalg import cho_solve, solve_triangular
from scipy.linalg.lapack import dpotrf, dtrtri
from scipy.optimize import minimize

from algorithms.errors import GPFitError

_LOG_2PI = math.log(2.0 * math.pi)
_HALF_LOG_2PI = math.log(math.sqrt(2.0 * math.pi))  # as torch's Normal.log_prob has it
#: BoTorch's test for "L-BFGS-B stopped at its iteration / evaluation cap" (not a failure).
_CAP_MESSAGE = re.compile(
    "TOTAL NO. (of|OF) (ITERATIONS REACHED LIMIT|(f AND g|F,G) EVALUATIONS EXCEEDS LIMIT)"
)


@dataclass(frozen=True)
class ModelSpec:
    """Priors and constraints of BoTorch's default 2-D ``SingleTaskGP``.

    Attributes:
        noise_floor: lower bound of the noise variance (standardized units).
        lengthscale_floor: lower bound of each length scale (unit-square units).
            (Raw parameters are the values themselves: no transform.)
        noise_loc, noise_scale: log-normal prior of the noise variance.
        lengthscale_loc, lengthscale_scale: log-normal prior of each length scale.
        noise_log_scale, noise_var, lengthscale_log_scale, lengthscale_var: ``log(scale)``
            and ``scale ** 2`` as torch computes them from the priors' float32 tensors
            (so the prior terms agree with GPyTorch's to the last bits).
        initial_raw: the raw parameters of a fresh model
            ``(raw_noise, raw_constant, raw_lengthscale_x, raw_lengthscale_y)``.
    """

    noise_floor: float
    lengthscale_floor: float
    noise_loc: float
    noise_scale: float
    lengthscale_loc: float
    lengthscale_scale: float
    noise_log_scale: float
    noise_var: float
    lengthscale_log_scale: float
    lengthscale_var: float
    initial_raw: tuple[float, float, float, float]


@lru_cache(maxsize=1)
def model_spec() -> ModelSpec:
    """Read the priors and constraints off a fresh BoTorch ``SingleTaskGP`` (once).

    Raises:
        GPFitError: BoTorch's default model is not the one modelled here.
    """
    from botorch.models import SingleTaskGP
    from gpytorch.kernels import RBFKernel
    from gpytorch.means import ConstantMean
    from gpytorch.priors import LogNormalPrior

    x = torch.rand(3, 2, dtype=torch.float64)
    model = SingleTaskGP(x, torch.rand(3, 1, dtype=torch.float64))
    kernel, noise = model.covar_module, model.likelihood.noise_covar
    shape_ok = (
        type(kernel) is RBFKernel
        and type(model.mean_module) is ConstantMean
        and isinstance(kernel.lengthscale_prior, LogNormalPrior)
        and isinstance(noise.noise_prior, LogNormalPrior)
        and kernel.ard_num_dims == 2
        # GPyTorch private: a constraint with no transform is enforced by the optimizer bounds
        and kernel.raw_lengthscale_constraint._transform is None
        and noise.raw_noise_constraint._transform is None
    )
    if not shape_ok:
        raise GPFitError(
            "BoTorch's default SingleTaskGP is no longer a constant mean + ARD RBF kernel "
            "with log-normal priors and untransformed bounded parameters "
            f"(got {type(model.mean_module).__name__}, "
            f"{type(kernel).__name__}); algorithms/gp.py must follow it"
        )
    lengthscale_prior, noise_prior = kernel.lengthscale_prior, noise.noise_prior
    return ModelSpec(
        noise_floor=float(noise.raw_noise_constraint.lower_bound),
        lengthscale_floor=float(kernel.raw_lengthscale_constraint.lower_bound),
        noise_loc=float(noise_prior.loc),
        noise_scale=float(noise_prior.scale),
        lengthscale_loc=float(lengthscale_prior.loc),
        lengthscale_scale=float(lengthscale_prior.scale),
        noise_log_scale=float(noise_prior.scale.log()),
        noise_var=float(noise_prior.scale**2),
        lengthscale_log_scale=float(lengthscale_prior.scale.log()),
        lengthscale_var=float(lengthscale_prior.scale**2),
        initial_raw=(
            float(noise.raw_noise.detach()),
            float(model.mean_module.raw_constant.detach()),
            *kernel.raw_lengthscale.detach().reshape(-1).tolist(),
        ),
    )


def standardize(y: np.ndarray) -> tuple[np.ndarray, float, float]:
    """BoTorch's ``Standardize(m=1)``: ``(y - mean) / std`` with its n = 1 and tiny-std rules.

    Returns:
        The standardized outcomes, the mean and the std.
    """
    mean = float(y.mean())
    std = float(y.std(ddof=1)) if len(y) > 1 else 1.0
    if not std >= 1e-8:
        std = 1.0
    return (y - mean) / std, mean, std


class Hyper:
    """Hyperparameters from the raw vector ``(noise, constant, ls_x, ls_y)`` (no transform)."""

    def __init__(self, raw: np.ndarray, spec: ModelSpec | None = None) -> None:
        self.raw = np.asarray(raw, dtype=float)
        self.noise = float(self.raw[0])
        self.constant = float(self.raw[1])
        self.lengthscale = self.raw[2:]

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The ``SingleTaskGP`` state-dict entries of these raw parameters."""
        r = torch.as_tensor(self.raw, dtype=torch.float64)
        return {
            "likelihood.noise_covar.raw_noise": r[0:1].clone(),
            "mean_module.raw_constant": r[1].clone(),
            "covar_module.raw_lengthscale": r[2:].reshape(1, 2).clone(),
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, torch.Tensor], spec: ModelSpec) -> Hyper:
        """Inverse of :meth:`state_dict`."""
        raw = np.array(
            [
                float(state["likelihood.noise_covar.raw_noise"].detach().reshape(-1)[0]),
                float(state["mean_module.raw_constant"].detach()),
                *state["covar_module.raw_lengthscale"].detach().reshape(-1).tolist(),
            ]
        )
        return cls(raw, spec)


class Objective:
    """Negative (log marginal likelihood + log priors) / n and its gradient in the raw parameters.

    Args:
        x: ``(n, 2)`` inputs in the unit square.
        y: ``(n,)`` standardized outcomes.
        spec: the model's priors and constraints.
    """

    def __init__(self, x: np.ndarray, y: np.ndarray, spec: ModelSpec) -> None:
        self.y = y
        self.spec = spec
        self.sq = (x[None, :, :] - x[:, None, :]) ** 2  # (n, n, 2) squared differences
        self.sq_flat = self.sq.reshape(-1, 2)
        self.n = len(y)
        self.eye = np.eye(self.n)

    def __call__(self, raw: np.ndarray) -> tuple[float, np.ndarray]:
        spec, n = self.spec, self.n
        noise, constant, lengthscale = float(raw[0]), float(raw[1]), raw[2:]
        kernel = np.exp(-0.5 * (self.sq / (lengthscale * lengthscale)).sum(-1))
        kernel_noisy = kernel + noise * self.eye
        chol, info = dpotrf(kernel_noisy, lower=1, clean=1)
        if info != 0:
            raise GPFitError(f"covariance not positive definite at noise {noise:.3g}")
        chol_inv, info = dtrtri(chol, lower=1)
        if info != 0:
            raise GPFitError(f"covariance not invertible at noise {noise:.3g}")
        inverse = chol_inv.T @ chol_inv
        resid = self.y - constant
        alpha = inverse @ resid
        log_ml = -0.5 * resid @ alpha - np.log(np.diag(chol)).sum() - 0.5 * n * _LOG_2PI
        w = np.outer(alpha, alpha) - inverse
        d_lengthscale = 0.5 * ((w * kernel).reshape(-1) @ self.sq_flat) / lengthscale**3
        values = np.array([noise, lengthscale[0], lengthscale[1]])
        locs = np.array([spec.noise_loc, spec.lengthscale_loc, spec.lengthscale_loc])
        log_scales = np.array(
            [spec.noise_log_scale, spec.lengthscale_log_scale, spec.lengthscale_log_scale]
        )
        variances = np.array([spec.noise_var, spec.lengthscale_var, spec.lengthscale_var])
        log_v = np.log(values)
        d = log_v - locs
        log_prior = float((-(d * d) / (2.0 * variances) - log_scales - _HALF_LOG_2PI - log_v).sum())
        d_prior = -1.0 / values - d / (variances * values)
        grad = np.empty(4)
        grad[0] = 0.5 * w.trace() + d_prior[0]
        grad[1] = alpha.sum()
        grad[2:] = d_lengthscale + d_prior[1:]
        return -(log_ml + log_prior) / n, -grad / n


def fit(
    x: np.ndarray, y: np.ndarray, raw0: np.ndarray, maxiter: int | None, spec: ModelSpec
) -> np.ndarray:
    """Maximise the MAP objective from ``raw0`` with L-BFGS-B, as ``fit_gpytorch_mll`` does.

    Args:
        x: ``(n, 2)`` inputs in the unit square.
        y: ``(n,)`` standardized outcomes.
        raw0: starting raw parameters.
        maxiter: L-BFGS-B iteration cap (``None``: SciPy's default, BoTorch's first fit).
        spec: the model's priors and constraints.

    Returns:
        The fitted raw parameters.

    Raises:
        GPFitError: the search ended other than converged or at its cap (where
            BoTorch would retry from the priors), or hit a non-PD covariance.
    """
    options = None if maxiter is None else {"maxiter": maxiter}
    bounds = [(spec.noise_floor, None), (None, None)] + [(spec.lengthscale_floor, None)] * 2
    result = minimize(
        Objective(x, y, spec), raw0, jac=True, method="L-BFGS-B", bounds=bounds, options=options
    )
    if not (result.success or _CAP_MESSAGE.search(str(result.message))):
        raise GPFitError(f"L-BFGS-B stopped: {result.message}")
    if not np.all(np.isfinite(result.x)):
        raise GPFitError(f"L-BFGS-B returned non-finite parameters {result.x}")
    return result.x


class Posterior:
    """The exact posterior of the fitted GP, ready for many test points.

    Args:
        x: ``(n, 2)`` training inputs in the unit square.
        y: ``(n,)`` standardized outcomes.
        hyper: the hyperparameters.
        mean_y, std_y: the ``Standardize`` constants (posterior returned in outcome units).
    """

    def __init__(
        self, x: np.ndarray, y: np.ndarray, hyper: Hyper, mean_y: float, std_y: float
    ) -> None:
        self.x, self.hyper, self.mean_y, self.std_y = x, hyper, mean_y, std_y
        sq = (x[None, :, :] - x[:, None, :]) ** 2
        kernel = np.exp(-0.5 * (sq / hyper.lengthscale**2).sum(-1))
        self.chol = np.linalg.cholesky(kernel + hyper.noise * np.eye(len(y)))
        self.alpha = cho_solve((self.chol, True), y - hyper.constant)
        self.chol_inv = solve_triangular(self.chol, np.eye(len(y)), lower=True)
        self.inverse = self.chol_inv.T @ self.chol_inv

    def _axis_kernel(self, axis: np.ndarray, dim: int) -> np.ndarray:
        d = (axis[:, None] - self.x[None, :, dim]) / self.hyper.lengthscale[dim]
        return np.exp(-0.5 * d * d)

    def _untransform(self, mean: np.ndarray, quad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        var = np.maximum(1.0 - quad, 1e-12)
        return self.mean_y + self.std_y * (self.hyper.constant + mean), var * self.std_y**2

    def on_grid(self, x_axis: np.ndarray, y_axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance of the latent function on ``x_axis x y_axis`` (x-major, flat).

        With ``k(g_ij, x_k) = kx[i, k] ky[j, k]`` the mean is ``(kx * alpha) ky^T``
        and the explained variance ``k^T K^-1 k`` is ``Px Py^T`` with
        ``Px[i, (k, l)] = kx[i, k] kx[i, l] K^-1[k, l]`` and ``Py[j, (k, l)] = ky[j, k]
        ky[j, l]``: two small matrix products instead of an ``nx ny x n`` one.

        Args:
            x_axis, y_axis: grid axes in the unit square.

        Returns:
            ``(nx ny,)`` means and variances in outcome units.
        """
        kx, ky = self._axis_kernel(x_axis, 0), self._axis_kernel(y_axis, 1)
        n = len(self.alpha)
        px = (kx[:, :, None] * kx[:, None, :]).reshape(len(x_axis), n * n)
        px *= self.inverse.reshape(-1)
        py = (ky[:, :, None] * ky[:, None, :]).reshape(len(y_axis), n * n)
        mean = ((kx * self.alpha) @ ky.T).reshape(-1)
        return self._untransform(mean, (px @ py.T).reshape(-1))

    def at(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance (outcome units) at ``(m, 2)`` points in the unit square."""
        cross = self._axis_kernel(points[:, 0], 0) * self._axis_kernel(points[:, 1], 1)
        v = cross @ self.chol_inv.T
        return self._untransform(cross @ self.alpha, np.einsum("ij,ij->i", v, v))
