"""Hyperparameters of the BO aligners (paper Algorithms 4 and 5)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from algorithms.base import AlignerParams
from algorithms.cross import CrossSeedParams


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
