"""Local BO and Global BO on BoTorch (paper Algorithms 4 and 5).

Both aligners share one loop (:func:`bayesian_loop`): fit a BoTorch
``SingleTaskGP`` to the observations inside the search box, pick the next point
by Expected Improvement (paper Eq. 4), measure it, stop after ``patience``
iterations without improvement of the best observed power, then move to the
best OBSERVED point.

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

Hints (:mod:`algorithms.hints`): Local BO seeds with the hinted cross; Global
BO draws its Latin hypercube in the hinted box (the GP's prior region), adds the
unhinted one over the whole range when those points see no light, and keeps
the whole range as its search box.

Randomness (random box points, Latin hypercube, BoTorch's fit retries and
``optimize_acqf`` restarts) all comes from the ``rng`` given to ``_search``:
torch is reseeded from it inside a forked RNG state, so a seed reproduces the
trace exactly and the global torch RNG is left untouched.
"""

from __future__ import annotations

import math
import warnings
from typing import Literal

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
from pydantic import Field
from scipy.stats import qmc

from algorithms import gp
from algorithms.base import Aligner, AlignerParams, register
from algorithms.botorch_compat import (
    cached_threadpool_limits,
    closed_form_supported,
    ei_helper,
    lean_fitting,
    log_ei_helper,
)
from algorithms.cross import CrossSeedParams, seed_cross_scan
from algorithms.hints import SearchHint, found_light, hint_box_v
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
    gp_backend: Literal["closed_form", "botorch"] = Field(
        "closed_form",
        description="How hyperparameters are fitted and the grid posterior computed: BoTorch's "
        "objective and L-BFGS-B in closed form (fast), or fit_gpytorch_mll every time.",
    )
    refit_every: int = Field(
        1,
        ge=1,
        description="Optimise the GP hyperparameters every this many iterations; in "
        "between, the GP is conditioned on the new data with the last hyperparameters.",
    )


class LocalBOParams(CrossSeedParams, BayesianLoopParams):
    """Local BO (Algorithm 4): seed cross-scan, then BO in a box around its best point."""

    seed_x_order: Literal["listed", "set_display"] = Field(
        "set_display",
        description="Visiting order of the seed's X sweep (the paper's: as Python iterates "
        "the set of Algorithm 4 line 2).",
    )
    seed_y_order: Literal["listed", "set_difference"] = Field(
        "set_difference",
        description="Visiting order of the seed's Y sweep (the paper's: as Python iterates "
        "the set difference of Algorithm 4 line 6).",
    )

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


def box_around(centre: Observation, half_v: float, bounds_v: tuple[float, float]) -> Box:
    """The box ``centre +- half_v`` on each axis, clipped to ``bounds_v`` (V)."""
    return tuple(
        (clip_v(c - half_v, bounds_v), clip_v(c + half_v, bounds_v))
        for c in (centre.x_v, centre.y_v)
    )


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


class BoTorchBacked:
    """Mixin of the BO aligners: building one runs the private-API checks (once a process).

    A failed check warns once and the aligner runs BoTorch's own path
    (:func:`~algorithms.botorch_compat.closed_form_supported`).
    """

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        closed_form_supported()


class CrossSeededBox:
    """Search box, step budget and hint budget of a BO aligner seeded by the cross scan.

    Shared by :class:`LocalBO` and :class:`algorithms.cost_aware_bo.CostAwareBO`:
    both run the cross scan, then BO in a ``+- box_half_width_v`` box around its
    best point with at most ``n_initial - 1`` extra random points.
    """

    params: LocalBOParams

    def search_box(self, centre: Observation, bounds_v: tuple[float, float]) -> Box:
        """The box ``centre +- box_half_width_v`` clipped to ``bounds_v`` (V)."""
        return box_around(centre, self.params.box_half_width_v, bounds_v)

    def max_steps(self) -> int:
        # the seed's best point is always in the box, so at most n_initial - 1 random points
        p = self.params
        return p.seed_steps() + p.n_initial - 1 + p.max_iterations

    def hint_steps(self) -> int:
        return 2 * SearchHint(0.0, 0.0, 1.0).points_per_line - 1


@register
class LocalBO(BoTorchBacked, CrossSeededBox, Aligner):
    """Local BO (paper Algorithm 4): cross-scan seed, then GP/EI in a +-20 V box."""

    name = "local_bo"
    display_name = "Local BO"
    paper_order = 3
    Params = LocalBOParams
    stochastic = True
    expensive = True
    params: LocalBOParams

    uses_hint = True

    def _search(
        self, stage: Stage, rng: np.random.Generator, hint: SearchHint | None = None
    ) -> None:
        p = self.params
        seed = seed_cross_scan(stage, p, hint)
        centre = best_of(seed)
        box = self.search_box(centre, stage.bounds_v)
        observations = [o for o in seed if in_box(o, box)]
        n_random = max(0, p.n_initial - len(observations))
        lows = [box[0][0], box[1][0]]
        highs = [box[0][1], box[1][1]]
        for x_v, y_v in rng.uniform(lows, highs, size=(n_random, 2)):
            observations.append(sample(stage, float(x_v), float(y_v)))
        bayesian_loop(stage, observations, box, p, rng)



@register
class GlobalBO(BoTorchBacked, Aligner):
    """Global BO (paper Algorithm 5): Latin hypercube over 0-120 V, then GP/EI."""

    name = "global_bo"
    display_name = "Global BO"
    paper_order = 4
    Params = GlobalBOParams
    stochastic = True
    expensive = True
    params: GlobalBOParams

    uses_hint = True

    def _search(
        self, stage: Stage, rng: np.random.Generator, hint: SearchHint | None = None
    ) -> None:
        p = self.params
        low_v, high_v = stage.bounds_v
        box: Box = ((low_v, high_v), (low_v, high_v))
        observations: list[Observation] = []
        if hint is not None:
            (x_low, x_high), (y_low, y_high) = hint_box_v(hint, stage.bounds_v)
            design = qmc.LatinHypercube(d=2, rng=rng).random(p.n_initial)
            observations = [
                sample(stage, float(x_v), float(y_v))
                for x_v, y_v in qmc.scale(design, [x_low, y_low], [x_high, y_high])
            ]
            if found_light([o.power_w for o in observations], hint):
                bayesian_loop(stage, observations, box, p, rng)
                return
        design = qmc.LatinHypercube(d=2, rng=rng).random(p.n_initial)
        observations += [
            sample(stage, float(x_v), float(y_v))
            for x_v, y_v in qmc.scale(design, [low_v, low_v], [high_v, high_v])
        ]
        bayesian_loop(stage, observations, box, p, rng)

    def max_steps(self) -> int:
        return self.params.n_initial + self.params.max_iterations

    def hint_steps(self) -> int:
        return self.params.n_initial
