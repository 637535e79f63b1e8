"""``aligntune tune --wafer``: a study whose problems are simulated wafers (issue 14)."""

from __future__ import annotations

import math
from pathlib import Path

import optuna
import pytest

from algorithms import REGISTRY
from tuner.cli.main import main
from tuner.optimize.config import StudyConfig
from tuner.optimize.run import run_study
from tuner.optimize.trial_record import aligner_params
from tuner.wafer.campaign import WaferRun, run_wafer

FAILURE_COST_S = 60.0


def _config(tmp_path: Path, **overrides) -> StudyConfig:
    settings = dict(
        algorithm="fix_grad", regime="HS-NH", storage=f"sqlite:///{tmp_path}/optuna.db",
        study_name="w", sampler="random", seed=4, compute="excluded", wafer=True,
        wafer_dies=8, train_wafers=2, heldout_wafers=1, prior="affine",
        objectives=("expected_s_per_wafer",), failure_cost_s=FAILURE_COST_S,
    )
    settings.update(overrides)
    return StudyConfig(**settings)


def _by_hand(params: dict, wafers: range, seed: int = 4, dies: int = 8) -> tuple[float, list]:
    """Expected s per wafer summed die by die from independent ``run_wafer`` calls."""
    totals, first = [], []
    for wafer in wafers:
        rows = run_wafer(WaferRun("fix_grad", params, "HS-NH", wafer, seed, "affine", dies,
                                  compute="excluded", physics="ideal"))
        assert len(rows) == dies
        totals.append(sum(r["time_s"] + (0.0 if r["success"] else FAILURE_COST_S)
                          for r in rows))
        first.append(totals[-1])
    return sum(totals) / len(totals), first


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> optuna.Study:
    tmp_path = tmp_path_factory.mktemp("wafer_study")
    outcome = run_study(_config(tmp_path), 2, tracking=False)
    assert outcome.n_new_trials == 2
    return outcome.study


def test_trial_values_are_expected_seconds_per_wafer_recomputed(study: optuna.Study) -> None:
    trials = study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
    assert len(trials) == 2
    for trial in trials:
        expected, per_wafer = _by_hand(aligner_params("fix_grad", trial), range(2))
        assert trial.value == pytest.approx(expected, rel=1e-12)
        assert trial.user_attrs["expected_s_per_wafer"] == pytest.approx(expected, rel=1e-12)
        # the pruner got the first wafer's figure (step 1), the last wafer is the value
        assert trial.intermediate_values == {1: pytest.approx(per_wafer[0], rel=1e-12)}
    assert trials[0].params != trials[1].params  # trial 1 is a sampled config


def test_trial_0_is_the_paper_default_and_heldout_is_recorded(study: optuna.Study) -> None:
    trial0 = study.trials[0]
    assert trial0.user_attrs["paper_default"] is True
    assert aligner_params("fix_grad", trial0) == REGISTRY["fix_grad"].Params().model_dump(
        mode="json")
    for trial in study.get_trials(states=(optuna.trial.TrialState.COMPLETE,)):
        heldout, _ = _by_hand(aligner_params("fix_grad", trial), range(1000, 1001))
        assert trial.user_attrs["heldout_expected_s_per_wafer"] == pytest.approx(heldout,
                                                                                rel=1e-12)
        assert math.isfinite(trial.user_attrs["heldout_failures_per_wafer"])
    assert study.user_attrs["wafer"] == {"dies": 8, "train_wafers": 2, "heldout_wafers": 1,
                                         "prior": "affine", "campaign_seed": 4}
    assert study.user_attrs["objectives"] == ["expected_s_per_wafer"]
    assert study.directions == [optuna.study.StudyDirection.MINIMIZE]


def _tune(tmp_path: Path, *extra: str) -> list[str]:
    return ["tune", "--algorithm", "fix_grad", "--regime", "HS-NH", "--trials", "1",
            "--storage", f"sqlite:///{tmp_path}/optuna.db", "--study-name", "w",
            "--compute", "excluded", "--no-tracking", "--quiet", *extra]


def _one_line_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str], needle: str) -> None:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert needle in err


def test_resume_with_other_wafer_settings_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    wafer = ["--wafer", "--wafer-dies", "4", "--wafers", "1", "--heldout-wafers", "0"]
    assert main(_tune(tmp_path, *wafer)) == 0
    capsys.readouterr()
    assert main(_tune(tmp_path, *wafer)) == 0  # the same settings resume
    assert "2 complete" in capsys.readouterr().out
    _one_line_exit_2(capsys, _tune(tmp_path, "--wafer", "--wafer-dies", "5", "--wafers", "1",
                                   "--heldout-wafers", "0"), "was made for wafer=")
    _one_line_exit_2(capsys, _tune(tmp_path, *wafer, "--prior", "gp"), "'prior': 'affine'")
    _one_line_exit_2(capsys, _tune(tmp_path, "--noise", "0,0", "--seeds", "1"),
                     "not None")  # a scan study on the wafer study's name


@pytest.mark.parametrize(("extra", "needle"), [
    (["--wafer-dies", "0"], "--wafer-dies 0"),
    (["--wafer-dies", "100000"], "--wafer-dies 100000"),
    (["--wafers", "0"], "--wafers 0"),
    (["--heldout-wafers", "-1"], "--heldout-wafers -1"),
    (["--prior", "spline"], "--prior 'spline'"),
    (["--objective", "score"], "objective 'score'"),
    (["--objectives", "success,time"], "objective 'success,time'"),
    (["--min-success", "0.9", "--sampler", "tpe"], "--min-success 0.9 with --wafer"),
    (["--channels", "4", "--algorithm", "fix_grad"], "--channels 4"),
])
def test_bad_wafer_values_fail_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             extra: list[str], needle: str) -> None:
    _one_line_exit_2(capsys, _tune(tmp_path, "--wafer", *extra), needle)
    assert not (tmp_path / "optuna.db").exists()  # nothing written


def test_export_gates_on_the_heldout_wafers(study: optuna.Study, tmp_path: Path) -> None:
    from tuner.errors import GateError
    from tuner.optimize.gate import wafer_gate

    trial0, trial1 = study.trials[0], study.trials[1]
    notes: list[str] = []
    wafer_gate(study, trial0, False, notes)  # the default against itself passes
    assert notes and notes[0].startswith("wafer gate: pass on point estimates")
    assert "no paired interval" in notes[0]
    tuned = trial1.user_attrs["heldout_expected_s_per_wafer"]
    default = trial0.user_attrs["heldout_expected_s_per_wafer"]
    if tuned > default:
        with pytest.raises(GateError, match="held-out wafers"):
            wafer_gate(study, trial1, False, [])
        notes = []
        wafer_gate(study, trial1, True, notes)
        assert "--allow-regression" in notes[0]
    else:
        notes = []
        wafer_gate(study, trial1, False, notes)
        assert notes[0].startswith("wafer gate: pass")
