"""The trial function of a wafer study (``aligntune tune --wafer``).

Each trial suggests an aligner's parameters (as :class:`~tuner.optimize.objective.Objective`
does), runs :func:`tuner.wafer.campaign.run_wafer` on every *training* wafer
(wafers ``0..train_wafers-1`` of the campaign seeded with the study's seed,
``wafer_dies`` dies each, the study's regime, compute mode, physics and spatial
prior) and returns the expected seconds per wafer
(:func:`tuner.wafer.campaign.expected_seconds_per_wafer` with the study's
failure cost; minimised). The held-out wafers (``1000..1000+heldout_wafers-1``)
are run with the same params and their figure is recorded beside it
(``heldout_expected_s_per_wafer``), never optimised. After each training wafer
but the last the running figure is reported to the pruner (step = wafers done),
so the median rule can stop a hopeless trial after its first wafer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import optuna
import pandas as pd

from algorithms.config import plain
from tuner.errors import StudyError
from tuner.eval.cost import DEFAULT_ESCAPE_COST_S
from tuner.optimize.config import StudyConfig
from tuner.optimize.objective import Objective
from tuner.optimize.problems import HELDOUT_WAFER_BASE, WaferSet
from tuner.optimize.trial_record import TrialRecord
from tuner.wafer.campaign import WaferRun, expected_seconds_per_wafer, run_wafer


def wafer_specs(config: StudyConfig, params: dict[str, Any], heldout: bool = False
                ) -> list[WaferRun]:
    """The :class:`WaferRun` of each training (or held-out) wafer of a wafer study."""
    problems = config.problems
    if not isinstance(problems, WaferSet):
        raise StudyError(f"study {config.name!r} tunes on {problems.kind}; expected wafers")
    wafers = (range(HELDOUT_WAFER_BASE, HELDOUT_WAFER_BASE + problems.heldout_wafers)
              if heldout else range(problems.train_wafers))
    return [WaferRun(config.algorithm, dict(params), config.regime, wafer, config.seed,
                     problems.prior, problems.dies, compute=config.compute,
                     physics=config.physics)
            for wafer in wafers]


def wafer_metrics(rows: list[dict[str, Any]], failure_cost_s: float,
                  escape_cost_s: float = DEFAULT_ESCAPE_COST_S) -> dict[str, float]:
    """Expected seconds per wafer and per-die summaries of die rows (one or more wafers)."""
    frame = pd.DataFrame(rows)
    n_wafers = frame["wafer"].nunique()
    ok = frame[frame["error"] == ""]
    return {
        "expected_s_per_wafer": expected_seconds_per_wafer(rows, failure_cost_s, escape_cost_s),
        "time_s_per_wafer": float(frame["time_s"].sum()) / n_wafers,
        "time_au_per_wafer": float(frame["time_au"].sum()) / n_wafers,
        "failures_per_wafer": float((~frame["success"].astype(bool)).sum()) / n_wafers,
        "success_rate": float(frame["success"].astype(bool).mean()),
        "mean_time_s": float(ok["time_s"].mean()) if len(ok) else math.nan,
        "median_time_s": float(ok["time_s"].median()) if len(ok) else math.nan,
        "mean_steps": float(ok["steps"].mean()) if len(ok) else math.nan,
        "mean_accuracy": float(ok["accuracy"].mean()) if len(ok) else math.nan,
        "n_errors": int((frame["error"] != "").sum()),
        "n_wafers": int(n_wafers),
        "dies_per_wafer": float(len(frame)) / n_wafers,
    }


@dataclass
class WaferObjective(Objective):
    """Suggest, run the training wafers, report per wafer, score by expected s per wafer.

    Same attributes as :class:`Objective`; ``split`` is empty (the problems are wafers).
    MLflow logging (:meth:`Objective._log`) and stale-trial recording are inherited.
    """

    def __call__(self, trial: optuna.Trial) -> float:
        from algorithms import make_aligner
        from search_spaces import suggest

        params = suggest(self.config.algorithm, trial)
        aligner_params = make_aligner(self.config.algorithm, params.model_dump()).params
        enqueued = TrialRecord.from_trial(trial)  # trial 0 is enqueued as the paper default
        TrialRecord(aligner_params=aligner_params.model_dump(mode="json"),
                    paper_default=enqueued.is_paper_default).write(trial)
        state = "FAIL"
        done: list[dict[str, Any]] = []  # die rows as wafers finish: a pruned trial keeps them
        try:
            specs = wafer_specs(self.config, aligner_params.model_dump())
            for index, spec in enumerate(specs, start=1):
                done += run_wafer(spec)
                if index < len(specs):
                    trial.report(expected_seconds_per_wafer(done, self.config.failure_cost_s,
                                                            self.config.escape_cost_s),
                                 step=index)
                    if trial.should_prune():
                        raise optuna.TrialPruned(f"pruned after {index} wafers")
            metrics: dict[str, Any] = wafer_metrics(done, self.config.failure_cost_s,
                                                    self.config.escape_cost_s)
            metrics.update(self._heldout_wafer_metrics(aligner_params.model_dump()))
            TrialRecord(metrics={key: plain(value, finite=True)
                                 for key, value in metrics.items()}).write(trial)
            state = "COMPLETE"
            return float(metrics["expected_s_per_wafer"])
        except optuna.TrialPruned:
            state = "PRUNED"
            raise
        finally:
            self._log(trial, pd.DataFrame(done), state, params.model_dump(mode="json"))

    def _heldout_wafer_metrics(self, params: dict[str, Any]) -> dict[str, Any]:
        """The held-out wafers' figures (``heldout_*``; None when none are held out)."""
        keys = ("expected_s_per_wafer", "time_s_per_wafer", "failures_per_wafer",
                "success_rate", "mean_steps")
        if not wafer_specs(self.config, params, heldout=True):
            return {f"heldout_{key}": None for key in keys}
        rows = [row for spec in wafer_specs(self.config, params, heldout=True)
                for row in run_wafer(spec)]
        metrics = wafer_metrics(rows, self.config.failure_cost_s, self.config.escape_cost_s)
        return {f"heldout_{key}": metrics[key] for key in keys}


def make_objective(config: StudyConfig, split: Any, tracker: Any = None,
                   parent_run_id: str | None = None) -> Objective:
    """The study's trial function: :class:`WaferObjective` for a wafer study,
    else :class:`Objective`.
    """
    cls = _OBJECTIVES.get(config.problems.kind, Objective)
    return cls(config, split, tracker, parent_run_id)


#: The trial function of each problem kind (scan suites and array dies: :class:`Objective`).
_OBJECTIVES: dict[str, type[Objective]] = {"wafers": WaferObjective}
