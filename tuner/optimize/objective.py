"""The trial function: suggest parameters, run the training scenarios, report, score.

Each trial suggests parameters (the aligner family's module in
:mod:`search_spaces`), runs the aligner on the *training* scenarios and returns
its objective: expected seconds per die (:mod:`tuner.eval.cost`, minimised; the
production default of ``aligntune tune``), the data-profile score of
:mod:`tuner.eval.profiles` (maximised, paper-faithful) or (success, time); every
trial records all of them, with intervals. The held-out scenarios are scored
too and recorded beside it, never optimised (under the held-out policy ``best``
of :class:`~tuner.optimize.speed.SpeedSettings`, only for the paper default and
the trials that are the best so far when their training ends). With the speed
settings on, a config is first cut to the run caps (:mod:`search_spaces.caps`)
and an expected-seconds trial is pruned as soon as its lower bound exceeds the
best complete trial (:mod:`tuner.optimize.speed`). With ``min_success`` the trial
sets an Optuna constraint (``Trial.set_constraint``): ``min_success`` minus the
success rate's lower bound, feasible when <= 0. Intermediate scores are
reported every ``report_every`` scenarios, on a fixed shuffled order, so the
pruner can stop a hopeless trial early. Every trial is logged as an MLflow run
nested under the invocation's parent run (:mod:`tuner.tracking.tracker`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import optuna
import pandas as pd

from algorithms import make_aligner
from algorithms.config import plain
from tuner.eval.cost import (
    DEFAULT_ESCAPE_COST_S,
    DEFAULT_FAILURE_COST_S,
    expected_cost,
    min_success_constraint,
    run_costs_s,
)
from tuner.eval.evaluate import EvaluationSettings, run_one
from tuner.eval.profiles import lit_runs, score_runs, solved
from tuner.eval.regimes import get_regime
from tuner.optimize.config import OBJECTIVES, Split, StudyConfig, training_order
from tuner.optimize.samplers import PRUNER_STARTUP_TRIALS
from tuner.optimize.speed import (
    BOUND_ATTR,
    CAPS_ATTR,
    HELDOUT_SKIPPED_ATTR,
    BoundVerdict,
    RunningBound,
    best_complete,
    bound_verdict,
    needs_heldout,
)
from tuner.optimize.trial_record import TrialRecord, aligner_params
from tuner.sim.physics import load_physics
from tuner.tracking import tags as T
from tuner.tracking.names import attr_name, intermediate_metric_name, objective_metric_names

#: User attr and MLflow metric of a pruned trial: the pruner's step (scenarios done).
PRUNED_AT_STEP = "pruned_at_step"
#: The trial run's artifact holding the aligner's full params (JSON).
ALIGNER_PARAMS_ARTIFACT = "aligner_params.json"

#: ``aligntune.failure`` tag of a trial the heartbeat failed (its worker died mid-trial).
STALE_FAILURE = "its worker stopped beating (killed or lost) mid-trial; failed by the heartbeat"


def cost_metrics(rows: pd.DataFrame, failure_cost_s: float,
                 escape_cost_s: float = DEFAULT_ESCAPE_COST_S) -> dict[str, float]:
    """Expected seconds (and a.u.) per die with its 95 % interval resampling scans (seed 0).

    Detected failures cost ``failure_cost_s``, undetected ones ``escape_cost_s``
    (:mod:`tuner.eval.cost`).
    """
    cost = expected_cost(rows, failure_cost_s, escape_cost_s=escape_cost_s) if len(rows) else {}
    nan = math.nan
    return {
        "success_low": cost.get("success_low", nan),
        "success_high": cost.get("success_high", nan),
        "expected_s_per_die": cost.get("expected_s_per_die", nan),
        "expected_s_per_die_ci95_low": cost.get("expected_s_low", nan),
        "expected_s_per_die_ci95_high": cost.get("expected_s_high", nan),
        "expected_au_per_die": cost.get("expected_au_per_die", nan),
        "expected_au_per_die_ci95_low": cost.get("expected_au_low", nan),
        "expected_au_per_die_ci95_high": cost.get("expected_au_high", nan),
        "failure_rate": cost.get("failure_rate", nan),
    }


def trial_metrics(rows: pd.DataFrame, bounds_au: tuple[float, float],
                  failure_cost_s: float = DEFAULT_FAILURE_COST_S,
                  escape_cost_s: float = DEFAULT_ESCAPE_COST_S) -> dict[str, float]:
    """Score, expected seconds per die and summary metrics of one trial's runs under one regime.

    Score, success and the means are on the lit windows' runs
    (:func:`tuner.eval.profiles.lit_runs`); the expected cost prices dark windows
    by their verdict as well (:mod:`tuner.eval.cost`).
    """
    cost = cost_metrics(rows, failure_cost_s, escape_cost_s)
    rows = lit_runs(rows) if len(rows) else rows
    done = solved(rows)
    ok = rows[rows["error"] == ""]
    return {
        "score": score_runs(rows["time_au"].to_numpy(float), done, *bounds_au),
        "success_rate": float(done.mean()) if len(rows) else math.nan,
        "mean_time_s": float(ok["time_s"].mean()),
        "median_time_s": float(ok["time_s"].median()),
        "mean_time_au": float(ok["time_au"].mean()),
        "median_time_au": float(ok["time_au"].median()),
        "mean_steps": float(ok["steps"].mean()),
        "mean_accuracy": float(ok["accuracy"].mean()),
        "n_errors": int((rows["error"] != "").sum()),
        **cost,
    }


@dataclass
class Objective:
    """The trial function: suggest, run on training scenarios, report, score.

    Attributes:
        config: the study's settings.
        split: training and held-out scenarios.
        tracker: MLflow logger (None: no tracking).
        parent_run_id: the invocation's MLflow parent run.
    """

    config: StudyConfig
    split: Split
    tracker: Any = None
    parent_run_id: str | None = None

    def __post_init__(self) -> None:
        self._settings = EvaluationSettings(regimes=(self.config.regime,),
                                            compute=self.config.compute,
                                            physics=load_physics(self.config.physics),
                                            noise=self.config.meter_noise())
        self._regimes = [get_regime(self.config.regime)]
        self._train = training_order(self.split.train, self.config.seed)
        self._provenance: dict[str, str] = {}
        if self.tracker is not None:
            from tuner.tracking.provenance import provenance

            self._provenance = provenance()  # git runs once per worker, not per trial

    def __call__(self, trial: optuna.Trial) -> float | tuple[float, float]:
        from search_spaces import suggest

        params = suggest(self.config.algorithm, trial)
        enqueued = TrialRecord.from_trial(trial)  # trial 0 is enqueued as the paper default
        TrialRecord(paper_default=enqueued.is_paper_default).write(trial)
        state = "FAIL"
        done: list[dict[str, Any]] = []  # filled as scenarios finish: a pruned trial keeps them
        try:
            params = self._capped(trial, params, enqueued.is_paper_default)
            aligner = make_aligner(self.config.algorithm, params.model_dump())
            rows = self._run_training(trial, aligner, done)
            metrics = trial_metrics(rows, self.config.bounds_au, self.config.failure_cost_s,
                                    self.config.escape_cost_s)
            metrics.update(self._heldout_if_needed(trial, aligner, metrics,
                                                   enqueued.is_paper_default))
            TrialRecord(metrics={attr_name(key): plain(value, finite=True)
                                 for key, value in metrics.items()}).write(trial)
            self._constrain(trial, rows)
            state = "COMPLETE"
            return self._objective_values(metrics)
        except optuna.TrialPruned:
            self._constrain(trial, pd.DataFrame(done))
            state = "PRUNED"
            raise
        finally:
            self._log(trial, pd.DataFrame(done), state, params.model_dump(mode="json"))

    def _capped(self, trial: optuna.Trial, params: Any, paper_default: bool) -> Any:
        """``params`` cut to the run caps (:mod:`search_spaces.caps`); the paper default never is.

        Raises:
            optuna.TrialPruned: a config no cut can bring within the caps.
        """
        if not self.config.speed.run_caps or paper_default:
            return params
        from search_spaces.caps import cap_params, run_caps

        regime = self._regimes[0]
        params, cuts = cap_params(self.config.algorithm, params,
                                  run_caps(self.config.failure_cost_s, regime.settle_s))
        if cuts:
            trial.set_user_attr(CAPS_ATTR, cuts)
        if any(capped < 0 for _, capped in cuts.values()):
            raise optuna.TrialPruned(f"the run caps cannot bound this config: {cuts}")
        return params

    def _bound_check(self) -> bool:
        """Bound pruning applies: single expected-seconds objective and the setting on."""
        return self.config.speed.bound_pruning and tuple(self.config.objectives) == ("expected_s",)

    def _run_training(self, trial: optuna.Trial, aligner: Any,
                      rows: list[dict[str, Any]]) -> pd.DataFrame:
        """Run the training scenarios in order, appending to ``rows``; report and prune."""
        seeds = self.config.run_seeds(aligner.stochastic)
        single = len(self.config.objectives) == 1
        bounded = self._bound_check()
        bound = RunningBound(len(self._train) * len(seeds), self.config.failure_cost_s,
                             self.config.escape_cost_s)
        best = self._bound_target(trial) if bounded else None
        for index, scenario in enumerate(self._train, start=1):
            start = len(rows)
            for seed in seeds:
                rows += run_one(aligner, scenario, seed, self._settings, self._regimes).rows
            reporting = single and index % self.config.report_every == 0 and index < len(
                self._train)
            if reporting:
                trial.report(self._partial_value(pd.DataFrame(rows)), step=index)
                if trial.should_prune():
                    self._record_partial(trial, pd.DataFrame(rows), index)
                    raise optuna.TrialPruned(f"pruned after {index} scenarios")
            if bounded and index < len(self._train):
                if reporting:  # another worker may have completed a better trial since
                    best = self._bound_target(trial)
                bound.add(rows[start:])
                if best is None:  # nothing to beat yet: no pricing, no prune
                    continue
                verdict = bound_verdict(bound.cost_sum_s, bound.planned_runs, best, index,
                                        len(self._train))
                if verdict.prune:
                    self._prune_by_bound(trial, verdict, rows, reported=reporting)
        return pd.DataFrame(rows)

    def _bound_target(self, trial: optuna.Trial) -> tuple[float, int] | None:
        """The best complete trial to beat, once the pruner's startup trials are complete.

        The median pruner counts complete trials only; pruning by the bound before it has
        its startup trials would keep it off (a study of pruned trials never starts it).
        """
        study = getattr(trial, "study", None)
        if study is None:
            return None
        startup = PRUNER_STARTUP_TRIALS.get(self.config.pruner, 0)
        if startup and len(study.get_trials(deepcopy=False, states=(
                optuna.trial.TrialState.COMPLETE,))) < startup:
            return None
        return best_complete(study)

    def _prune_by_bound(self, trial: optuna.Trial, verdict: BoundVerdict,
                        rows: list[dict[str, Any]], reported: bool) -> None:
        """Record why (:data:`BOUND_ATTR`) and the partial value, then prune."""
        trial.set_user_attr(BOUND_ATTR, verdict.attr())
        self._record_partial(trial, pd.DataFrame(rows), verdict.step)
        if not reported:  # the sampler ranks a pruned trial by its last report
            trial.report(self._partial_value(pd.DataFrame(rows)), step=verdict.step)
        raise optuna.TrialPruned(verdict.reason())

    def _heldout_if_needed(self, trial: optuna.Trial, aligner: Any, metrics: dict[str, float],
                           paper_default: bool) -> dict[str, Any]:
        """The held-out figures, or None ones and :data:`HELDOUT_SKIPPED_ATTR` (policy ``best``)."""
        objectives = tuple(self.config.objectives)
        if self.config.speed.heldout == "every" or len(objectives) > 1:  # a front: no one best
            return self._heldout_metrics(aligner)
        minimize = objectives != ("score",)
        value = metrics["expected_s_per_die"] if minimize else metrics["score"]
        best = best_complete(getattr(trial, "study", None))
        if best is None or needs_heldout(self.config.speed, value, paper_default, best, minimize):
            return self._heldout_metrics(aligner)
        trial.set_user_attr(HELDOUT_SKIPPED_ATTR, f"trial {best[1]} was better when training ended")
        return self._heldout_metrics(aligner, skip=True)

    def _record_partial(self, trial: optuna.Trial, partial: pd.DataFrame, step: int) -> None:
        """A pruned trial's figures on the scenarios it ran, named apart (``partial_*``).

        Point estimates only (no bootstrap): the objective the pruner compared,
        success rate, mean time and steps of the lit windows' runs, and the step.
        """
        lit = lit_runs(partial)
        ok = lit[lit["error"] == ""]
        figures = {
            f"partial_{objective_metric_names(self.config.objectives)[0]}":
                self._partial_value(partial),
            "partial_expected_s_per_die": float(run_costs_s(
                partial, self.config.failure_cost_s, self.config.escape_cost_s).mean()),
            "partial_success_rate": float(solved(lit).mean()) if len(lit) else None,
            "partial_mean_time_s": float(ok["time_s"].mean()) if len(ok) else None,
            "partial_mean_steps": float(ok["steps"].mean()) if len(ok) else None,
            PRUNED_AT_STEP: step,
        }
        TrialRecord(metrics={k: plain(v, finite=True) for k, v in figures.items()}).write(trial)

    def _partial_value(self, partial: pd.DataFrame) -> float:
        """The objective on the scenarios run so far (what the pruner compares)."""
        if tuple(self.config.objectives) == ("expected_s",):
            # The point estimate only: the bootstrap interval is not needed to prune
            # and was most of a Fix-Grad trial's time (bench/profile_trial.py).
            return float(run_costs_s(partial, self.config.failure_cost_s,
                                     self.config.escape_cost_s).mean())
        return score_runs(partial["time_au"].to_numpy(float), solved(partial),
                          *self.config.bounds_au)

    def _constrain(self, trial: optuna.Trial, rows: pd.DataFrame) -> None:
        """``--min-success``: constraint ``min_success - success lower bound`` (<= 0 feasible)."""
        if self.config.min_success is None or not len(rows):
            return
        value = min_success_constraint(rows, self.config.min_success)
        TrialRecord(min_success_violation=float(value)).write(trial)
        trial.set_constraint("min_success", value)

    def _heldout_metrics(self, aligner: Any, skip: bool = False) -> dict[str, float]:
        if not self.split.heldout or skip:
            return {"heldout_score": None, "heldout_success_rate": None,
                    "heldout_median_time_s": None, "heldout_expected_s_per_die": None}
        seeds = self.config.run_seeds(aligner.stochastic)
        rows = [
            row
            for scenario in self.split.heldout
            for seed in seeds
            for row in run_one(aligner, scenario, seed, self._settings, self._regimes).rows
        ]
        metrics = trial_metrics(pd.DataFrame(rows), self.config.bounds_au,
                                self.config.failure_cost_s, self.config.escape_cost_s)
        return {
            "heldout_score": metrics["score"],
            "heldout_success_rate": metrics["success_rate"],
            "heldout_success_ci95_low": metrics["success_low"],
            "heldout_success_ci95_high": metrics["success_high"],
            "heldout_median_time_s": metrics["median_time_s"],
            "heldout_expected_s_per_die": metrics["expected_s_per_die"],
            "heldout_expected_s_per_die_ci95_low": metrics["expected_s_per_die_ci95_low"],
            "heldout_expected_s_per_die_ci95_high": metrics["expected_s_per_die_ci95_high"],
            "heldout_expected_au_per_die": metrics["expected_au_per_die"],
        }

    def _objective_values(self, metrics: dict[str, float]) -> float | tuple[float, float]:
        if tuple(self.config.objectives) == ("score",):
            return metrics["score"]
        if tuple(self.config.objectives) == ("expected_s",):
            return metrics["expected_s_per_die"]
        return metrics["success_rate"], metrics["median_time_s"]

    def _log(self, trial: optuna.Trial, rows: pd.DataFrame, state: str,
             params: dict[str, Any]) -> None:
        """Log the trial as an MLflow run spanning it: from its start to now (its work is done).

        Params: the aligner's, plus the names the sampler suggested where they
        differ (``seed_points_per_axis`` beside the ``seed_grid_v`` it expands to).
        Metrics: the trial's numeric user attrs, and the pruner's reports as the
        step metric ``intermediate_<objective>`` (step = training scenarios done).
        """
        if self.tracker is None or self.parent_run_id is None:
            return
        from tuner.tracking.tracker import epoch_ms

        metrics = TrialRecord.from_trial(trial).numeric_metrics()
        reports = _intermediate_values(trial)
        steps = {intermediate_metric_name(self.config.objectives): reports} if reports else None
        tags = self._tags(trial, state)
        if PRUNED_AT_STEP in metrics:
            tags[T.PRUNED_AT_STEP] = str(int(metrics[PRUNED_AT_STEP]))
        run_id = self.tracker.log_trial_run(
            self.parent_run_id, trial.number, _run_params(trial, params), metrics,
            tags, state, results=rows if len(rows) else None,
            start_ms=epoch_ms(trial.datetime_start, round_up=True),
            end_ms=epoch_ms(datetime.now()), step_metrics=steps,
            json_artifacts={ALIGNER_PARAMS_ARTIFACT: params},
        )
        TrialRecord(mlflow_run_id=run_id).write(trial)

    def log_stale(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        """Record a trial whose worker died (failed by the heartbeat) as a failed MLflow run.

        Optuna calls this, as the storage's ``heartbeat_stale_trial_callback``,
        in the one process that failed the trial; the run goes under that
        process's parent run, tagged ``aligntune.failure``.
        """
        if self.tracker is None or self.parent_run_id is None:
            return
        from tuner.errors import TrackingError
        from tuner.tracking.tracker import epoch_ms

        tags = {**self._tags(trial, "FAIL"), T.FAILURE: STALE_FAILURE}
        params = _run_params(trial, aligner_params(self.config.algorithm, trial))
        reports = dict(trial.intermediate_values)
        steps = {intermediate_metric_name(self.config.objectives): reports} if reports else None
        try:  # it ran from its start until the heartbeat failed it
            self.tracker.log_trial_run(
                self.parent_run_id, trial.number, params, {}, tags, "FAIL",
                start_ms=epoch_ms(trial.datetime_start, round_up=True),
                end_ms=epoch_ms(trial.datetime_complete or datetime.now()), step_metrics=steps)
        except TrackingError as exc:  # the trial is FAIL already; do not stop the study for it
            warnings.warn(f"trial {trial.number} failed by the heartbeat has no MLflow run: {exc}",
                          stacklevel=2)

    def _tags(self, trial: optuna.Trial | optuna.trial.FrozenTrial, state: str) -> dict[str, str]:
        return {
            T.KIND: "trial",
            T.TRIAL: str(trial.number),
            T.PAPER_DEFAULT: str(TrialRecord.from_trial(trial).is_paper_default).lower(),
            T.ALGORITHM: self.config.algorithm,
            T.REGIME: self.config.regime,
            T.STUDY: self.config.name,
            T.SAMPLER: self.config.sampler,
            T.STATE: state,
            T.PRUNED: str(state == "PRUNED").lower(),
            T.DIRECTION: OBJECTIVES[tuple(self.config.objectives)][0],
            T.OBJECTIVE_METRIC: objective_metric_names(self.config.objectives)[0],
            **self._provenance,
        }


def _run_params(trial: optuna.Trial | optuna.trial.FrozenTrial,
                params: dict[str, Any]) -> dict[str, Any]:
    """The aligner's params, then each sampler-suggested name they do not hold already."""
    return {**params, **{k: v for k, v in trial.params.items() if k not in params}}


def _intermediate_values(trial: optuna.Trial) -> dict[int, float]:
    """The values this running trial reported to the pruner, by step (public API only)."""
    study = getattr(trial, "study", None)
    if study is None:
        return {}
    running = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
    for frozen in running:
        if frozen.number == trial.number:
            return dict(frozen.intermediate_values)
    return {}
