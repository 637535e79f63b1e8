"""Local BO and Global BO on BoTorch (paper Algorithms 4 and 5).

Both aligners share one loop (:func:`bayesian_loop`): fit a BoTorch
``SingleTaskGP`` to the observations inside the search box, pick the next point
by Expected Improvement (paper Eq. 4), measure it, stop after ``patience``
iterations without improvement of the best observed power, then move to the
best OBSERVED point.

The surrogate (:class:`Surrogate`) is built for speed without giving up the
exact model:

* inputs are scaled to the unit square of the search box by hand (the box is
  fixed, so a ``Normalize`` transform would only add work); outcomes go
  through BoTorch's ``Standardize`` (after ``log(power + floor)`` with
  ``outcome_transform="log"``: BoTorch's ``Log`` transform would make the
  posterior non-Gaussian and analytic EI impossible);
* each iteration's fit is warm-started from the previous iteration's fitted
  hyperparameters (the new model loads them before ``fit_gpytorch_mll``) and
  L-BFGS-B is capped at ``fit_maxiter`` iterations; the optimisation thus
  continues across iterations instead of restarting from the priors. The first
  fit (nothing to warm-start from) runs at BoTorch's defaults. BoTorch's
  retry-on-failure policy is kept; if every attempt fails, the warm-started
  hyperparameters are used as they are;
* with ``candidate_strategy="grid"`` (default) the acquisition is evaluated on a
  dense grid over the box (``candidate_step_v``) in one tensor operation: the
  exact GP posterior mean and variance (Rasmussen & Williams, Algorithm 2.1, on
  the fitted model's own mean, kernel and likelihood), untransformed by the
  model's ``Standardize``, then BoTorch's EI / LogEI formulae. It equals
  BoTorch's ``ExpectedImprovement`` on the same points (tested) at a fraction
  of the cost of the batched ``posterior`` call. ``"optimize_acqf"`` uses
  ``ExpectedImprovement`` / ``LogExpectedImprovement`` with ``optimize_acqf``.

Already-measured points: with the grid strategy and ``skip_measured=True``
(default) the grid point nearest each observation is masked out, so EI picks
the best point not yet measured. Without the mask EI on a noisy GP often keeps
choosing the best observed point (its posterior mean sits above ``best_f``),
each repeat brings no improvement and ``patience`` ends the run early: on the
bench's real scenarios Global BO succeeded in 79 % of runs unmasked against
100 % with ``optimize_acqf``. ``optimize_acqf`` (and ``skip_measured=False``)
take EI's choice as it is, repeats included; a repeat that brings no
improvement counts toward ``patience`` like any other.

Randomness (random box points, Latin hypercube, BoTorch's fit retries and
``optimize_acqf`` restarts) all comes from the ``rng`` given to ``_search``:
torch is reseeded from it inside a forked RNG state, so a seed reproduces the
trace exactly and the global torch RNG is left untouched.
"""

from __future__ import annotations

import math
import threading
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from typing import Literal

import numpy as np
import torch
from botorch.acquisition.analytic import (
    ExpectedImprovement,
    LogExpectedImprovement,
    _ei_helper,
    _log_ei_helper,
)
from botorch.exceptions.errors import ModelFittingError
from botorch.exceptions.warnings import InputDataWarning, NumericsWarning
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from botorch.optim import optimize_acqf
from botorch.optim.utils import timeout as botorch_timeout
from gpytorch import settings as gpytorch_settings
from gpytorch.mlls import ExactMarginalLogLikelihood
from pydantic import Field
from scipy.stats import qmc
from threadpoolctl import ThreadpoolController

from algorithms.base import Aligner, AlignerParams, register
from algorithms.cross import CrossSeedParams, seed_cross_scan
from algorithms.stage import Observation, Stage, best_of, clip_v, sample

DTYPE = torch.float64
#: A box is ``((x_low_v, x_high_v), (y_low_v, y_high_v))``.
Box = tuple[tuple[float, float], tuple[float, float]]


class BayesianLoopParams(AlignerParams):
    """Hyperparameters shared by both BO aligners (the GP / EI loop)."""

    n_initial: int = Field(8, ge=1, description="Initial design points before the EI loop.")
    max_iterations: int = Field(70, ge=0, description="Maximum EI iterations (measurements).")
    patience: int = Field(
        6, ge=1, description="Stop after this many EI iterations without improvement."
    )
    min_improvement_rel: float = Field(
        0.0,
        ge=0.0,
        description="An iteration improves if its power exceeds best * (1 + this); "
        "0 means any strict improvement.",
    )
    acquisition: Literal["ei", "logei"] = Field(
        "ei", description="Acquisition: Expected Improvement (paper Eq. 4) or LogEI."
    )
    outcome_transform: Literal["standardize", "log"] = Field(
        "standardize",
        description="Model power standardised, or log(power + floor) standardised.",
    )
    log_floor_rel: float = Field(
        1e-3,
        gt=0.0,
        description="Floor of the log transform as a fraction of the best observed power.",
    )
    candidate_strategy: Literal["grid", "optimize_acqf"] = Field(
        "grid", description="Maximise EI on a dense grid, or with BoTorch optimize_acqf."
    )
    candidate_step_v: float = Field(
        1.0, gt=0.0, le=60.0, description="Spacing (V) of the candidate grid."
    )
    acqf_num_restarts: int = Field(
        4, ge=1, description="optimize_acqf: number of L-BFGS restarts."
    )
    acqf_raw_samples: int = Field(
        128, ge=1, description="optimize_acqf: raw samples for the initial conditions."
    )
    skip_measured: bool = Field(
        True,
        description="Grid strategy: never propose the grid point nearest an existing "
        "observation (re-measuring it rarely informs and exhausts patience).",
    )
    fit_maxiter: int = Field(
        4, ge=1, description="L-BFGS-B iteration cap of each warm-started GP fit."
    )
    refit_every: int = Field(
        1,
        ge=1,
        description="Optimise the GP hyperparameters every this many iterations; in "
        "between, the GP is conditioned on the new data with the last hyperparameters.",
    )


class LocalBOParams(CrossSeedParams, BayesianLoopParams):
    """Local BO (Algorithm 4): seed cross-scan, then BO in a box around its best point."""

    box_half_width_v: float = Field(
        20.0, gt=0.0, description="Half width (V) of the search box around the seed's best."
    )
    n_initial: int = Field(
        10, ge=1, description="Points in the box (seed points included) before the EI loop."
    )
    max_iterations: int = Field(100, ge=0, description="Maximum EI iterations (measurements).")
    patience: int = Field(
        8, ge=1, description="Stop after this many EI iterations without improvement."
    )


class GlobalBOParams(BayesianLoopParams):
    """Global BO (Algorithm 5): Latin hypercube over the whole range, then BO."""


class Surrogate:
    """The GP + acquisition of one BO run, warm-started from one fit to the next.

    Args:
        box: the search box in volts; the model works on its unit square.
        params: the loop hyperparameters.
    """

    def __init__(self, box: Box, params: BayesianLoopParams) -> None:
        self.params = params
        self._low_v = torch.tensor([box[0][0], box[1][0]], dtype=DTYPE)
        self._span_v = torch.tensor([box[0][1] - box[0][0], box[1][1] - box[1][0]], dtype=DTYPE)
        self._axes_v = _candidate_axes_v(box, params.candidate_step_v)
        grid_v = torch.cartesian_prod(*(torch.as_tensor(a, dtype=DTYPE) for a in self._axes_v))
        self._grid = (grid_v - self._low_v) / self._span_v
        self._hyperparameters: dict[str, torch.Tensor] | None = None
        self._fits = 0
        self.model: SingleTaskGP | None = None

    def suggest(self, observations: list[Observation]) -> tuple[float, float]:
        """Fit the GP to ``observations`` and return the EI-maximising point (V)."""
        train_x, train_y = self._training_data(observations)
        self.model = self._fit(train_x, train_y)
        best_f = train_y.max()
        if self.params.candidate_strategy == "grid":
            values = self.grid_acquisition(best_f)
            if self.params.skip_measured:
                measured = self._nearest_grid_index(observations)
                if len(measured) < len(values):
                    values[measured] = -math.inf
            unit = self._grid[int(torch.argmax(values))]
        else:
            unit = self._optimize_acqf(best_f)
        x_v, y_v = (self._low_v + unit * self._span_v).tolist()
        return x_v, y_v

    def _nearest_grid_index(self, observations: list[Observation]) -> torch.Tensor:
        """Flat grid index of the candidate nearest each observation."""
        x_axis, y_axis = self._axes_v
        xs = np.array([o.x_v for o in observations])
        ys = np.array([o.y_v for o in observations])
        ix = np.abs(xs[:, None] - x_axis[None, :]).argmin(axis=1)
        iy = np.abs(ys[:, None] - y_axis[None, :]).argmin(axis=1)
        return torch.as_tensor(np.unique(ix * len(y_axis) + iy))

    def _training_data(
        self, observations: list[Observation]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        data = torch.tensor(observations, dtype=DTYPE)
        train_x = (data[:, :2] - self._low_v) / self._span_v
        power_w = data[:, 2:]
        if self.params.outcome_transform == "log":
            floor_w = self.params.log_floor_rel * float(power_w.max()) or math.ulp(0.0)
            power_w = torch.log(power_w + floor_w)
        return train_x, power_w

    def _fit(self, train_x: torch.Tensor, train_y: torch.Tensor) -> SingleTaskGP:
        with lean_fitting():
            return self._fit_model(train_x, train_y)

    def _fit_model(self, train_x: torch.Tensor, train_y: torch.Tensor) -> SingleTaskGP:
        with warnings.catch_warnings():
            # constant power (no light anywhere yet) is legitimate; Standardize copes
            warnings.simplefilter("ignore", InputDataWarning)
            model = SingleTaskGP(train_x, train_y, outcome_transform=Standardize(m=1))
        optimizer_kwargs = {}
        if self._hyperparameters is not None:
            model.load_state_dict(self._hyperparameters, strict=False)
            optimizer_kwargs = {"options": {"maxiter": self.params.fit_maxiter}}
            self._fits += 1
            if self._fits % self.params.refit_every:
                return model.eval()  # same hyperparameters, new data: exact posterior
        mll = ExactMarginalLogLikelihood(model.likelihood, model)
        try:
            fit_gpytorch_mll(mll, optimizer_kwargs=optimizer_kwargs)
        except ModelFittingError:
            model.eval()  # keep the warm-started (or prior) hyperparameters
        self._hyperparameters = {
            name: value.detach().clone() for name, value in model.named_parameters()
        }
        return model

    @torch.no_grad()
    def grid_mean_variance(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Exact GP posterior mean and variance (model outcome units) at ``points``.

        Args:
            points: ``n x 2`` points in the unit square of the box.

        Returns:
            Mean and variance of the latent function, each ``n x 1``, after the
            model's outcome untransform (so in power, or log-power, units).
        """
        model = self.model
        train_x = model.train_inputs[0]
        prior = model.likelihood(model.forward(train_x))
        chol = torch.linalg.cholesky(prior.covariance_matrix)
        alpha = torch.cholesky_solve((model.train_targets - prior.mean).unsqueeze(-1), chol)
        cross = model.covar_module(points, train_x).to_dense()
        mean = model.mean_module(points).unsqueeze(-1) + cross @ alpha
        v = torch.linalg.solve_triangular(chol, cross.T, upper=False)
        prior_var = model.covar_module(points, diag=True)
        var = (prior_var - v.square().sum(0)).clamp_min(1e-12).unsqueeze(-1)
        return model.outcome_transform.untransform(mean, var)

    @torch.no_grad()
    def grid_acquisition(self, best_f: torch.Tensor) -> torch.Tensor:
        """EI (or LogEI) on every grid candidate, one value each (model outcome units)."""
        mean, var = self.grid_mean_variance(self._grid)
        sigma = var.sqrt().squeeze(-1)
        u = (mean.squeeze(-1) - best_f) / sigma
        if self.params.acquisition == "logei":
            return _log_ei_helper(u) + sigma.log()
        return sigma * _ei_helper(u)

    @property
    def grid(self) -> torch.Tensor:
        """Candidate grid, ``n x 2`` in the unit square of the box."""
        return self._grid

    def _optimize_acqf(self, best_f: torch.Tensor) -> torch.Tensor:
        acqf_class = (
            LogExpectedImprovement if self.params.acquisition == "logei" else ExpectedImprovement
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumericsWarning)  # legacy-EI advice
            acqf = acqf_class(self.model, best_f=best_f)
        bounds = torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=DTYPE)
        candidate, _ = optimize_acqf(
            acqf,
            bounds=bounds,
            q=1,
            num_restarts=self.params.acqf_num_restarts,
            raw_samples=self.params.acqf_raw_samples,
        )
        return candidate.detach().squeeze(0)


@lru_cache(maxsize=1)
def _threadpool_controller() -> ThreadpoolController:
    """One controller of the process's thread pools (BLAS, OpenMP), found once."""
    return ThreadpoolController()


def _cached_threadpool_limits(limits: int | None = None, user_api: str | None = None) -> object:
    """``threadpoolctl.threadpool_limits`` on the controller found once."""
    return _threadpool_controller().limit(limits=limits, user_api=user_api)


class _LeanFitting:
    """Process-wide switch behind :func:`lean_fitting`, counted so threads may overlap.

    The first fit to enter turns the settings on, the last to leave restores
    them, under a lock: two threads fitting at once can neither restore too
    early nor leave the settings on for good.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._depth = 0
        self._restore: list = []

    def enter(self) -> None:
        with self._lock:
            if self._depth == 0:
                validate = torch.distributions.Distribution._validate_args
                limits = botorch_timeout.threadpool_limits
                debug = gpytorch_settings.debug(False)
                torch.distributions.Distribution.set_default_validate_args(False)
                botorch_timeout.threadpool_limits = _cached_threadpool_limits
                debug.__enter__()
                self._restore = [
                    lambda: debug.__exit__(None, None, None),
                    lambda: setattr(botorch_timeout, "threadpool_limits", limits),
                    lambda: torch.distributions.Distribution.set_default_validate_args(validate),
                ]
            self._depth += 1

    def exit(self) -> None:
        with self._lock:
            self._depth -= 1
            if self._depth == 0:
                for undo in self._restore:
                    undo()
                self._restore = []


_LEAN = _LeanFitting()


@contextmanager
def lean_fitting() -> Iterator[None]:
    """Cut per-fit overheads of the BoTorch / GPyTorch stack; the numbers are unchanged.

    * ``torch.distributions`` argument validation is off for the distributions
      made inside (the GP's priors and each marginal-likelihood evaluation's
      normal): our inputs are finite by construction (the stage checks them),
      and the checks cost about 15 % of a warm-started fit.
    * BoTorch wraps each L-BFGS-B call in ``threadpool_limits(1, "blas")``,
      which scans the process's loaded libraries every time (~1.5 ms a fit);
      inside, it uses one controller found once. The limit itself is applied
      as before (a BLAS library loaded after the first fit would not be seen).
    * GPyTorch's ``settings.debug`` shape checks (on inputs we build) are off.

    These are process-wide settings: while any thread is inside, other
    threads' BoTorch / GPyTorch code runs with them too. All are restored when
    the last one leaves. The trace is identical with or without (tested).
    """
    _LEAN.enter()
    try:
        yield
    finally:
        _LEAN.exit()


def _candidate_axes_v(box: Box, step_v: float) -> list[np.ndarray]:
    """Per-axis candidate voltages at ``step_v`` over ``box``, both edges included."""
    axes = []
    for low, high in box:
        axis = np.arange(low, high + 1e-9, step_v)
        if high - axis[-1] > 1e-9:
            axis = np.append(axis, high)
        axes.append(axis)
    return axes


def in_box(observation: Observation, box: Box) -> bool:
    """Whether ``observation`` lies inside ``box`` (edges included)."""
    (x_low, x_high), (y_low, y_high) = box
    return x_low <= observation.x_v <= x_high and y_low <= observation.y_v <= y_high


def bayesian_loop(
    stage: Stage,
    observations: list[Observation],
    box: Box,
    params: BayesianLoopParams,
    rng: np.random.Generator,
) -> list[Observation]:
    """The EI loop and final move (Alg. 4 lines 12-21, Alg. 5 lines 3-12).

    Args:
        stage: the stage to drive.
        observations: the initial design (all inside ``box``); extended in place.
        box: the search box in volts.
        params: the loop hyperparameters.
        rng: source of the torch seed.

    Returns:
        All observations, the initial design first.
    """
    surrogate = Surrogate(box, params)
    best_w = best_of(observations).power_w
    stale = 0
    torch_seed = int(rng.integers(2**62))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(torch_seed)
        for _ in range(params.max_iterations):
            observation = sample(stage, *surrogate.suggest(observations))
            observations.append(observation)
            improved = observation.power_w > best_w + params.min_improvement_rel * abs(best_w)
            stale = 0 if improved else stale + 1
            best_w = max(best_w, observation.power_w)
            if stale >= params.patience:
                break
    final = best_of(observations)
    stage.move_to(final.x_v, final.y_v)
    return observations


@register
class LocalBO(Aligner):
    """Local BO (paper Algorithm 4): cross-scan seed, then GP/EI in a +-20 V box."""

    name = "local_bo"
    display_name = "Local BO"
    paper_order = 3
    Params = LocalBOParams
    stochastic = True
    expensive = True
    params: LocalBOParams

    def _search(self, stage: Stage, rng: np.random.Generator) -> None:
        p = self.params
        seed = seed_cross_scan(stage, p)
        centre = best_of(seed)
        box = self.search_box(centre, stage.bounds_v)
        observations = [o for o in seed if in_box(o, box)]
        n_random = max(0, p.n_initial - len(observations))
        lows = [box[0][0], box[1][0]]
        highs = [box[0][1], box[1][1]]
        for x_v, y_v in rng.uniform(lows, highs, size=(n_random, 2)):
            observations.append(sample(stage, float(x_v), float(y_v)))
        bayesian_loop(stage, observations, box, p, rng)

    def search_box(self, centre: Observation, bounds_v: tuple[float, float]) -> Box:
        """The box ``centre +- box_half_width_v`` clipped to ``bounds_v`` (V)."""
        half_v = self.params.box_half_width_v
        return tuple(
            (clip_v(c - half_v, bounds_v), clip_v(c + half_v, bounds_v))
            for c in (centre.x_v, centre.y_v)
        )

    def max_steps(self) -> int:
        # the seed's best point is always in the box, so at most n_initial - 1 random points
        p = self.params
        return p.seed_steps() + p.n_initial - 1 + p.max_iterations


@register
class GlobalBO(Aligner):
    """Global BO (paper Algorithm 5): Latin hypercube over 0-120 V, then GP/EI."""

    name = "global_bo"
    display_name = "Global BO"
    paper_order = 4
    Params = GlobalBOParams
    stochastic = True
    expensive = True
    params: GlobalBOParams

    def _search(self, stage: Stage, rng: np.random.Generator) -> None:
        p = self.params
        low_v, high_v = stage.bounds_v
        box: Box = ((low_v, high_v), (low_v, high_v))
        design = qmc.LatinHypercube(d=2, rng=rng).random(p.n_initial)
        observations = [
            sample(stage, float(x_v), float(y_v))
            for x_v, y_v in qmc.scale(design, [low_v, low_v], [high_v, high_v])
        ]
        bayesian_loop(stage, observations, box, p, rng)

    def max_steps(self) -> int:
        return self.params.n_initial + self.params.max_iterations
