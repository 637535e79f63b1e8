"""Search spaces of the Bayesian family: Local BO and Global BO (Algorithms 4, 5).

Tuned: the initial design size, the stopping rule (``max_iterations``,
``patience``, ``min_improvement_rel``), the acquisition (EI or LogEI), the
outcome transform (with ``log_floor_rel`` only when it is ``"log"``), the GP
fit budget ``fit_maxiter`` and the candidate grid spacing. Not tuned:
``candidate_strategy`` and the ``acqf_*`` settings (how EI is maximised, an
implementation detail), ``gp_backend`` (the same fit computed two ways) and
``skip_measured`` (unmasked grids only lose reliability, see
:mod:`algorithms.bayesian`).
"""

from __future__ import annotations

from typing import Any

import optuna

from algorithms.bayesian import GlobalBO, LocalBO
from search_spaces.cross import suggest_seed


def suggest_bo_loop(
    trial: optuna.trial.BaseTrial, n_initial: tuple[int, int], candidate_step_v: tuple[float, float]
) -> dict[str, Any]:
    """The GP/EI loop fields shared by both BO aligners.

    - ``n_initial`` in the given int range.
    - ``max_iterations`` 30-150 (paper 100 local, 70 global): 1 step each;
      patience normally stops the run first.
    - ``patience`` 2-20 (paper 8 local, 6 global).
    - ``min_improvement_rel`` 0-0.05 (paper 0): relative gain that counts.
    - ``acquisition`` ei / logei; ``outcome_transform`` standardize / log.
    - ``log_floor_rel`` 1e-4-0.1 (log; paper 1e-3), only with ``"log"``.
    - ``fit_maxiter`` 1-16 (log int; default 4): L-BFGS-B cap per warm fit (its
      compute per iteration: ``docs/bo_speed.md``).
    - ``refit_every`` 1-4 (default 1): hyperparameter fits every k iterations;
      fewer fits cut compute and cost success (``docs/bo_speed.md``), so it is
      the tuner's call, not a default.
    - ``candidate_step_v`` in the given range (log, V).

    Args:
        trial: the Optuna trial.
        n_initial: ``(low, high)`` of ``n_initial``.
        candidate_step_v: ``(low, high)`` (V) of the candidate grid spacing.
    """
    values: dict[str, Any] = {
        "n_initial": trial.suggest_int("n_initial", *n_initial),
        "max_iterations": trial.suggest_int("max_iterations", 30, 150),
        "patience": trial.suggest_int("patience", 2, 20),
        "min_improvement_rel": trial.suggest_float("min_improvement_rel", 0.0, 0.05),
        "acquisition": trial.suggest_categorical("acquisition", ["ei", "logei"]),
        "outcome_transform": trial.suggest_categorical(
            "outcome_transform", ["standardize", "log"]
        ),
    }
    if values["outcome_transform"] == "log":
        values["log_floor_rel"] = trial.suggest_float("log_floor_rel", 1e-4, 0.1, log=True)
    values["fit_maxiter"] = trial.suggest_int("fit_maxiter", 1, 16, log=True)
    values["refit_every"] = trial.suggest_int("refit_every", 1, 4)
    values["candidate_step_v"] = trial.suggest_float(
        "candidate_step_v", *candidate_step_v, log=True
    )
    return values


def suggest_local_bo(trial: optuna.trial.BaseTrial) -> LocalBO.Params:
    """Local BO search space.

    Seed as :func:`~search_spaces.cross.suggest_seed`; ``box_half_width_v``
    8-60 V (log; paper 20): narrower than 8 V rarely holds the peak given a
    10-60 V seed spacing, 60 V is the whole travel; ``n_initial`` 3-30 (paper
    10, seed points in the box included); ``candidate_step_v`` 0.5-4 V (log;
    paper 1): the box is small enough for a 0.5 V grid.
    """
    values = suggest_seed(trial)
    values["box_half_width_v"] = trial.suggest_float("box_half_width_v", 8.0, 60.0, log=True)
    values |= suggest_bo_loop(trial, n_initial=(3, 30), candidate_step_v=(0.5, 4.0))
    return LocalBO.Params(**values)


def suggest_global_bo(trial: optuna.trial.BaseTrial) -> GlobalBO.Params:
    """Global BO search space.

    ``n_initial`` 4-40 Latin-hypercube points (paper 8); ``candidate_step_v``
    1-4 V (log; paper 1): finer than 1 V over the whole 120 V square costs
    quadratically more compute for a GP whose length scale is several volts.
    """
    values = suggest_bo_loop(trial, n_initial=(4, 40), candidate_step_v=(1.0, 4.0))
    return GlobalBO.Params(**values)
