"""One best trial per study: the report, the parent run and export pick the same one."""

from __future__ import annotations

import optuna
import pytest

from tuner import export
from tuner.cli.tune import report
from tuner.export import pick_trial
from tuner.optimize import run
from tuner.optimize.run import StudyOutcome
from tuner.optimize.study import best_trial

optuna.logging.set_verbosity(optuna.logging.WARNING)


def _study(directions: list[str], values: list[tuple[float, ...]]) -> optuna.Study:
    study = optuna.create_study(directions=directions)  # in memory
    for trial_values in values:
        study.add_trial(optuna.trial.create_trial(
            values=list(trial_values), params={}, distributions={}))
    return study


def test_two_objectives_pick_the_front_trial_best_on_success_then_time() -> None:
    # (success up, time down). The front is trials 0 (0.8, 3.0), 2 (0.9, 4.0), 3 (0.5, 1.0);
    # trial 1 (0.9, 5.0) is dominated by trial 2. Highest success on the front: trial 2.
    study = _study(["maximize", "minimize"], [(0.8, 3.0), (0.9, 5.0), (0.9, 4.0), (0.5, 1.0)])
    assert sorted(t.number for t in study.best_trials) == [0, 2, 3]
    assert best_trial(study).number == 2
    assert pick_trial(study, None).number == 2  # what `aligntune export` writes
    text = report(StudyOutcome(study, None, 4, 0.1))
    assert "what export picks): trial 2" in text


def test_a_tie_on_success_is_broken_by_the_shorter_time() -> None:
    study = _study(["maximize", "minimize"], [(0.9, 4.0), (0.9, 2.5), (0.7, 1.0)])
    assert best_trial(study).number == 1


def test_one_objective_is_optunas_best_and_an_empty_study_has_none() -> None:
    study = _study(["maximize"], [(0.2,), (0.7,), (0.5,)])
    assert best_trial(study).number == 1 == study.best_trial.number
    assert pick_trial(study, None).number == 1
    assert best_trial(optuna.create_study(directions=["maximize", "minimize"])) is None
    assert best_trial(optuna.create_study()) is None


@pytest.mark.parametrize("module", [export, run])
def test_the_summary_the_parent_run_and_export_share_one_function(module: object) -> None:
    assert module.best_trial is best_trial


def test_the_report_shows_the_chosen_trials_held_out_figures_beside_its_training_ones() -> None:
    """Winner's curse: the best of N on training scans is optimistic there; show held-out too."""
    study = optuna.create_study(direction="minimize")
    figures = {"paper_default": True, "expected_s_per_die": 4.0,
               "expected_s_per_die_ci95_low": 3.5, "expected_s_per_die_ci95_high": 4.5,
               "heldout_expected_s_per_die": 4.2, "heldout_expected_s_per_die_ci95_low": 3.0,
               "heldout_expected_s_per_die_ci95_high": 5.0, "success_rate": 1.0,
               "success_ci95_low": 0.95, "success_ci95_high": 1.0,
               "heldout_success_rate": 0.9, "heldout_success_ci95_low": 0.8,
               "heldout_success_ci95_high": 0.96}
    study.add_trial(optuna.trial.create_trial(value=4.0, user_attrs=figures))
    tuned = {**figures, "paper_default": False, "expected_s_per_die": 2.0,
             "heldout_expected_s_per_die": 3.9}
    study.add_trial(optuna.trial.create_trial(value=2.0, user_attrs=tuned))
    text = report(StudyOutcome(study, None, 2, 0.1))
    row = next(line for line in text.splitlines() if line.startswith("| tuned (best)"))
    assert "| 2.00 [3.50, 4.50] | 3.90 [3.00, 5.00] | 100.0% [95.0%, 100.0%] | " \
           "90.0% [80.0%, 96.0%] |" in row
    assert "believe its held-out figures" in text
