"""The GP surrogate and Expected Improvement of the BO aligners (:class:`Surrogate`).

The surrogate (:class:`Surrogate`) is built for speed without giving up the
exact model (per-decision figures against a plain BoTorch loop:
``docs/bo_speed.md``, ``bench/bench_bo.py``):

* inputs are scaled to the unit square of the search box by hand (the box is
  fixed, so a ``Normalize`` transform would only add work); outcomes are
  standardized as BoTorch's ``Standardize`` does (after ``log(power + floor)``
  with ``outcome_transform="log"``: BoTorch's ``Log`` transform would make the
  posterior non-Gaussian and analytic EI impossible);
* each iteration's fit is warm-started from the previous iteration's fitted
  hyperparameters and L-BFGS-B is capped at ``fit_maxiter`` iterations; the
  optimisation thus continues across iterations instead of restarting from the
  priors. The first fit (nothing to warm-start from) runs at BoTorch's
  defaults. With ``gp_backend="closed_form"`` (default) the fit is BoTorch's
  (same MAP objective of the default ``SingleTaskGP``, same bounds, same SciPy
  L-BFGS-B) with the objective and gradient in closed form
  (:mod:`algorithms.gp`, equal to GPyTorch's to ~1e-15, tested); a fit BoTorch
  would retry (a search neither converged nor capped, a covariance not
  positive definite) is handed to ``fit_gpytorch_mll`` with its retry policy;
  if every attempt fails, the warm-started hyperparameters are used as they
  are. ``gp_backend="botorch"`` runs ``fit_gpytorch_mll`` every time (the
  previous default; same traces on the tests, nearly all of the default
  suite's runs identical, the rest differ by floating-point divergence of the
  chained warm starts: ``docs/bo_speed.md``). :attr:`Surrogate.model` is
  always the BoTorch ``SingleTaskGP`` with the fitted hyperparameters;
* with ``candidate_strategy="grid"`` (default) the acquisition is evaluated on a
  dense grid over the box (``candidate_step_v``): the exact GP posterior mean
  and variance in closed form (:class:`algorithms.gp.Posterior`, using the RBF
  kernel's separability on the grid), untransformed, then BoTorch's EI / LogEI
  formulae (:mod:`algorithms.botorch_compat`). It equals BoTorch's
  ``ExpectedImprovement`` on the same points (tested) at a fraction of the cost
  of the batched ``posterior`` call. ``"optimize_acqf"`` uses
  ``ExpectedImprovement`` / ``LogExpectedImprovement`` with ``optimize_acqf``.

Already-measured points: with the grid strategy and ``skip_measured=True``
(default) the grid point nearest each observation is masked out, so EI picks
the best point not yet measured. Without the mask EI on a noisy GP often keeps
choosing the best observed point (its posterior mean sits above ``best_f``),
each repeat brings no improvement and ``patience`` ends the run early (what
it cost Global BO: ``docs/bo_speed.md``). ``optimize_acqf`` (and ``skip_measured=False``)
take EI's choice as it is, repeats included; a repeat that brings no
improvement counts toward ``patience`` like any other.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch
from botorch.acquisition.analytic import ExpectedImprovement, LogExpectedImprovement
from botorch.exceptions.errors import ModelFittingError
from botorch.exceptions.warnings import InputDataWarning, NumericsWarning
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from botorch.optim import optimize_acqf
from gpytorch.mlls import ExactMarginalLogLikelihood

from algorithms import gp
from algorithms.bo_params import BayesianLoopParams
from algorithms.botorch_compat import (
    cached_threadpool_limits,
    closed_form_supported,
    ei_helper,
    lean_fitting,
    log_ei_helper,
)
from algorithms.stage import Observation

DTYPE = torch.float64
#: A box is ``((x_low_v, x_high_v), (y_low_v, y_high_v))``.
Box = tuple[tuple[float, float], tuple[float, float]]

class Surrogate:
    """The GP + acquisition of one BO run, warm-started from one fit to the next.

    With ``gp_backend="closed_form"`` (default) the hyperparameters are fitted
    by :mod:`algorithms.gp` (BoTorch's objective and L-BFGS-B in closed form)
    and the grid posterior is computed there too; any fit that would make
    BoTorch retry or fail (a search that neither converges nor reaches its cap,
    a covariance not positive definite) is redone by ``fit_gpytorch_mll``
    itself, so BoTorch's retry policy decides those. ``"botorch"`` fits every
    time with ``fit_gpytorch_mll`` (the reference path). Either way
    :attr:`model` is the BoTorch ``SingleTaskGP`` with the fitted
    hyperparameters.

    Args:
        box: the search box in volts; the model works on its unit square.
        params: the loop hyperparameters.
    """

    def __init__(self, box: Box, params: BayesianLoopParams) -> None:
        self.params = params
        self._low_v = np.array([box[0][0], box[1][0]])
        self._span_v = np.array([box[0][1] - box[0][0], box[1][1] - box[1][0]])
        self._axes_v = _candidate_axes_v(box, params.candidate_step_v)
        self._axes = [(a - lo) / sp for a, lo, sp in zip(self._axes_v, self._low_v, self._span_v)]
        self._raw: np.ndarray | None = None
        self._fits = 0
        #: Hyperparameter optimisations run so far (first fit included).
        self.fit_count = 0
        self._model: SingleTaskGP | None = None
        self._data: tuple[np.ndarray, np.ndarray] | None = None
        self.posterior: gp.Posterior | None = None
        #: Both private-API checks passed (else BoTorch's own fit and EI are used).
        self.closed_form = closed_form_supported()

    def suggest(self, observations: list[Observation]) -> tuple[float, float]:
        """Fit the GP to ``observations`` and return the EI-maximising point (V).

        BLAS runs on one thread meanwhile (as BoTorch's own fits do): the
        matrices are tiny, and on a busy machine threaded BLAS made each
        closed-form fit many times slower.
        """
        with cached_threadpool_limits(1, "blas"):
            return self._suggest(observations)

    def _suggest(self, observations: list[Observation]) -> tuple[float, float]:
        best_f = self.fit(observations)
        if self.params.candidate_strategy == "grid":
            values = self.grid_acquisition(best_f)
            if self.params.skip_measured:
                self.mask_measured(values, observations)
            unit = self.grid_unit(int(torch.argmax(values)))
        else:
            unit = self._optimize_acqf(best_f).numpy()
        return self.to_volts(unit)

    def unit(self, points_v: np.ndarray) -> np.ndarray:
        """Points in volts mapped to the unit square of the box."""
        return (np.asarray(points_v, dtype=float) - self._low_v) / self._span_v

    def to_volts(self, unit: np.ndarray) -> tuple[float, float]:
        """A point of the unit square in volts of the box."""
        x_v, y_v = (self._low_v + unit * self._span_v).tolist()
        return x_v, y_v

    def grid_unit(self, index: int) -> np.ndarray:
        """Grid point ``index`` (x-major flat order) in the unit square."""
        ny = len(self._axes[1])
        return np.array([self._axes[0][index // ny], self._axes[1][index % ny]])

    def grid_v(self) -> np.ndarray:
        """``(n, 2)`` candidate grid in volts, x-major flat order."""
        x_v, y_v = np.meshgrid(*self._axes_v, indexing="ij")
        return np.column_stack([x_v.reshape(-1), y_v.reshape(-1)])

    def mask_measured(self, values: torch.Tensor, observations: list[Observation]) -> None:
        """Set the value of the grid point nearest each observation to -inf (unless all are)."""
        measured = self._nearest_grid_index(observations)
        if len(measured) < len(values):
            values[measured] = -math.inf

    def _nearest_grid_index(self, observations: list[Observation]) -> torch.Tensor:
        """Flat grid index of the candidate nearest each observation."""
        x_axis, y_axis = self._axes_v
        xs = np.array([o.x_v for o in observations])
        ys = np.array([o.y_v for o in observations])
        ix = np.abs(xs[:, None] - x_axis[None, :]).argmin(axis=1)
        iy = np.abs(ys[:, None] - y_axis[None, :]).argmin(axis=1)
        return torch.as_tensor(np.unique(ix * len(y_axis) + iy))

    def _training_data(self, observations: list[Observation]) -> tuple[np.ndarray, np.ndarray]:
        data = np.array(observations, dtype=float)
        train_x = (data[:, :2] - self._low_v) / self._span_v
        power_w = data[:, 2]
        if self.params.outcome_transform == "log":
            floor_w = self.params.log_floor_rel * float(power_w.max()) or math.ulp(0.0)
            power_w = np.log(power_w + floor_w)
        return train_x, power_w

    def fit(self, observations: list[Observation]) -> torch.Tensor:
        """Fit the GP to ``observations``; return ``best_f`` (model outcome units)."""
        train_x, train_y = self._training_data(observations)
        self._data = (train_x, train_y)
        self._model = None
        if not self.closed_form:
            return self._fit_reference()
        if self._raw is not None:
            self._fits += 1
            refit = self._fits % self.params.refit_every == 0
        else:
            refit = True
        y_std, mean_y, std_y = gp.standardize(train_y)
        if refit:
            self.fit_count += 1
            self._raw = self._fit_raw(train_x, y_std)
        self.posterior = gp.Posterior(train_x, y_std, gp.Hyper(self._raw), mean_y, std_y)
        return torch.tensor(train_y.max(), dtype=DTYPE)

    def _fit_raw(self, train_x: np.ndarray, y_std: np.ndarray) -> np.ndarray:
        spec = gp.model_spec()
        first = self._raw is None
        if self.params.gp_backend == "closed_form":
            start = np.array(spec.initial_raw) if first else self._raw
            try:
                maxiter = None if first else self.params.fit_maxiter
                return gp.fit(train_x, y_std, start, maxiter, spec)
            except gp.GPFitError:
                pass  # BoTorch decides: its retries from the priors, or the warm start kept
        with lean_fitting():
            model = self._botorch_fit(first)
        return gp.Hyper.from_state_dict(dict(model.named_parameters()), spec).raw

    def _fit_reference(self) -> torch.Tensor:
        """BoTorch's own fit from its priors (no private API); ``best_f`` in outcome units."""
        self.fit_count += 1
        self.posterior = None
        model = self._new_model(None)
        try:
            fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
        except ModelFittingError:
            pass  # BoTorch's retries failed: keep the prior hyperparameters
        self._model = model.eval()
        return torch.tensor(self._data[1].max(), dtype=DTYPE)

    def _botorch_fit(self, first: bool) -> SingleTaskGP:
        model = self._new_model(None if first else self._raw)
        optimizer_kwargs = {} if first else {"options": {"maxiter": self.params.fit_maxiter}}
        mll = ExactMarginalLogLikelihood(model.likelihood, model)
        try:
            fit_gpytorch_mll(mll, optimizer_kwargs=optimizer_kwargs)
        except ModelFittingError:
            model.eval()  # keep the warm-started (or prior) hyperparameters
        return model

    def _new_model(self, raw: np.ndarray | None) -> SingleTaskGP:
        train_x, train_y = self._data
        with warnings.catch_warnings():
            # constant power (no light anywhere yet) is legitimate; Standardize copes
            warnings.simplefilter("ignore", InputDataWarning)
            model = SingleTaskGP(
                torch.from_numpy(train_x),
                torch.from_numpy(train_y).unsqueeze(-1),
                outcome_transform=Standardize(m=1),
            )
        if raw is not None:
            model.load_state_dict(gp.Hyper(raw).state_dict(), strict=False)
        return model

    @property
    def model(self) -> SingleTaskGP:
        """The BoTorch ``SingleTaskGP`` of the last fit (built on first use), in eval mode."""
        if self._model is None:
            self._model = self._new_model(self._raw).eval()
        return self._model

    @torch.no_grad()
    def grid_mean_variance(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Exact GP posterior mean and variance (model outcome units) at ``points``.

        Args:
            points: ``n x 2`` points in the unit square of the box.

        Returns:
            Mean and variance of the latent function, each ``n x 1``, after the
            model's outcome untransform (so in power, or log-power, units).
        """
        mean, var = self.posterior.at(np.asarray(points, dtype=float))
        return torch.from_numpy(mean).unsqueeze(-1), torch.from_numpy(var).unsqueeze(-1)

    def grid_ei(self, best_f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Standardized improvement ``u`` and ``sigma`` on every grid candidate."""
        mean, var = self.posterior.on_grid(*self._axes)
        sigma = torch.from_numpy(np.sqrt(var))
        return (torch.from_numpy(mean) - best_f) / sigma, sigma

    def grid_acquisition(self, best_f: torch.Tensor) -> torch.Tensor:
        """EI (or LogEI) on every grid candidate, one value each (model outcome units)."""
        if not self.closed_form:
            return self._reference_grid_acquisition(best_f)
        u, sigma = self.grid_ei(best_f)
        if self.params.acquisition == "logei":
            return log_ei_helper(u) + sigma.log()
        return sigma * ei_helper(u)

    @property
    def grid(self) -> torch.Tensor:
        """Candidate grid, ``n x 2`` in the unit square of the box."""
        return torch.cartesian_prod(*(torch.as_tensor(a, dtype=DTYPE) for a in self._axes))

    @torch.no_grad()
    def _reference_grid_acquisition(self, best_f: torch.Tensor) -> torch.Tensor:
        """BoTorch's ``ExpectedImprovement`` / ``LogExpectedImprovement`` on the grid."""
        acqf = self._acquisition_function(best_f)
        return torch.cat([acqf(chunk.unsqueeze(-2)) for chunk in self.grid.split(4096)])

    def _acquisition_function(self, best_f: torch.Tensor) -> ExpectedImprovement:
        acqf_class = (
            LogExpectedImprovement if self.params.acquisition == "logei" else ExpectedImprovement
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumericsWarning)  # legacy-EI advice
            return acqf_class(self.model, best_f=best_f)

    def _optimize_acqf(self, best_f: torch.Tensor) -> torch.Tensor:
        acqf = self._acquisition_function(best_f)
        bounds = torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=DTYPE)
        candidate, _ = optimize_acqf(
            acqf,
            bounds=bounds,
            q=1,
            num_restarts=self.params.acqf_num_restarts,
            raw_samples=self.params.acqf_raw_samples,
        )
        return candidate.detach().squeeze(0)


def _candidate_axes_v(box: Box, step_v: float) -> list[np.ndarray]:
    """Per-axis candidate voltages at ``step_v`` over ``box``, both edges included."""
    axes = []
    for low, high in box:
        axis = np.arange(low, high + 1e-9, step_v)
        if high - axis[-1] > 1e-9:
            axis = np.append(axis, high)
        axes.append(axis)
    return axes
