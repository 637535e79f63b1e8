"""Bound pruning, run caps and the held-out policy (tuner.optimize.speed, search_spaces.caps)."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import optuna
import pandas as pd
import pytest

from algorithms import make_aligner
from search_spaces.caps import cap_params, grid_side, run_caps
from tuner.errors import StudyError
from tuner.eval.cost import run_costs_s
from tuner.eval.regimes import SECONDS_PER_AU, get_regime
from tuner.optimize import objective as objective_module
from tuner.optimize.config import Split, StudyConfig
from tuner.optimize.objective import Objective
from tuner.optimize.speed import (
    BOUND_ATTR,
    CAPS_ATTR,
    HELDOUT_SKIPPED_ATTR,
    SpeedSettings,
    bound_verdict,
    lower_bound_s,
    needs_heldout,
)

optuna.logging.set_verbosity(optuna.logging.WARNING)

# --- the bound on hand-made values -------------------------------------------------------


def test_the_bound_is_the_costs_so_far_over_every_planned_run() -> None:
    assert lower_bound_s(6.0, 4) == 1.5
    with pytest.raises(ValueError, match="planned_runs=0"):
        lower_bound_s(1.0, 0)


@pytest.mark.parametrize(("cost_sum", "best", "prune"), [
    (6.0, (1.0, 0), True),     # 1.5 > 1.0
    (6.0, (1.5, 0), False),    # equal: it could still tie, keep it
    (6.0, (2.0, 3), False),
    (6.0, None, False),        # no complete trial yet: nothing to beat
    (6.0, (math.nan, 0), False),
])
def test_bound_verdicts(cost_sum: float, best: tuple[float, int] | None, prune: bool) -> None:
    verdict = bound_verdict(cost_sum, 4, best, step=2, of=4)
    assert verdict.prune is prune and verdict.bound_s == 1.5
    if prune:
        assert verdict.attr() == {"bound_s": 1.5, "best_s": 1.0, "best_trial": 0, "step": 2,
                                  "of": 4}
        assert "1.500 s/die > best 1.000 s/die (trial 0) after 2 of 4" in verdict.reason()


def test_the_bound_never_exceeds_the_final_objective() -> None:
    """Every prefix's bound <= the final mean cost, ambiguous windows, errors and dark ones too."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        n = int(rng.integers(1, 30))
        rows = pd.DataFrame({
            "time_s": np.where(rng.random(n) < 0.1, np.nan, rng.exponential(2.0, n)),
            "success": rng.random(n) < 0.7,
            "error": np.where(rng.random(n) < 0.05, "boom", ""),
            "verdict": rng.choice(["ok", "suspect", "no_light"], n),
            "window_class": rng.choice(["lit", "lit", "dark", "ambiguous"], n),
        })
        if not (rows["window_class"] != "ambiguous").any():
            continue
        final = float(run_costs_s(rows, 60.0, 600.0).mean())
        for k in range(1, n + 1):
            done = float(run_costs_s(rows.iloc[:k], 60.0, 600.0).sum())
            assert lower_bound_s(done, n) <= final + 1e-12


@pytest.mark.parametrize(("policy", "value", "default", "best", "scored"), [
    ("every", 9.0, False, (1.0, 0), True),
    ("best", 9.0, False, (1.0, 0), False),
    ("best", 9.0, True, (1.0, 0), True),   # the paper default always
    ("best", 1.0, False, (1.0, 0), True),  # a tie is scored: it may be the best
    ("best", 0.5, False, (1.0, 0), True),
    ("best", 9.0, False, None, True),
])
def test_heldout_policy(policy: str, value: float, default: bool,
                        best: tuple[float, int] | None, scored: bool) -> None:
    assert needs_heldout(SpeedSettings(heldout=policy), value, default, best) is scored


def test_an_unknown_heldout_policy_is_refused() -> None:
    with pytest.raises(StudyError, match="unknown held-out policy 'some'"):
        SpeedSettings(heldout="some")


# --- run caps ----------------------------------------------------------------------------


def test_the_step_cap_is_the_failure_cost_over_the_settle_time() -> None:
    assert run_caps(60.0, 0.015).max_steps == 4000
    assert run_caps(60.0, get_regime("LS-H").settle_s).max_steps == 560
    assert run_caps(600.0, 0.015).max_steps == 40000


def test_fix_grad_is_cut_to_the_largest_budget_within_the_step_cap() -> None:
    caps = run_caps(60.0, get_regime("LS-H").settle_s)
    params = make_aligner("fix_grad", {"max_iterations": 500}).params
    capped, cuts = cap_params("fix_grad", params, caps)
    assert cuts == {"max_iterations": [500, capped.max_iterations]}
    assert make_aligner("fix_grad", capped.model_dump()).max_steps() <= caps.max_steps
    one_more = capped.model_copy(update={"max_iterations": capped.max_iterations + 1})
    assert make_aligner("fix_grad", one_more.model_dump()).max_steps() > caps.max_steps


def test_a_config_within_the_caps_is_left_alone() -> None:
    params = make_aligner("fix_grad", {}).params
    assert cap_params("fix_grad", params, run_caps(60.0, 0.015)) == (params, {})


def test_the_gp_size_cap_shrinks_with_the_failure_cost_and_the_grid() -> None:
    big = make_aligner("local_bo", {"n_initial": 30, "max_iterations": 150,
                                    "candidate_step_v": 0.5, "box_half_width_v": 60.0}).params
    assert grid_side(big) == 241
    loose, cuts = cap_params("local_bo", big, run_caps(60.0, 0.015))
    tight, tight_cuts = cap_params("local_bo", big, run_caps(5.0, 0.015))
    assert tight_cuts["max_iterations"][0] == 150
    assert tight.max_iterations < loose.max_iterations <= 150
    caps = run_caps(5.0, 0.015)
    assert tight.n_initial + tight.max_iterations <= caps.max_gp_points(241)
    assert caps.max_gp_points(241) < caps.max_gp_points(21)  # a finer grid costs more


def test_a_raster_over_the_step_cap_cannot_be_cut() -> None:
    params = make_aligner("ref_coarse", {}).params
    _, cuts = cap_params("ref_coarse", params, run_caps(60.0, get_regime("LS-H").settle_s))
    assert cuts == {"max_steps": [961, -1]}


# --- in the objective --------------------------------------------------------------------

#: The training scenarios of the stubbed studies (each run costs the trial's scale, in s).
TRAIN = ("a", "b", "c", "d")


def _stub(calls: list[str], scale: list[float]) -> Any:
    def run(aligner: Any, scenario: Any, seed: int, settings: Any, regimes: Any) -> Any:
        calls.append(scenario.dataset)
        time_s = scale[0]
        row = {"time_s": time_s, "time_au": time_s / SECONDS_PER_AU, "success": True,
               "error": "", "steps": 10, "accuracy": 1.0}
        return SimpleNamespace(rows=[row])

    return run


def _segments(calls: list[str]) -> list[str]:
    """Each trial's scenarios, training ones sorted (they run in a fixed shuffle), held-out last."""
    trials = "".join(calls).split("|")[1:]
    return ["".join(sorted(t.replace("h", ""))) + "h" * t.count("h") for t in trials]


def _study(monkeypatch: pytest.MonkeyPatch, speed: SpeedSettings, scales: list[float],
           heldout: tuple[str, ...] = ()) -> tuple[optuna.Study, list[str]]:
    calls: list[str] = []
    scale = [0.0]
    monkeypatch.setattr(objective_module, "run_one", _stub(calls, scale))
    config = StudyConfig(algorithm="fix_grad", regime="HS-H", storage="unused",
                         objectives=("expected_s",), report_every=100, pruner="none",
                         speed=speed)
    split = Split([SimpleNamespace(dataset=n) for n in TRAIN],
                  [SimpleNamespace(dataset=n) for n in heldout])
    study = optuna.create_study(direction="minimize")
    objective = Objective(config, split)
    for value in scales:
        scale[0] = value
        calls.append("|")
        study.optimize(objective, n_trials=1)
    return study, calls


def test_a_trial_whose_bound_exceeds_the_best_is_pruned_at_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    study, calls = _study(monkeypatch, SpeedSettings(bound_pruning=True), [1.0, 3.0, 0.5])
    first, second, third = study.trials
    assert first.value == pytest.approx(1.0) and third.value == pytest.approx(0.5)
    assert second.state == optuna.trial.TrialState.PRUNED
    # 3 s, then 6 s over 4 planned runs: 1.5 > 1.0 after the second scenario
    assert second.user_attrs[BOUND_ATTR] == {"bound_s": 1.5, "best_s": 1.0, "best_trial": 0,
                                             "step": 2, "of": 4}
    assert second.intermediate_values == {2: pytest.approx(3.0)}  # what the sampler ranks
    assert [len(t) for t in _segments(calls)] == [4, 2, 4]


def test_without_bound_pruning_the_same_trial_completes(monkeypatch: pytest.MonkeyPatch) -> None:
    study, _ = _study(monkeypatch, SpeedSettings(), [1.0, 3.0])
    assert [t.value for t in study.trials] == [pytest.approx(1.0), pytest.approx(3.0)]
    assert BOUND_ATTR not in study.trials[1].user_attrs


def test_held_out_scoring_only_for_new_bests(monkeypatch: pytest.MonkeyPatch) -> None:
    study, calls = _study(monkeypatch, SpeedSettings(heldout="best"), [1.0, 3.0, 0.5],
                          heldout=("h",))
    first, second, third = study.trials
    assert first.user_attrs["heldout_expected_s_per_die"] == pytest.approx(1.0)
    assert second.user_attrs["heldout_expected_s_per_die"] is None
    assert second.user_attrs[HELDOUT_SKIPPED_ATTR] == "trial 0 was better when training ended"
    assert third.user_attrs["heldout_expected_s_per_die"] == pytest.approx(0.5)
    assert HELDOUT_SKIPPED_ATTR not in third.user_attrs
    assert _segments(calls) == ["abcdh", "abcd", "abcdh"]


def test_every_trial_is_scored_under_the_policy_every(monkeypatch: pytest.MonkeyPatch) -> None:
    _, calls = _study(monkeypatch, SpeedSettings(), [1.0, 3.0], heldout=("h",))
    assert _segments(calls) == ["abcdh", "abcdh"]


def test_a_capped_trial_records_the_cut(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    monkeypatch.setattr(objective_module, "run_one", _stub(calls, [1.0]))
    config = StudyConfig(algorithm="fix_grad", regime="LS-H", storage="unused",
                         objectives=("expected_s",), report_every=100, pruner="none",
                         speed=SpeedSettings(run_caps=True))
    study = optuna.create_study(direction="minimize")
    study.enqueue_trial({"max_iterations": 500})
    study.optimize(Objective(config, Split([SimpleNamespace(dataset="a")], [])), n_trials=1)
    trial = study.trials[0]
    cut = trial.user_attrs[CAPS_ATTR]["max_iterations"]
    assert cut[0] == 500 and 0 < cut[1] < 500
    from tuner.optimize.trial_record import aligner_params

    assert aligner_params("fix_grad", trial)["max_iterations"] == cut[1]


def test_the_row_rule_is_the_frame_rule() -> None:
    """row_cost_s prices each row as tuner.eval.cost.run_costs_s does (random frames)."""
    from tuner.optimize.speed import RunningBound, row_cost_s

    rng = np.random.default_rng(5)
    for with_verdict, with_window in ((True, True), (False, True), (True, False)):
        n = 200
        frame = pd.DataFrame({
            "time_s": np.where(rng.random(n) < 0.1, np.nan, rng.exponential(2.0, n)),
            "success": rng.random(n) < 0.7,
            "error": np.where(rng.random(n) < 0.1, "boom", ""),
            "verdict": rng.choice(["ok", "suspect", "no_light"], n),
            "window_class": rng.choice(["lit", "dark", "ambiguous"], n),
        })
        if not with_verdict:
            frame = frame.drop(columns="verdict")
        if not with_window:
            frame = frame.drop(columns="window_class")
        rows = frame.to_dict("records")
        costs = [row_cost_s(row, 60.0, 600.0) for row in rows]
        expected = run_costs_s(frame, 60.0, 600.0)
        assert [c for c in costs if c is not None] == pytest.approx(list(expected))
        bound = RunningBound(n, 60.0, 600.0)
        bound.add(rows)
        assert bound.cost_sum_s == pytest.approx(float(expected.sum()))


def test_bound_pruning_waits_for_the_median_pruners_startup_trials(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The median rule counts complete trials only: the bound must not starve it."""
    calls: list[str] = []
    scale = [1.0]
    monkeypatch.setattr(objective_module, "run_one", _stub(calls, scale))
    config = StudyConfig(algorithm="fix_grad", regime="HS-H", storage="unused",
                         objectives=("expected_s",), report_every=100, pruner="median",
                         speed=SpeedSettings(bound_pruning=True))
    study = optuna.create_study(direction="minimize")
    objective = Objective(config, Split([SimpleNamespace(dataset=n) for n in TRAIN], []))
    for value in (1.0, 3.0, 3.0, 3.0, 3.0, 3.0):
        scale[0] = value
        study.optimize(objective, n_trials=1)
    states = [t.state for t in study.trials]
    assert states[:5] == [optuna.trial.TrialState.COMPLETE] * 5  # the median's five
    assert states[5] == optuna.trial.TrialState.PRUNED


def test_export_rebuilds_a_capped_trial_at_the_capped_budget() -> None:
    """Trials keep short attributes: the rebuilt params take the run caps' cut back in."""
    import optuna

    from search_spaces import suggest
    from tuner.optimize.speed import CAPS_ATTR
    from tuner.optimize.trial_record import RUN_CAPS_ATTR, aligner_params

    assert CAPS_ATTR == RUN_CAPS_ATTR
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3))
    trial = study.ask()
    suggested = suggest("fix_grad", trial).model_dump(mode="json")
    trial.set_user_attr(CAPS_ATTR, {"max_iterations": [suggested["max_iterations"], 7]})
    study.tell(trial, 1.0)
    frozen = study.trials[0]
    rebuilt = aligner_params("fix_grad", frozen)
    assert rebuilt["max_iterations"] == 7
    assert {k: v for k, v in rebuilt.items() if k != "max_iterations"} == {
        k: v for k, v in suggested.items() if k != "max_iterations"}
