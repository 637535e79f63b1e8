"""Search space of Robust-Fit (beyond the paper; :mod:`algorithms.robust_fit`).

Peak-Fit's space (:func:`~search_spaces.peak_fit.suggest_peak_fit`) for first
light and the local phase, plus the verdict's and the ladder's knobs. The local
phase (``fit`` or ``cobyqa``) and the verdict's ``light_ratio`` are not tuned:
they decide what the verdict means, not how fast the search is.
:func:`search_spaces.paper_default_params` gives Robust-Fit's shipped defaults
(there is no paper value), every one inside the ranges below.
"""

from __future__ import annotations

from typing import Any

import optuna

from algorithms.robust_fit import RobustFit
from search_spaces.peak_fit import suggest_peak_fit


def suggest_robust_fit(trial: optuna.trial.BaseTrial) -> RobustFit.Params:
    """Robust-Fit search space: Peak-Fit's, then the ladder.

    - ``confirm_first`` (True): judge the local phase's end bracketed too.
    - ``confirm_radius_v`` 3-20 V (log; 8): how close the bracketing readings lie.
    - ``solver_radius_v`` 1-15 V (log; 4) and ``rung_solver_steps`` 4-30 (12).
    - ``wide_radius_v`` 5-40 V (log; 15) and ``rung_wide_steps`` 4-40 (16).
    - ``raster_spacing_v`` 2-15 V (log; 6) and ``rung_raster_steps`` 0-49 (25).
    - ``solver_final_radius_v`` 0.1-2 V (log; 0.5).
    - ``envelope_tol_v`` 2-30 V (log; 6) and ``flank_fraction`` 0.4-0.9 (0.7): the
      ripple check.
    - ``confirm_step_v`` 1-10 V (log; 4): where the open sides are measured.
    - ``lobe_probes`` 0-12 (8), ``lobe_radius_per_mode`` 0.3-1 (0.55),
      ``lobe_fraction`` 0.1-0.5 (log; 0.2) and ``rung_lobe_steps`` 4-30 (16): the
      lobe ring and its climb.
    """
    values: dict[str, Any] = suggest_peak_fit(trial).model_dump()
    values["confirm_first"] = trial.suggest_categorical("confirm_first", [True, False])
    values["confirm_radius_v"] = trial.suggest_float("confirm_radius_v", 3.0, 20.0, log=True)
    values["solver_radius_v"] = trial.suggest_float("solver_radius_v", 1.0, 15.0, log=True)
    values["solver_final_radius_v"] = trial.suggest_float(
        "solver_final_radius_v", 0.1, 2.0, log=True)
    values["wide_radius_v"] = trial.suggest_float("wide_radius_v", 5.0, 40.0, log=True)
    values["raster_spacing_v"] = trial.suggest_float("raster_spacing_v", 2.0, 15.0, log=True)
    values["envelope_tol_v"] = trial.suggest_float("envelope_tol_v", 2.0, 30.0, log=True)
    values["flank_fraction"] = trial.suggest_float("flank_fraction", 0.4, 0.9)
    values["rung_solver_steps"] = trial.suggest_int("rung_solver_steps", 4, 30)
    values["rung_wide_steps"] = trial.suggest_int("rung_wide_steps", 4, 40)
    values["rung_raster_steps"] = trial.suggest_int("rung_raster_steps", 0, 49)
    values["confirm_step_v"] = trial.suggest_float("confirm_step_v", 1.0, 10.0, log=True)
    values["lobe_probes"] = trial.suggest_int("lobe_probes", 0, 12)
    values["lobe_radius_per_mode"] = trial.suggest_float("lobe_radius_per_mode", 0.3, 1.0)
    values["lobe_fraction"] = trial.suggest_float("lobe_fraction", 0.1, 0.5, log=True)
    values["rung_lobe_steps"] = trial.suggest_int("rung_lobe_steps", 4, 30)
    return RobustFit.Params(**values)


__all__ = ["suggest_robust_fit"]
