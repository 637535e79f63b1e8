"""Search space of Cost-aware BO (beyond the paper; :mod:`algorithms.cost_aware_bo`).

Tuned: the seed (as Local BO), the box, the GP/EI loop fields shared with the
paper's BO aligners (:func:`~search_spaces.bayesian.suggest_bo_loop`), the cost
weighting (EI per second, BoTorch's proximal biasing with its length scale, or
plain EI) and the EI-per-second stop. Not tuned: ``slew_v_per_s`` / ``settle_s``
(the card's constants, used only when no motion model is given).
"""

from __future__ import annotations

from typing import Any

import optuna

from algorithms.cost_aware_bo import CostAwareBO
from search_spaces.bayesian import suggest_bo_loop
from search_spaces.cross import suggest_seed


def suggest_cost_aware_bo(trial: optuna.trial.BaseTrial) -> CostAwareBO.Params:
    """Cost-aware BO search space.

    Seed as :func:`~search_spaces.cross.suggest_seed`; ``box_half_width_v`` 8-60 V
    (log; default 30); ``n_initial`` 1-20 (default 1: the seed's
    points only, random points cost moves); the loop fields and
    ``candidate_step_v`` 0.5-4 V as Local BO's; ``cost_weighting`` one of
    ei_per_second / proximal / none; ``proximal_weight`` 0.05-1 (log; default
    0.25 box widths) only with proximal; ``min_ei_per_s_rel`` 0-0.2 per second
    (linear, so 0 = off, the default, is in range) only with ei_per_second.
    """
    values: dict[str, Any] = suggest_seed(trial)
    values["box_half_width_v"] = trial.suggest_float("box_half_width_v", 8.0, 60.0, log=True)
    values |= suggest_bo_loop(trial, n_initial=(1, 20), candidate_step_v=(0.5, 4.0))
    values["cost_weighting"] = trial.suggest_categorical(
        "cost_weighting", ["ei_per_second", "proximal", "none"]
    )
    if values["cost_weighting"] == "proximal":
        values["proximal_weight"] = trial.suggest_float("proximal_weight", 0.05, 1.0, log=True)
    if values["cost_weighting"] == "ei_per_second":
        values["min_ei_per_s_rel"] = trial.suggest_float("min_ei_per_s_rel", 0.0, 0.2)
    return CostAwareBO.Params(**values)
