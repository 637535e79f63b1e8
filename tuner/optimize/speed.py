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

import optuna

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


_TRUE = ("true", "1", "1.0", "yes")


def row_cost_s(row: dict[str, Any], failure_cost_s: float, escape_cost_s: float) -> float | None:
    """One run's priced cost from its result row (None: an ambiguous window, not scored).

    The rule of :func:`tuner.eval.cost.run_status` and :func:`tuner.eval.cost.priced_costs_s`
    on one row, without a frame: a row without ``window_class`` is lit, one without
    ``verdict`` prices a failure as detected (``tests/tuner/optimize/test_speed.py``
    checks it against :func:`tuner.eval.cost.run_costs_s`).
    """
    window = str(row.get("window_class", "lit"))
    if window not in ("lit", "dark"):
        return None
    verdict = str(row.get("verdict", "suspect"))
    success = row.get("success")
    ok = success is True or (not isinstance(success, bool) and str(success).strip().lower()
                             in _TRUE)
    error = row.get("error")
    errored = error is not None and not (isinstance(error, float) and math.isnan(error)) and (
        str(error).strip() != "")
    right = verdict == "no_light" if window == "dark" else (ok and not errored)
    try:
        time_s = float(row.get("time_s"))
    except (TypeError, ValueError):
        time_s = math.nan
    cost = time_s if math.isfinite(time_s) else 0.0
    if not right:
        cost += escape_cost_s if verdict == "ok" else failure_cost_s
    return cost


class RunningBound:
    """The bound of the module docstring, kept as runs finish (:func:`row_cost_s`, no frames)."""

    def __init__(self, planned_runs: int, failure_cost_s: float, escape_cost_s: float) -> None:
        self.planned_runs = planned_runs
        self._costs = (failure_cost_s, escape_cost_s)
        self.cost_sum_s = 0.0

    def add(self, rows: list[dict[str, Any]]) -> None:
        """Runs just finished."""
        for row in rows:
            cost = row_cost_s(row, *self._costs)
            if cost is not None:
                self.cost_sum_s += cost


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
