"""The production objective, the family hold-out, noise in the loop, resume checks and the gate."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import optuna
import pytest
import yaml

from tuner.errors import GateError, StudyError
from tuner.eval.evaluate import EvaluationSettings, make_tasks, run_one
from tuner.eval.regimes import SECONDS_PER_AU
from tuner.optimize import objective as objective_module
from tuner.optimize.config import Split, StudyConfig, split_scenarios
from tuner.optimize.gate import check_gate, run_gate
from tuner.optimize.objective import Objective
from tuner.optimize.study import best_trial, create_or_load
from tuner.sim.probe_card import MeterNoise
from tuner.sim.scenarios import get_scenario

optuna.logging.set_verbosity(optuna.logging.WARNING)

#: Stub runs: (time_s, success) per training scenario, in the objective's order.
RUNS = {"a": (1.0, True), "b": (2.0, True), "c": (3.0, False), "d": (4.0, True)}


def _stub_run_one(calls: list[tuple[str, int]]) -> Any:
    def run(aligner: Any, scenario: Any, seed: int, settings: Any, regimes: Any) -> Any:
        calls.append((scenario.dataset, seed))
        time_s, ok = RUNS[scenario.dataset]
        row = {"time_s": time_s, "time_au": time_s / SECONDS_PER_AU, "success": ok,
               "error": "", "steps": 10, "accuracy": 1.0 if ok else 0.5}
        return SimpleNamespace(rows=[row])

    return run


def _config(**kwargs: Any) -> StudyConfig:
    base = {"algorithm": "fix_grad", "regime": "HS-H", "storage": "unused",
            "objectives": ("expected_s",), "report_every": 100}
    return StudyConfig(**{**base, **kwargs})


def _one_trial(monkeypatch: pytest.MonkeyPatch, config: StudyConfig,
               calls: list[tuple[str, int]]) -> optuna.Study:
    monkeypatch.setattr(objective_module, "run_one", _stub_run_one(calls))
    train = [SimpleNamespace(dataset=name) for name in RUNS]
    study = optuna.create_study(direction="minimize")
    study.optimize(Objective(config, Split(train, [])), n_trials=1)
    return study


def test_expected_seconds_per_die_is_the_hand_computed_mean(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[tuple[str, int]] = []
    study = _one_trial(monkeypatch, _config(failure_cost_s=10.0), calls)
    trial = study.trials[0]
    # costs 1, 2, 3 + 10, 4 -> mean 5.0 s; noiseless and deterministic: seed 0 only
    assert trial.value == pytest.approx(5.0)
    assert trial.user_attrs["expected_s_per_die"] == pytest.approx(5.0)
    assert trial.user_attrs["expected_au_per_die"] == pytest.approx(5.0 / SECONDS_PER_AU)
    assert trial.user_attrs["failure_rate"] == pytest.approx(0.25)
    low = trial.user_attrs["expected_s_per_die_ci95_low"]
    high = trial.user_attrs["expected_s_per_die_ci95_high"]
    assert 1.0 <= low < 5.0 < high <= 13.0
    assert sorted(calls) == [(name, 0) for name in sorted(RUNS)]


def test_the_pruner_sees_the_running_expected_seconds_per_die(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[tuple[str, int]] = []
    study = _one_trial(monkeypatch, _config(failure_cost_s=10.0, report_every=1), calls)
    # a cost per scenario in the order the objective ran them: time + 10 s if failed
    costs = [RUNS[name][0] + (0.0 if RUNS[name][1] else 10.0) for name, _ in calls]
    expected = {k: sum(costs[:k]) / k for k in range(1, len(costs))}  # the last is the value
    assert study.trials[0].intermediate_values == pytest.approx(expected)
    assert study.trials[0].value == pytest.approx(5.0)


def test_under_noise_a_deterministic_aligner_runs_every_seed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[tuple[str, int]] = []
    study = _one_trial(monkeypatch, _config(failure_cost_s=60.0, noise=(0.01, 1e-9), seeds=2),
                       calls)
    assert sorted(calls) == sorted((name, seed) for name in RUNS for seed in (0, 1))
    # the same four costs twice: 1, 2, 63, 4 -> 17.5 s
    assert study.trials[0].value == pytest.approx(17.5)
    assert len(make_tasks({"fix_grad": {}}, 3, [0, 1], all_seeds=True)) == 6
    assert len(make_tasks({"fix_grad": {}}, 3, [0, 1])) == 3


def test_min_success_makes_a_low_success_config_infeasible(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    study = _one_trial(monkeypatch, _config(min_success=0.9), [])
    trial = study.trials[0]
    # 3 of 4 succeed: the success lower bound is at most 0.75 < 0.9
    assert trial.user_attrs["min_success_violation"] >= 0.9 - 0.75
    assert trial.constraints["min_success"] > 0.0
    assert best_trial(study) is None  # no feasible trial to export


@pytest.mark.parametrize("sampler", ["random", "cmaes"])
def test_min_success_is_refused_for_samplers_without_constraints(sampler: str) -> None:
    with pytest.raises(StudyError, match=f"sampler '{sampler}' does not.*tpe, nsga2, gp"):
        _config(sampler=sampler, min_success=0.9).validate()
    _config(sampler="tpe", min_success=0.9).validate()


def test_cli_min_success_with_random_is_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    from tuner.cli.main import main

    monkeypatch.chdir(tmp_path)
    code = main(["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "1",
                 "--sampler", "random", "--min-success", "0.9", "--no-tracking", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "sampler 'random'" in err
    assert not (tmp_path / "runs").exists()  # nothing written


# ---- family hold-out


def _world(tmp_path: Path) -> tuple[Path, list[SimpleNamespace]]:
    rows = [{"dataset": f"scan_0{i}", "family": "bundled"} for i in range(1, 9)]
    for family in ("edge", "dim", "skew", "fringes"):
        rows += [{"dataset": f"{family}_{k}", "family": family} for k in range(3)]
    (tmp_path / "manifest.yaml").write_text(yaml.safe_dump({"scans": rows}))
    scenarios = [SimpleNamespace(dataset=r["dataset"]) for r in rows for _ in range(2)]
    return tmp_path, scenarios


def test_family_holdout_never_leaks_a_family_into_training(tmp_path: Path) -> None:
    folder, scenarios = _world(tmp_path)
    family_of = {p.dataset: p.dataset.rsplit("_", 1)[0] if not p.dataset.startswith("scan")
                 else "bundled" for p in scenarios}
    for seed in range(12):
        split = split_scenarios(scenarios, 2, seed, 2, folder)
        assert len(split.heldout_families) == 2 and "bundled" not in split.heldout_families
        train_families = {family_of[s.dataset] for s in split.train}
        assert not train_families & set(split.heldout_families)
        held = {s.dataset for s in split.heldout}
        assert {d for d, f in family_of.items() if f in split.heldout_families} <= held
        assert len(held) == 3 * 2 + 2  # both families whole, plus two scans
        assert not held & {s.dataset for s in split.train}
    named = split_scenarios(scenarios, 0, 0, ("edge",), folder)
    assert named.heldout_families == ["edge"]
    assert {s.dataset for s in named.heldout} == {"edge_0", "edge_1", "edge_2"}


def test_a_folder_without_manifest_falls_back_to_the_scan_split(tmp_path: Path) -> None:
    scenarios = [SimpleNamespace(dataset=f"s{i}") for i in range(5)]
    split = split_scenarios(scenarios, 2, 0, 2, tmp_path)
    assert split.heldout_families == [] and len({s.dataset for s in split.heldout}) == 2
    with pytest.raises(StudyError, match="no manifest.yaml"):
        split_scenarios(scenarios, 2, 0, ("edge",), tmp_path)


# ---- noise touches measurements only


def test_noise_changes_readings_not_the_truth_a_run_is_judged_by() -> None:
    scenario = get_scenario("scan_01_x000_y000")
    from algorithms import make_aligner

    aligner = make_aligner("fix_grad", {})
    noisy = EvaluationSettings(regimes=("HS-H",), noise=MeterNoise(0.05, 1e-8))
    clean = EvaluationSettings(regimes=("HS-H",))
    row_noisy = run_one(aligner, scenario, 3, noisy).rows[0]
    row_clean = run_one(aligner, scenario, 3, clean).rows[0]
    assert row_noisy["max_power_w"] == row_clean["max_power_w"]
    x, y = row_noisy["final_x"], row_noisy["final_y"]
    truth = scenario.surface_power_w(x, y) if hasattr(scenario, "surface_power_w") else None
    from tuner.sim.probe_card import SimulatedStage

    truth = SimulatedStage(scenario).true_power_w(x, y) if truth is None else truth
    assert row_noisy["final_power_w"] == pytest.approx(truth)  # judged on truth
    again = run_one(aligner, scenario, 3, noisy).rows[0]
    assert (again["final_x"], again["final_y"]) == (x, y)  # seeded


# ---- resume refuses other production settings


@pytest.mark.parametrize("change", [
    {"objectives": ("score",)}, {"failure_cost_s": 30.0}, {"noise": (0.02, 1e-9)},
])
def test_resume_refuses_other_objective_failure_cost_or_noise(
    tmp_path: Path, change: dict[str, Any]
) -> None:
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    first = _config(storage=storage, noise=(0.01, 1e-9), seeds=2)
    create_or_load(first, Split([], []), None)
    create_or_load(first, Split([], []), None)  # the same settings resume
    with pytest.raises(StudyError, match="was made for"):
        create_or_load(_config(**{"storage": storage, "noise": (0.01, 1e-9), "seeds": 2,
                                  **change}), Split([], []), None)


# ---- the export gate


def _gate_study(tmp_path: Path) -> optuna.Study:
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 'g.db'}", study_name="g",
                                direction="minimize")
    attrs = {"algorithm": "fix_grad", "regime": "HS-H", "holdout_datasets": ["scan_02"],
             "train_datasets": ["scan_01"], "scans_dir": None, "seeds": 1,
             "compute": "excluded", "noise": [0.0, 0.0], "failure_cost_s": 60.0}
    for key, value in attrs.items():
        study.set_user_attr(key, value)
    return study


def test_gate_refuses_a_regression_and_accepts_the_default(tmp_path: Path) -> None:
    study = _gate_study(tmp_path)
    bad = run_gate(study, "fix_grad", {"max_iterations": 1})
    assert bad.n_scenarios == 9 and bad.datasets == ["scan_02"]
    assert bad.verdict == "worse" and not bad.passed and bad.tuned_s > bad.default_s
    with pytest.raises(GateError) as refused:
        check_gate(bad, allow_regression=False)
    message = str(refused.value)
    assert "\n" not in message and "worse" in message
    assert f"{bad.tuned_s:.3f}" in message and f"{bad.default_s:.3f}" in message
    check_gate(bad, allow_regression=True)  # exported anyway, by request
    same = run_gate(study, "fix_grad", {})
    assert same.verdict == "no_evidence" and same.tuned_s == same.default_s
    check_gate(same, allow_regression=False)  # exported, with a warning
    with pytest.raises(GateError, match="--require better"):
        check_gate(same, allow_regression=False, require="better")
    record = same.record()
    assert record["passed"] and record["tuned"]["n_runs"] == 9
    assert record["verdict"] == "no_evidence" and record["difference_s_per_die"] == 0.0


def test_cli_export_of_a_bad_trial_exits_2_naming_both_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    from tuner.cli.main import main

    study = _gate_study(tmp_path)
    study.add_trial(optuna.trial.create_trial(
        value=1.0, user_attrs={"aligner_params": {"max_iterations": 1}}))
    out = tmp_path / "bad.yaml"
    argv = ["export", "--study-name", "g", "--storage", f"sqlite:///{tmp_path / 'g.db'}",
            "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "export refused" in err and "s/die" in err
    assert not out.exists()
    assert main([*argv, "--allow-regression"]) == 0
    text = out.read_text()
    assert "gate:" in text and "passed: false" in text and "verdict: worse" in text
    assert np.isfinite(yaml.safe_load(text)["provenance"]["gate"]["tuned"]["expected_s_per_die"])


def test_the_default_tuning_suite_is_written_once_into_the_cache(tmp_path: Path) -> None:
    from tuner.sim.world_files import (
        DEFAULT_SUITE_SIZE,
        MANIFEST_NAME,
        default_suite_dir,
        ensure_tuning_suite,
        read_manifest,
    )

    folder = ensure_tuning_suite(tmp_path)
    assert folder == default_suite_dir(tmp_path) and folder.parent == tmp_path
    rows = read_manifest(folder)
    assert len(rows) == 8 + DEFAULT_SUITE_SIZE
    assert len(list(folder.glob("*.csv"))) == 8 + DEFAULT_SUITE_SIZE
    per_family = Counter(str(row["family"]) for row in rows)
    # four scans of each of the nine families: two let a study fit a few peak positions
    assert per_family.pop("bundled") == 8 and len(per_family) == 9
    assert set(per_family.values()) == {4}
    stamp = (folder / MANIFEST_NAME).stat().st_mtime_ns
    assert ensure_tuning_suite(tmp_path) == folder
    assert (folder / MANIFEST_NAME).stat().st_mtime_ns == stamp  # not rewritten
    assert [p.name for p in tmp_path.iterdir()] == [folder.name]  # no scratch folder left
