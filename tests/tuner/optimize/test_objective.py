"""The tuning objective recomputed from the trial's own results (the frame logged as results.csv).

The trial's value must equal the score computed by hand (paper-free formula of
tuner.eval.profiles, written out here with the standard library) from the
per-scenario rows the trial logs, read back from CSV as MLflow stores them. A
fake tracker catches the frame, so no MLflow store is needed.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import optuna
import pandas as pd
import pytest
from scipy import stats

from tuner.optimize.config import OBJECTIVES, Split, StudyConfig
from tuner.optimize.objective import Objective, trial_metrics
from tuner.optimize.samplers import SAMPLERS, make_sampler
from tuner.optimize.trial_record import aligner_params
from tuner.sim.scenarios import build_suite

optuna.logging.set_verbosity(optuna.logging.WARNING)


class _Catcher:
    """Stands in for the MLflow tracker: keeps each trial's results as CSV text."""

    def __init__(self) -> None:
        self.csv: dict[int, str] = {}
        self.metrics: dict[int, dict] = {}

    def log_trial_run(self, parent, number, params, metrics, tags, state, results=None,
                      start_ms=None, end_ms=None, step_metrics=None, json_artifacts=None) -> str:
        self.csv[number] = results.to_csv(index=False) if results is not None else ""
        self.metrics[number] = dict(metrics)
        return f"run-{number}"


@pytest.fixture(scope="module")
def split() -> Split:
    suite = build_suite()
    return Split(train=suite[:5], heldout=suite[40:42])


def _config(tmp_path: Path, **overrides) -> StudyConfig:
    settings = dict(algorithm="fix_grad", regime="HS-H", storage=f"sqlite:///{tmp_path}/o.db",
                    holdout=1, sampler="random", compute="fixed", seed=3)
    settings.update(overrides)
    return StudyConfig(**settings)


def _hand_score(csv_text: str, low_au: float, high_au: float) -> float:
    """Mean over problems of solved * clip(ln(high / max(t, low)) / ln(high / low), 0, 1)."""
    frame = pd.read_csv(io.StringIO(csv_text), keep_default_na=False)
    total = 0.0
    for _, row in frame.iterrows():
        ok = str(row["success"]).strip().lower() == "true" and str(row["error"]).strip() == ""
        if ok:
            t = max(float(row["time_au"]), low_au)
            total += min(max(math.log(high_au / t) / math.log(high_au / low_au), 0.0), 1.0)
    return total / len(frame)


def _run(config: StudyConfig, split: Split, n_trials: int) -> tuple[optuna.Study, _Catcher]:
    catcher = _Catcher()
    objective = Objective(config, split, tracker=catcher, parent_run_id="parent")
    study = optuna.create_study(directions=OBJECTIVES[tuple(config.objectives)],
                                sampler=make_sampler(config.sampler, config.seed,
                                                     len(config.objectives) > 1))
    study.optimize(objective, n_trials=n_trials)
    return study, catcher


def test_the_value_is_the_score_of_the_trials_own_results_csv(tmp_path: Path, split) -> None:
    config = _config(tmp_path)
    study, catcher = _run(config, split, 2)
    low, high = config.bounds_au
    for trial in study.trials:
        frame = pd.read_csv(io.StringIO(catcher.csv[trial.number]), keep_default_na=False)
        assert len(frame) == len(split.train)  # one row per training scenario, held-out apart
        assert sorted(frame["scenario_id"]) == sorted(s.scenario_id for s in split.train)
        expected = _hand_score(catcher.csv[trial.number], low, high)
        assert trial.value == pytest.approx(expected, rel=1e-9, abs=1e-12)
        assert catcher.metrics[trial.number]["train_score"] == pytest.approx(expected, abs=1e-12)
        solved = (frame["success"].astype(str) == "True") & (frame["error"] == "")
        assert trial.user_attrs["success_rate"] == pytest.approx(solved.mean())
        assert trial.user_attrs["mean_steps"] == pytest.approx(frame["steps"].mean())
        assert trial.user_attrs["median_time_s"] == pytest.approx(frame["time_s"].median())
    # Intermediate reports every report_every scenarios: the score of the first k rows.
    config2 = _config(tmp_path, report_every=2, storage=f"sqlite:///{tmp_path}/o2.db")
    study2, catcher2 = _run(config2, split, 1)
    trial = study2.trials[0]
    lines = catcher2.csv[0].splitlines()
    for step in (2, 4):
        head = "\n".join(lines[: step + 1])
        assert trial.intermediate_values[step] == pytest.approx(_hand_score(head, low, high))
    assert sorted(trial.intermediate_values) == [2, 4]  # none at the last scenario (5)
    # The held-out score: the same formula over the held-out scenarios' own runs.
    from algorithms import make_aligner
    from tuner.eval.evaluate import EvaluationSettings, run_one
    from tuner.eval.regimes import get_regime

    aligner = make_aligner("fix_grad", aligner_params("fix_grad", trial))
    settings = EvaluationSettings(regimes=("HS-H",), compute="fixed")
    rows = [r for s in split.heldout for r in run_one(aligner, s, 0, settings,
                                                        [get_regime("HS-H")]).rows]
    held = pd.DataFrame(rows).to_csv(index=False)
    assert trial.user_attrs["heldout_score"] == pytest.approx(_hand_score(held, low, high))
    held_frame = pd.read_csv(io.StringIO(held), keep_default_na=False)
    assert trial.user_attrs["heldout_success_rate"] == pytest.approx(
        ((held_frame["success"].astype(str) == "True") & (held_frame["error"] == "")).mean())
    # Two trials with different parameters and the same scenarios: the score tells them apart.
    assert study.trials[0].params != study.trials[1].params


def test_two_objectives_are_success_up_and_median_time_down(tmp_path: Path, split) -> None:
    config = _config(tmp_path, objectives=("success", "time"))
    study, catcher = _run(config, split, 2)
    assert study.directions == [optuna.study.StudyDirection.MAXIMIZE,
                                optuna.study.StudyDirection.MINIMIZE]
    for trial in study.trials:
        frame = pd.read_csv(io.StringIO(catcher.csv[trial.number]), keep_default_na=False)
        solved = (frame["success"].astype(str) == "True") & (frame["error"] == "")
        success_rate, median_time_s = trial.values
        assert success_rate == pytest.approx(solved.mean())
        assert median_time_s == pytest.approx(frame["time_s"].median())


def test_trial_metrics_of_a_hand_frame() -> None:
    rows = pd.DataFrame({
        "time_au": [1.0, 10.0, 100.0, 3.0], "time_s": [0.5, 5.0, 50.0, 1.5],
        "steps": [10, 20, 30, 40], "accuracy": [1.0, 0.97, 0.5, 0.2],
        "success": [True, True, False, True], "error": ["", "", "", "boom"],
    })
    metrics = trial_metrics(rows, (0.5, 50.0))
    per = [math.log(50 / 1.0) / math.log(100), math.log(50 / 10.0) / math.log(100), 0.0, 0.0]
    assert metrics["score"] == pytest.approx(sum(per) / 4)
    assert metrics["success_rate"] == 0.5
    assert metrics["n_errors"] == 1
    assert metrics["mean_steps"] == 20.0  # errored run left out
    assert metrics["median_time_s"] == 5.0
    assert metrics["mean_accuracy"] == pytest.approx((1.0 + 0.97 + 0.5) / 3)
    # Exact (Clopper-Pearson) interval of 2 in 4 independent runs (no scan column).
    exact = stats.binomtest(2, 4).proportion_ci(0.95, method="exact")
    assert (metrics["success_low"], metrics["success_high"]) == pytest.approx(
        (exact.low, exact.high))


EXPECTED_SAMPLER = {
    "tpe": optuna.samplers.TPESampler, "gp": optuna.samplers.GPSampler,
    "cmaes": optuna.samplers.CmaEsSampler, "random": optuna.samplers.RandomSampler,
    "nsga2": optuna.samplers.NSGAIISampler,
}


@pytest.mark.parametrize("name", SAMPLERS)
def test_every_sampler_name_builds_its_own_sampler(name: str) -> None:
    assert set(EXPECTED_SAMPLER) == set(SAMPLERS)
    sampler = make_sampler(name, 7, multi_objective=False)
    assert type(sampler) is EXPECTED_SAMPLER[name]
    if name != "cmaes":
        assert type(make_sampler(name, 7, multi_objective=True)) is EXPECTED_SAMPLER[name]
