"""Search spaces of the gradient family: Var-Grad and Fix-Grad (Algorithms 6, 7).

Both share the seed cross-scan (:func:`~search_spaces.cross.suggest_seed`) and
the two physical measurement choices: re-measure the seed's best point before
climbing or not, and re-measure a revisited point or reuse its power.
``power_floor_w`` (Var-Grad) is a numerical guard, not tuned.
"""

from __future__ import annotations

from typing import Any

import optuna

from algorithms.gradient import FixGrad, VarGrad
from search_spaces.cross import suggest_seed


def suggest_gradient_common(trial: optuna.trial.BaseTrial) -> dict[str, Any]:
    """Seed fields plus ``remeasure_start`` and ``reuse_measurements`` (both bool)."""
    values = suggest_seed(trial)
    values["remeasure_start"] = trial.suggest_categorical("remeasure_start", [True, False])
    values["reuse_measurements"] = trial.suggest_categorical("reuse_measurements", [False, True])
    return values


def suggest_var_grad(trial: optuna.trial.BaseTrial) -> VarGrad.Params:
    """Var-Grad search space.

    - ``k_v2`` 25-2,500 V^2 (log; paper 250): one decade either side; alpha =
      k / P with P in W, so the step is k times the relative slope (1/V).
    - ``h_v`` 0.5-8 V (log; paper 2): below 0.5 V the difference drowns in
      meter noise, above 8 V it straddles the peak.
    - ``max_iterations`` 3-50 (paper 10): 4 steps each, at most 200 steps.
    - ``converge_tol_v`` 0.05-2 V (log; paper 0.5).
    - ``adapt_alpha``: pseudo-code (alpha from P0) or text (alpha per iteration).
    """
    values = suggest_gradient_common(trial)
    values["k_v2"] = trial.suggest_float("k_v2", 25.0, 2500.0, log=True)
    values["h_v"] = trial.suggest_float("h_v", 0.5, 8.0, log=True)
    values["max_iterations"] = trial.suggest_int("max_iterations", 3, 50)
    values["converge_tol_v"] = trial.suggest_float("converge_tol_v", 0.05, 2.0, log=True)
    values["adapt_alpha"] = trial.suggest_categorical("adapt_alpha", [False, True])
    return VarGrad.Params(**values)


def suggest_fix_grad(trial: optuna.trial.BaseTrial) -> FixGrad.Params:
    """Fix-Grad search space.

    - ``min_step_v`` 0.1-4 V (log; paper 1): 0.1 V is ~12 nm, below the
      coupling tolerance anyone needs; 4 V ends the climb at the seed scale.
    - ``initial_step_v`` ``min_step_v``-30 V (log; paper 4): suggested after
      ``min_step_v`` so ``min_step_v <= initial_step_v`` always holds; 30 V is
      half the seed spacing of a 5-point seed.
    - ``step_reduction`` 0.2-0.8 (paper 0.5): 0.8 already takes ~26 shrinks
      from 30 V to 0.1 V.
    - ``max_iterations`` 25-500 (log int; paper 500): the cap bounds the worst
      case (4 steps each); the paper's value never binds.
    - ``out_of_bounds``: skip or clip neighbours past the travel.
    """
    values = suggest_gradient_common(trial)
    min_v = trial.suggest_float("min_step_v", 0.1, 4.0, log=True)
    values["min_step_v"] = min_v
    values["initial_step_v"] = trial.suggest_float("initial_step_v", min_v, 30.0, log=True)
    values["step_reduction"] = trial.suggest_float("step_reduction", 0.2, 0.8)
    values["max_iterations"] = trial.suggest_int("max_iterations", 25, 500, log=True)
    values["out_of_bounds"] = trial.suggest_categorical("out_of_bounds", ["skip", "clip"])
    return FixGrad.Params(**values)
