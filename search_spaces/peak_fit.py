"""Search space of Peak-Fit (beyond the paper; :mod:`algorithms.peak_fit`).

The seed cross-scan is shared with the gradient family
(:func:`~search_spaces.cross.suggest_seed`). The numerical guards of the fit
(``max_hessian_cond``, ``max_sigma_per_mode``, ``min_floor_w``) are not tuned, nor is
``cross_min_mode_v``: whether the cross seed is used is decided by the die's
mode diameter (``mode_diameter_v``), which is tuned.
:func:`search_spaces.paper_default_params` gives Peak-Fit's shipped defaults
(there is no paper value), every one inside the ranges below.
"""

from __future__ import annotations

from typing import Any

import optuna

from algorithms.peak_fit import PeakFit
from search_spaces.cross import suggest_seed


def suggest_peak_fit(trial: optuna.trial.BaseTrial) -> PeakFit.Params:
    """Peak-Fit search space.

    - ``mode_diameter_v`` 16-120 V (log; default 96): edge couplers (2-5 um)
      to wide grating couplers (15 um) at 8 V/um.
    - ``narrow_mode_diameter_v`` 16-60 V (log; 24): the fallback grid's mode.
    - ``grid_spacing_per_mode`` 0.3-1.0 (0.6): below 0.3 the grid costs 10x
      the points, above 1.0 a mode between four points can stay dark.
    - ``first_light_ratio`` 4-200 (log; 20): above the floor's log-normal spread.
    - ``stencil`` chain or square; ``stencil_per_mode`` 0.05-0.4 (0.15).
    - ``keep_fraction`` 0.005-0.3 (log; 0.05): how far down the tails the fit reaches.
    - ``trust_radius_per_mode`` 0.1-1.0 (0.25); ``trust_grow`` 1-4 (2);
      ``trust_shrink`` 0.2-0.8 (0.4).
    - ``gain_tol`` 0.001-0.05 (log; 0.01); ``step_tol_v`` 0.25-4 V (log; 1);
      ``stop_on_gain_alone`` (False).
    - ``polish_mismatch`` 0.01-0.3 (log; 0.05); ``polish_failures`` 1-10 (2);
      ``polish_step_v`` 1-8 V (log; 3).
    - ``compass_min_step_v`` 0.25-4 V (log; 2); ``compass_grow`` 1-2 (1).
    - ``max_fit_steps`` 10-80 (40): the worst case after first light.
    - ``polish_residual`` 0.02-0.5 (log; 0.1): how far a converged fit may miss
      the readings near the top before the compass polishes.
    """
    values: dict[str, Any] = suggest_seed(trial)
    values["mode_diameter_v"] = trial.suggest_float("mode_diameter_v", 16.0, 120.0, log=True)
    values["narrow_mode_diameter_v"] = trial.suggest_float(
        "narrow_mode_diameter_v", 16.0, 60.0, log=True
    )
    values["grid_spacing_per_mode"] = trial.suggest_float("grid_spacing_per_mode", 0.3, 1.0)
    values["first_light_ratio"] = trial.suggest_float("first_light_ratio", 4.0, 200.0, log=True)
    values["stencil"] = trial.suggest_categorical("stencil", ["chain", "square"])
    values["stencil_per_mode"] = trial.suggest_float("stencil_per_mode", 0.05, 0.4)
    values["keep_fraction"] = trial.suggest_float("keep_fraction", 0.005, 0.3, log=True)
    values["trust_radius_per_mode"] = trial.suggest_float("trust_radius_per_mode", 0.1, 1.0)
    values["trust_grow"] = trial.suggest_float("trust_grow", 1.0, 4.0)
    values["trust_shrink"] = trial.suggest_float("trust_shrink", 0.2, 0.8)
    values["gain_tol"] = trial.suggest_float("gain_tol", 0.001, 0.05, log=True)
    values["stop_on_gain_alone"] = trial.suggest_categorical("stop_on_gain_alone", [False, True])
    values["step_tol_v"] = trial.suggest_float("step_tol_v", 0.25, 4.0, log=True)
    values["polish_mismatch"] = trial.suggest_float("polish_mismatch", 0.01, 0.3, log=True)
    values["polish_failures"] = trial.suggest_int("polish_failures", 1, 10)
    values["polish_step_v"] = trial.suggest_float("polish_step_v", 1.0, 8.0, log=True)
    values["compass_min_step_v"] = trial.suggest_float("compass_min_step_v", 0.25, 4.0, log=True)
    values["compass_grow"] = trial.suggest_float("compass_grow", 1.0, 2.0)
    values["max_fit_steps"] = trial.suggest_int("max_fit_steps", 10, 80)
    values["polish_residual"] = trial.suggest_float("polish_residual", 0.02, 0.5, log=True)
    return PeakFit.Params(**values)


__all__ = ["suggest_peak_fit"]
