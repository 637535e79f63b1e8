"""Search spaces of the raster family: Ref-Coarse and Ref-Coarse+Fine (Algorithms 1, 2).

The scan window (``scan_min_v``, ``scan_max_v``) is not tuned: it is the whole
travel, and shrinking it only pays off when the training peaks happen to sit
in the middle. Grid spacings are sampled on a log scale (they span a decade)
and bounded so a trial stays under about 2,700 steps (the paper's 4 V raster
is 961).
"""

from __future__ import annotations

import optuna

from algorithms.raster import RefCoarse, RefCoarseFine
from search_spaces.cross import suggest_fine_sweep


def suggest_ref_coarse(trial: optuna.trial.BaseTrial) -> RefCoarse.Params:
    """Ref-Coarse search space.

    ``step_v`` 2.5-24 V (log; paper 4): 2.5 V is 49 x 49 = 2,401 steps, the
    most a reference scan should spend; 24 V (6 x 6 points) is about the widest grid
    that still lands one point on a peak of ~10 V width.
    """
    step_v = trial.suggest_float("step_v", 2.5, 24.0, log=True)
    return RefCoarse.Params(step_v=step_v)


def suggest_ref_coarse_fine(trial: optuna.trial.BaseTrial) -> RefCoarseFine.Params:
    """Ref-Coarse+Fine search space.

    ``coarse_step_v`` 3-30 V (log; paper 6): 3 V is 41 x 41 = 1,681 coarse
    steps, 30 V (5 x 5) the coarsest grid that still sees a peak's tail;
    fine raster as :func:`~search_spaces.cross.suggest_fine_sweep` with at most
    31 x 31 = 961 fine steps.
    """
    coarse_v = trial.suggest_float("coarse_step_v", 3.0, 30.0, log=True)
    fine = suggest_fine_sweep(trial, coarse_v, max_points=31)
    return RefCoarseFine.Params(coarse_step_v=coarse_v, **fine)
