"""Run caps: what one alignment may spend, derived from the study's failure cost.

A die's cost is its alignment time plus, when the alignment fails, the failure
cost ``C`` (:mod:`tuner.eval.cost`). An alignment that succeeds after more than
``C`` seconds costs more than giving up at once and paying the failure, so no
run should be able to spend more than ``C``. The search spaces stay as they are
(the samplers see the same distributions); a suggested config whose worst-case
run would exceed ``C`` has its budget field cut down to the cap before the trial
runs it (:func:`cap_params`), and the trial records what was cut:

- **Step cap**: every measurement follows a move, and a move costs at least the
  regime's settle time, so a run of ``n`` steps spends at least
  ``n * settle_s``: ``max_steps = floor(C / settle_s)`` (HS: 3,992 steps at
  ``C`` = 60 s; LS: 560). Applied through :meth:`~algorithms.base.Aligner.max_steps`
  by lowering ``max_iterations`` (the gradient and BO aligners) or
  ``max_fit_steps`` (Peak-Fit); an aligner with no such field over the cap
  (a raster whose grid alone is larger) cannot be cut and its trial is pruned.
- **GP size cap** (the BO aligners): the GP of a run holds at most
  ``n = n_initial + max_iterations`` points (plus the seed's), and one decision
  at ``k`` points costs about ``k * (alpha + beta * side)`` seconds of compute,
  ``side`` being the candidate grid's points per axis. Summed over a run that is
  ``n^2 / 2 * (alpha + beta * side)``; the cap is the largest ``n`` for which that
  stays within ``C``. ``alpha`` and ``beta`` (:data:`GP_ALPHA_S`, :data:`GP_BETA_S`)
  were fitted on single runs of this project's machine (``docs/tuning.md``); they
  make the cap an estimate of compute, not a bound on it.

The paper-default trial (trial 0) is never cut: it is the study's reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from algorithms import make_aligner

#: Compute seconds per GP point per decision, independent of the candidate grid.
GP_ALPHA_S = 1.3e-4
#: Compute seconds per GP point per decision per candidate-grid point along one axis.
GP_BETA_S = 5.0e-6
#: Side of the Global BO candidate grid's square, in volts (the whole travel).
GLOBAL_SPAN_V = 120.0
#: Fields a cap may lower, in the order tried.
BUDGET_FIELDS = ("max_iterations", "max_fit_steps")


@dataclass(frozen=True)
class RunCaps:
    """What one run may spend.

    Attributes:
        max_steps: measurements per run.
        run_budget_s: seconds one run may spend (the failure cost).
    """

    max_steps: int
    run_budget_s: float

    def max_gp_points(self, side: int) -> int:
        """Largest GP size whose run compute stays within :attr:`run_budget_s`."""
        per_point_s = GP_ALPHA_S + GP_BETA_S * side
        return max(1, int(math.sqrt(2.0 * self.run_budget_s / per_point_s)))


def run_caps(failure_cost_s: float, settle_s: float) -> RunCaps:
    """The caps of a study with failure cost ``failure_cost_s``, settle time ``settle_s``."""
    steps = int(failure_cost_s / settle_s) if settle_s > 0 else 10**9
    return RunCaps(max_steps=max(1, steps), run_budget_s=float(failure_cost_s))


def grid_side(params: Any) -> int | None:
    """Candidate-grid points per axis of a BO config (None: not a BO config)."""
    step = getattr(params, "candidate_step_v", None)
    if step is None or not hasattr(params, "n_initial"):
        return None
    span = 2.0 * params.box_half_width_v if hasattr(params, "box_half_width_v") else GLOBAL_SPAN_V
    return int(span / step) + 1


def _gp_limit(params: Any, caps: RunCaps) -> int | None:
    """Largest ``max_iterations`` the GP size cap allows (None: no GP)."""
    side = grid_side(params)
    if side is None or not hasattr(params, "max_iterations"):
        return None
    return max(0, caps.max_gp_points(side) - params.n_initial)


def _field_minimum(params: Any, field: str) -> int:
    """The smallest value the Params model accepts for ``field`` (its ``ge``, else 0)."""
    for rule in type(params).model_fields[field].metadata:
        if getattr(rule, "ge", None) is not None:
            return int(rule.ge)
    return 0


def _step_limit(name: str, params: Any, field: str, caps: RunCaps) -> int:
    """Largest value of ``field`` whose run stays within ``caps.max_steps`` (bisection)."""
    def steps(value: int) -> int:
        return make_aligner(name, params.model_copy(update={field: value}).model_dump()).max_steps()

    low, high = _field_minimum(params, field), int(getattr(params, field))
    if steps(low) > caps.max_steps:
        return -1
    while low < high:  # max_steps grows with the budget field
        mid = (low + high + 1) // 2
        low, high = (mid, high) if steps(mid) <= caps.max_steps else (low, mid - 1)
    return low


def cap_params(name: str, params: Any, caps: RunCaps) -> tuple[Any, dict[str, list[int]]]:
    """``params`` with its budget fields lowered to the caps, and what was lowered.

    Returns:
        ``(params, cuts)``: ``cuts`` maps each lowered field to ``[suggested, capped]``;
        a field that cannot be lowered enough maps to ``[suggested, -1]`` (the run would
        exceed the caps: the caller prunes the trial).
    """
    cuts: dict[str, list[int]] = {}
    gp = _gp_limit(params, caps)
    if gp is not None and params.max_iterations > gp:
        cuts["max_iterations"] = [params.max_iterations, gp]
        params = params.model_copy(update={"max_iterations": gp})
    if make_aligner(name, params.model_dump()).max_steps() <= caps.max_steps:
        return params, cuts
    for field in BUDGET_FIELDS:
        if hasattr(params, field):
            limit = _step_limit(name, params, field, caps)
            first = cuts.get(field, [getattr(params, field)])[0]
            cuts[field] = [first, limit]
            if limit >= 0:
                params = params.model_copy(update={field: limit})
            return params, cuts
    cuts["max_steps"] = [make_aligner(name, params.model_dump()).max_steps(), -1]
    return params, cuts
