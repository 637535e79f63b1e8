"""Search spaces of the fiber-array aligners (``stage_kind = "array"``).

All three share the seed cross-scan (:func:`~search_spaces.cross.suggest_seed`).
The Fix-Grad baseline reuses Fix-Grad's own space; the refinement ranges are
the compass's, on the worst channel in 3-D.
"""

from __future__ import annotations

from typing import Any

import optuna

from algorithms.array_aligners import ArrayFixGrad, ArrayPeakFit
from algorithms.array_bo import ArrayBO
from search_spaces.cross import suggest_seed
from search_spaces.gradient import suggest_gradient_common


def suggest_compass(trial: optuna.trial.BaseTrial) -> dict[str, Any]:
    """The worst-channel compass refinement.

    - ``refine_min_step_v`` 0.1-2 V (log; default 1) and ``refine_step_v``
      from it to 8 V (log; default 1): suggested in that order so min <= start.
    - ``refine_d_ratio`` 0.5-4 (default 2): the d step over the x/y step; the
      outer channels of an 8-channel array move 0.44 V per V of d.
    - ``refine_reduction`` 0.2-0.8 (default 0.5); ``refine_max_iterations``
      0-30 (default 12; 6 readings each).
    """
    min_v = trial.suggest_float("refine_min_step_v", 0.1, 2.0, log=True)
    return {
        "refine_min_step_v": min_v,
        "refine_step_v": trial.suggest_float("refine_step_v", min_v, 8.0, log=True),
        "refine_d_ratio": trial.suggest_float("refine_d_ratio", 0.5, 4.0),
        "refine_reduction": trial.suggest_float("refine_reduction", 0.2, 0.8),
        "refine_max_iterations": trial.suggest_int("refine_max_iterations", 0, 30),
    }


def suggest_array_peak_fit(trial: optuna.trial.BaseTrial) -> ArrayPeakFit.Params:
    """Array peak-fit space: seed, stencil 2-12 V (default 6), 1-3 fit rounds (3),
    fit radius 10-48 V (24), and the compass refinement."""
    values = suggest_seed(trial)
    values["stencil_half_v"] = trial.suggest_float("stencil_half_v", 2.0, 12.0)
    values["fit_iterations"] = trial.suggest_int("fit_iterations", 1, 3)
    values["fit_radius_v"] = trial.suggest_float("fit_radius_v", 10.0, 48.0)
    values.update(suggest_compass(trial))
    return ArrayPeakFit.Params(**values)


def suggest_array_fix_grad(trial: optuna.trial.BaseTrial) -> ArrayFixGrad.Params:
    """The Fix-Grad baseline: Fix-Grad's space (:func:`suggest_fix_grad`) with
    ``max_iterations`` 25-350: two compass climbs run, so the cap binds twice
    (at most 13 + 2 x 1401 steps)."""
    values = suggest_gradient_common(trial)
    min_v = trial.suggest_float("min_step_v", 0.1, 4.0, log=True)
    values["min_step_v"] = min_v
    values["initial_step_v"] = trial.suggest_float("initial_step_v", min_v, 30.0, log=True)
    values["step_reduction"] = trial.suggest_float("step_reduction", 0.2, 0.8)
    values["max_iterations"] = trial.suggest_int("max_iterations", 25, 350, log=True)
    values["out_of_bounds"] = trial.suggest_categorical("out_of_bounds", ["skip", "clip"])
    return ArrayFixGrad.Params(**values)


def suggest_array_bo(trial: optuna.trial.BaseTrial) -> ArrayBO.Params:
    """Array BO space.

    - ``objective``: worst channel or sum of logs with ``uniformity_weight`` 0-2.
    - ``box_half_width_v`` 8-30 V (default 16), ``max_tilt_mrad`` 3-10 (6: the
      die rotation range plus margin).
    - ``n_initial`` 4-20 (10), ``max_iterations`` 10-80 (60), ``patience`` 4-16 (15).
    - ``candidate_step_v`` 1-4 V (2), ``candidate_d_step_v`` 2-8 V (4).
    """
    values = suggest_seed(trial)
    values["objective"] = trial.suggest_categorical("objective", ["worst_log", "sum_log"])
    if values["objective"] == "sum_log":
        values["uniformity_weight"] = trial.suggest_float("uniformity_weight", 0.0, 2.0)
    values["box_half_width_v"] = trial.suggest_float("box_half_width_v", 8.0, 30.0)
    values["max_tilt_mrad"] = trial.suggest_float("max_tilt_mrad", 3.0, 10.0)
    values["n_initial"] = trial.suggest_int("n_initial", 4, 20)
    values["max_iterations"] = trial.suggest_int("max_iterations", 10, 80)
    values["patience"] = trial.suggest_int("patience", 4, 16)
    values["candidate_step_v"] = trial.suggest_float("candidate_step_v", 1.0, 4.0)
    values["candidate_d_step_v"] = trial.suggest_float("candidate_d_step_v", 2.0, 8.0)
    return ArrayBO.Params(**values)
