"""What keeps a trial from costing more than it is worth: bound pruning, run caps, held-out policy.

Under the expected-seconds objective a trial's value is the mean, over its
``N`` planned training runs, of each scored run's cost (its time, plus the
failure or escape cost when it failed; :mod:`tuner.eval.cost`). Every cost is
>= 0 and fixed once its run is done, so after ``k`` runs

    bound = (sum of the costs of the scored runs done so far) / N

is a lower bound of the final value whatever the remaining runs do: the
remaining costs add >= 0, and the final denominator (the scored runs: lit and
dark windows, ambiguous ones are left out) is at most ``N``. Before the first
failure the bound is the time alone summed so far over ``N``. When it exceeds
the best complete trial's value (the best feasible one under
``--min-success``), the trial cannot win and is pruned at once
(:func:`bound_verdict`); the trial records why under :data:`BOUND_ATTR`.

:class:`SpeedSettings` is what a study turns on: the bound pruning, the run
caps of :mod:`search_spaces.caps`, and held-out scoring for the candidates
that matter only (:data:`HELDOUT_POLICIES`). The dataclass defaults are off
(the behaviour before them); ``aligntune tune`` turns them on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import optuna
import pandas as pd

from tuner.eval.cost import run_costs_s

#: Trial user attr of a trial pruned by its bound: ``{bound_s, best_s, best_trial, step, of}``.
BOUND_ATTR = "pruned_by_bound"
#: Trial user attr of a trial whose config the run caps cut: ``{field: [suggested, capped]}``.
CAPS_ATTR = "run_caps_cut"
#: Trial user attr of a complete trial whose held-out scenarios were not scored.
HELDOUT_SKIPPED_ATTR = "heldout_skipped"
#: ``every``: every complete trial is scored on the held-out scenarios (the behaviour
#: before); ``best``: the paper default and each trial that is the best so far when
#: its training ends (the export gate scores its own trial again in any case).
HELDOUT_POLICIES = ("every", "best")


@dataclass(frozen=True)
class SpeedSettings:
    """A study's trial-cost controls (all off by default).

    Attributes:
        bound_pruning: prune an expected-seconds trial whose lower bound exceeds the best.
        run_caps: cut configs whose worst-case run exceeds the failure cost.
        heldout: one of :data:`HELDOUT_POLICIES`.
    """

    bound_pruning: bool = False
    run_caps: bool = False
    heldout: str = "every"

    def __post_init__(self) -> None:
        from tuner.optimize.samplers import check_choice

        check_choice("held-out policy", self.heldout, HELDOUT_POLICIES)

    @classmethod
    def on(cls) -> SpeedSettings:
        """Everything on (``aligntune tune``'s default)."""
        return cls(bound_pruning=True, run_caps=True, heldout="best")

    def as_params(self) -> dict[str, Any]:
        """The parent run's params."""
        return {"bound_pruning": self.bound_pruning, "run_caps": self.run_caps,
                "heldout_policy": self.heldout}


@dataclass(frozen=True)
class BoundVerdict:
    """The bound check's answer after ``step`` training scenarios.

    Attributes:
        prune: the bound exceeds the best value.
        bound_s: the lower bound (s/die).
        best_s: the best complete trial's value (s/die; NaN: none yet).
        best_trial: its number (-1: none).
        step: training scenarios done.
        of: training scenarios planned.
    """

    prune: bool
    bound_s: float
    best_s: float
    best_trial: int
    step: int
    of: int

    def attr(self) -> dict[str, Any]:
        """The short record written under :data:`BOUND_ATTR`."""
        return {"bound_s": round(self.bound_s, 4), "best_s": round(self.best_s, 4),
                "best_trial": self.best_trial, "step": self.step, "of": self.of}

    def reason(self) -> str:
        return (f"lower bound {self.bound_s:.3f} s/die > best {self.best_s:.3f} s/die "
                f"(trial {self.best_trial}) after {self.step} of {self.of} scenarios")


def lower_bound_s(cost_sum_s: float, planned_runs: int) -> float:
    """The lower bound of the final mean cost: costs so far over every planned run."""
    if planned_runs < 1:
        raise ValueError(f"planned_runs={planned_runs}; expected an integer >= 1")
    return cost_sum_s / planned_runs


def bound_verdict(cost_sum_s: float, planned_runs: int, best: tuple[float, int] | None,
                  step: int, of: int) -> BoundVerdict:
    """Whether a trial whose scored runs cost ``cost_sum_s`` so far can still win.

    Args:
        cost_sum_s: summed cost (s) of the scored runs done.
        planned_runs: training runs the trial will make in all (scenarios x seeds).
        best: ``(value, number)`` of the best complete trial, None when there is none.
        step: training scenarios done; of: training scenarios planned.
    """
    bound = lower_bound_s(cost_sum_s, planned_runs)
    if best is None or not math.isfinite(best[0]):
        return BoundVerdict(False, bound, math.nan, -1, step, of)
    return BoundVerdict(bound > best[0], bound, float(best[0]), int(best[1]), step, of)


def scored_cost_sum_s(rows: list[dict[str, Any]], failure_cost_s: float,
                      escape_cost_s: float) -> float:
    """Summed cost (s) of the scored runs among ``rows`` (the rule of :mod:`tuner.eval.cost`)."""
    if not rows:
        return 0.0
    return float(np.sum(run_costs_s(pd.DataFrame(rows), failure_cost_s, escape_cost_s)))


def _surely_right(row: dict[str, Any]) -> bool:
    """A run that cannot be a failure: solved on a lit window (cheap, no frame)."""
    return (row.get("success") is True or row.get("success") == 1) and not row.get("error") and (
        row.get("window_class", "lit") == "lit")


def _upper_cost_s(row: dict[str, Any], extra_s: float) -> float:
    """At least the run's priced cost: its time, plus ``extra_s`` unless surely right."""
    time_s = row.get("time_s")
    time_s = float(time_s) if time_s is not None and math.isfinite(float(time_s)) else 0.0
    return max(time_s, 0.0) + (0.0 if _surely_right(row) else extra_s)


class RunningBound:
    """The bound of the module docstring, kept as runs finish, priced exactly only when needed.

    Each run first adds a cheap upper estimate of its cost (its time, plus the larger
    of the failure and escape costs unless it surely succeeded); the exact pricing
    (:func:`scored_cost_sum_s`, a frame per batch) runs only when the estimate says
    the bound might exceed the best value, so a trial far from the best pays nothing.
    """

    def __init__(self, planned_runs: int, failure_cost_s: float, escape_cost_s: float) -> None:
        self.planned_runs = planned_runs
        self._costs = (failure_cost_s, escape_cost_s)
        self._exact_s = 0.0
        self._pending: list[dict[str, Any]] = []
        self._pending_upper_s = 0.0

    def add(self, rows: list[dict[str, Any]]) -> None:
        """Runs just finished."""
        extra_s = max(self._costs)
        self._pending += rows
        self._pending_upper_s += sum(_upper_cost_s(row, extra_s) for row in rows)

    def cost_sum_s(self, best_s: float) -> float:
        """The scored runs' summed cost, exact when it could exceed ``best_s`` x planned runs."""
        upper = self._exact_s + self._pending_upper_s
        if not math.isfinite(best_s) or upper <= best_s * self.planned_runs:
            return self._exact_s  # a lower bound too: no prune is possible yet
        self._exact_s += scored_cost_sum_s(self._pending, *self._costs)
        self._pending, self._pending_upper_s = [], 0.0
        return self._exact_s


def best_complete(study: optuna.Study | None) -> tuple[float, int] | None:
    """``(value, number)`` of the study's best complete (feasible) trial, or None."""
    if study is None or len(study.directions) != 1:
        return None
    try:  # as tuner.optimize.study.best_trial: the best feasible one under --min-success
        trial = study.best_trial
    except ValueError:  # no complete trial, or none feasible
        return None
    if trial.value is None:
        return None
    return float(trial.value), int(trial.number)


def needs_heldout(settings: SpeedSettings, value: float, paper_default: bool,
                  best: tuple[float, int] | None, minimize: bool = True) -> bool:
    """Whether a trial that just finished training with ``value`` is scored on the held-out set.

    Under ``best``: the paper default always; any other trial unless a complete
    trial is already strictly better (ties are scored, so a trial left unscored can
    never be the study's best).
    """
    if settings.heldout == "every" or paper_default or best is None:
        return True
    if not math.isfinite(value):
        return False
    return value <= best[0] if minimize else value >= best[0]
