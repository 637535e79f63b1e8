"""Optuna studies end to end on temporary stores: resume, trial 0, pruning, MLflow, compare."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import optuna
import pytest
from mlflow import MlflowClient

from algorithms import REGISTRY
from search_spaces import paper_default_params
from tuner.cli.main import main
from tuner.errors import StudyError
from tuner.optimize import objective as objective_module
from tuner.optimize import study as study_module
from tuner.optimize.config import StudyConfig, split_scenarios
from tuner.optimize.run import run_study
from tuner.optimize.trial_record import MAX_ATTR_CHARS, aligner_params
from tuner.sim.scenarios import build_suite

State = optuna.trial.TrialState


def _config(tmp_path: Path, scans: Path, **overrides) -> StudyConfig:
    settings = dict(
        algorithm="fix_grad", regime="HS-H", storage=f"sqlite:///{tmp_path}/optuna.db",
        scans_dir=scans, holdout=1, sampler="random", compute="fixed", seed=3,
    )
    settings.update(overrides)
    return StudyConfig(**settings)


def _tracking(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path}/mlflow.db"


def test_study_resumes_adds_trials_and_keeps_its_holdout(tmp_path: Path, scans: Path) -> None:
    config = _config(tmp_path, scans)
    first = run_study(config, 3, tracking=False)
    held = first.study.user_attrs["holdout_datasets"]
    assert len(held) == 1
    second = run_study(_config(tmp_path, scans, seed=99), 2, tracking=False)
    assert second.n_new_trials == 2
    assert len(second.study.trials) == 5
    assert second.study.user_attrs["holdout_datasets"] == held
    assert sorted(t.number for t in second.study.trials) == list(range(5))


def test_trial_0_runs_the_paper_defaults(tmp_path: Path, scans: Path) -> None:
    outcome = run_study(_config(tmp_path, scans), 2, tracking=False)
    trial0 = outcome.study.trials[0]
    assert trial0.user_attrs["paper_default"] is True
    paper_params = REGISTRY["fix_grad"].Params().model_dump(mode="json")
    assert aligner_params("fix_grad", trial0) == paper_params  # rebuilt from trial.params
    for trial in outcome.study.trials:  # every attr is short (optuna-dashboard's table)
        assert "aligner_params" not in trial.user_attrs
        assert all(len(json.dumps(v)) <= MAX_ATTR_CHARS for v in trial.user_attrs.values())
    assert trial0.value == trial0.user_attrs["train_score"]
    assert 0.0 <= trial0.user_attrs["heldout_score"] <= 1.0
    assert outcome.study.trials[1].user_attrs["paper_default"] is False


class _PruneAll(optuna.pruners.BasePruner):
    """Prunes every trial but the first at its first report."""

    def prune(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> bool:
        return trial.number > 0


def test_pruned_trials_are_recorded_as_pruned_and_mlflow_holds_every_run(
    tmp_path: Path, scans: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(study_module, "make_pruner", lambda name: _PruneAll())
    uri = _tracking(tmp_path)
    outcome = run_study(_config(tmp_path, scans, report_every=3), 4, tracking_uri=uri)
    states = [t.state for t in outcome.study.trials]
    assert states == [State.COMPLETE, State.PRUNED, State.PRUNED, State.PRUNED]

    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name("fix_grad-HS-H")
    runs = client.search_runs([experiment.experiment_id])
    parents = [r for r in runs if r.data.tags.get("aligntune.kind") == "study"]
    trials = [r for r in runs if r.data.tags.get("aligntune.kind") == "trial"]
    assert len(parents) == 1 and len(trials) == 4
    assert {r.data.tags["mlflow.parentRunId"] for r in trials} == {parents[0].info.run_id}
    by_number = {int(r.data.tags["aligntune.trial_number"]): r for r in trials}
    assert [by_number[i].data.tags["aligntune.state"] for i in range(4)] == [
        "COMPLETE", "PRUNED", "PRUNED", "PRUNED"]
    complete = by_number[0]
    for metric in ("train_score", "success_rate", "success_ci95_low", "success_ci95_high",
                   "mean_time_s", "median_time_s", "mean_time_au", "mean_steps", "mean_accuracy",
                   "heldout_score", "heldout_success_rate"):
        assert metric in complete.data.metrics, metric
    assert not {"objective", "success_low", "success_high"} & set(complete.data.metrics)
    assert complete.data.params["initial_step_v"] == "4.0"
    # The sampler's name beside the value it expands to (paper default: 7 points, 20 V apart).
    assert complete.data.params["seed_points_per_axis"] == "7"
    assert complete.data.params["seed_grid_v"] == "[0.0, 20.0, 40.0, 60.0, 80.0, 100.0, 120.0]"
    # Statuses: COMPLETE -> FINISHED, PRUNED -> KILLED (stopped early on purpose).
    assert [by_number[i].info.status for i in range(4)] == [
        "FINISHED", "KILLED", "KILLED", "KILLED"]
    # Each run spans its Optuna trial: it starts at (not before) the trial's start, and ends
    # when the trial's work ended, before Optuna stamps the trial complete.
    for trial in outcome.study.trials:
        info = by_number[trial.number].info
        assert trial.datetime_start.timestamp() * 1000 <= info.start_time <= info.end_time
        assert info.end_time <= trial.datetime_complete.timestamp() * 1000
    # Pruned at its first report (3 scenarios): the score that pruned it is a step metric.
    for number in (1, 2, 3):
        history = client.get_metric_history(by_number[number].info.run_id,
                                            "intermediate_train_score")
        frozen = outcome.study.trials[number]
        assert list(frozen.intermediate_values) == [3]
        assert {m.step: m.value for m in history} == {  # MLflow: 6 significant digits
            3: pytest.approx(frozen.intermediate_values[3], rel=1e-5)}
        # Marked apart: tagged, no complete trial's metric, partial figures named so.
        run = by_number[number].data
        assert run.tags["aligntune.pruned"] == "true"
        assert run.tags["aligntune.pruned_at_step"] == "3" and run.metrics["pruned_at_step"] == 3
        assert not {"train_score", "success_rate", "expected_s_per_die"} & set(run.metrics)
        assert run.metrics["partial_train_score"] == pytest.approx(
            frozen.intermediate_values[3], rel=1e-5)
        assert 0.0 <= run.metrics["partial_success_rate"] <= 1.0
        assert run.metrics["partial_mean_time_s"] > 0 and run.metrics["partial_mean_steps"] > 0
        assert run.metrics["partial_expected_s_per_die"] >= run.metrics["partial_mean_time_s"]
        assert frozen.user_attrs["pruned_at_step"] == 3
    assert complete.data.tags["aligntune.pruned"] == "false"
    assert "pruned_at_step" not in complete.data.metrics
    import tempfile as tempfile_module

    with tempfile_module.TemporaryDirectory() as tmp:  # the full params, as a trial artifact
        local = client.download_artifacts(complete.info.run_id, "aligner_params.json", tmp)
        assert json.loads(Path(local).read_text()) == aligner_params(
            "fix_grad", outcome.study.trials[0])
    # Trial 0 reported every 3 training scenarios (9 windows per training scan), not after
    # the last one (its final value is train_score).
    n_train = 9 * len(outcome.study.user_attrs["train_datasets"])
    steps = [m.step for m in client.get_metric_history(complete.info.run_id,
                                                        "intermediate_train_score")]
    assert steps == list(range(3, n_train, 3))
    assert outcome.study.metric_names == ["train_score"]
    assert outcome.study.trials[0].user_attrs["success_ci95_low"] <= outcome.study.trials[
        0].user_attrs["success_rate"] <= outcome.study.trials[0].user_attrs["success_ci95_high"]
    parent = parents[0].data
    assert parent.params["sampler_seed"] == "3" and parent.params["seeds_per_scenario"] == "1"
    assert parent.tags["aligntune.storage"] == f"sqlite:///{tmp_path.resolve()}/optuna.db"
    for tag in ("aligntune.host", "aligntune.pid", "aligntune.process_started_utc"):
        assert tag in parent.tags
    # The objective recomputed by hand from the trial's own results.csv artifact.
    import math
    import tempfile

    import pandas as pd

    with tempfile.TemporaryDirectory() as tmp:
        frame = pd.read_csv(client.download_artifacts(complete.info.run_id, "results.csv", tmp),
                            keep_default_na=False)
    low, high = _config(tmp_path, scans).bounds_au
    ok = (frame["success"].astype(str) == "True") & (frame["error"] == "")
    per = [min(max(math.log(high / max(t, low)) / math.log(high / low), 0.0), 1.0) if s else 0.0
           for t, s in zip(frame["time_au"].astype(float), ok)]
    assert len(frame) == 18  # 3 scans x 9 windows, one scan held out; fix_grad is deterministic
    assert outcome.study.trials[0].value == pytest.approx(sum(per) / len(per), abs=1e-12)
    # MLflow shows 6 significant digits; Optuna keeps every one.
    assert complete.data.metrics["train_score"] == pytest.approx(sum(per) / len(per), rel=1e-5)
    for tag in ("aligntune.algorithm", "aligntune.regime", "aligntune.study",
                "aligntune.sampler", "aligntune.version", "aligntune.git_commit"):
        assert tag in complete.data.tags
    pruned_results = client.list_artifacts(by_number[1].info.run_id)
    # the scenarios run before pruning, and the aligner's full params
    assert [a.path for a in pruned_results] == ["aligner_params.json", "results.csv"]
    artifacts = {a.path for a in client.list_artifacts(parents[0].info.run_id)}
    assert {"best_trial_results.csv", "data_profile_best_vs_paper.png",
            "optimization_history.png"} <= artifacts

    assert main(["compare", "--tracking-uri", uri, "--format", "csv"]) == 0
    out = capsys.readouterr().out
    assert "fix_grad,HS-H,fix_grad-HS-H" in out


@pytest.mark.parametrize("sampler", ["tpe", "gp", "cmaes", "random", "nsga2"])
def test_every_sampler_runs_a_study(tmp_path: Path, scans: Path, sampler: str) -> None:
    outcome = run_study(_config(tmp_path, scans, sampler=sampler, heartbeat_s=7), 3,
                        tracking=False)
    assert [t.state for t in outcome.study.trials] == [State.COMPLETE] * 3
    expected = {"tpe": optuna.samplers.TPESampler, "gp": optuna.samplers.GPSampler,
                "cmaes": optuna.samplers.CmaEsSampler, "random": optuna.samplers.RandomSampler,
                "nsga2": optuna.samplers.NSGAIISampler}
    assert type(outcome.study.sampler) is expected[sampler]
    assert len({tuple(sorted(t.params.items())) for t in outcome.study.trials}) == 3


def test_heartbeat_flag_reaches_the_study_config(capsys: pytest.CaptureFixture[str]) -> None:
    from tuner.cli.main import build_parser
    from tuner.cli.tune import _config

    args = build_parser().parse_args(["tune", "--algorithm", "cross", "--regime", "HS-H",
                                      "--trials", "1", "--heartbeat-s", "5"])
    assert _config(args, "cross", "HS-H", None).heartbeat_s == 5


def test_two_objectives_give_a_pareto_front(tmp_path: Path, scans: Path) -> None:
    outcome = run_study(_config(tmp_path, scans, objectives=("success", "time")), 3,
                        tracking=False)
    assert len(outcome.study.directions) == 2
    assert outcome.study.best_trials
    assert all(len(t.values) == 2 for t in outcome.study.best_trials)
    assert outcome.study.directions == [optuna.study.StudyDirection.MAXIMIZE,
                                        optuna.study.StudyDirection.MINIMIZE]
    for trial in outcome.study.trials:
        assert trial.values == [trial.user_attrs["success_rate"], trial.user_attrs["median_time_s"]]
        assert 0.0 <= trial.values[0] <= 1.0 and trial.values[1] > 0.0
    # The front is the non-dominated set: no complete trial beats a front member on both.
    for best in outcome.study.best_trials:
        for other in outcome.study.trials:
            assert not (other.values[0] > best.values[0] and other.values[1] < best.values[1])


def test_holdout_by_name_and_bad_holdouts(scans: Path) -> None:
    suite = build_suite(scans)
    split = split_scenarios(suite, ("scan_04",), seed=0)
    assert split.heldout_datasets == ["scan_04"] and len(split.train) == 18
    with pytest.raises(StudyError, match="'scan_99'|scan_99"):
        split_scenarios(suite, ("scan_99",), seed=0)
    with pytest.raises(StudyError, match="holdout=3"):
        split_scenarios(suite, 3, seed=0)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--algorithm", "simplex", "--regime", "HS-H", "--trials", "2"], "'simplex'"),
        (["--algorithm", "fix_grad", "--regime", "HS", "--trials", "2"], "'HS'"),
        (["--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "0"],
         "expected an integer >= 1"),
        (["--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "2", "--sampler", "anneal"],
         "'anneal'"),
        (["--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "2", "--storage",
          "redis://u:hunter2@127.0.0.1/0"], "redis://u:***@127.0.0.1/0"),
        (["--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "2", "--storage",
          "postgresql://u:hunter2@127.0.0.1:1/none"], "cannot open storage"),
    ],
)
def test_bad_tune_arguments_are_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    try:
        code = main(["tune", *argv, "--tracking-uri", _tracking(tmp_path), "--quiet"])
    except SystemExit as exit_:
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert needle in err
    assert "hunter2" not in err
    assert not (tmp_path / "mlflow.db").exists()  # nothing written on bad input
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_ctrl_c_keeps_completed_trials_and_the_same_command_resumes(
    tmp_path: Path, scans: Path, interruptible: Callable[[], None]
) -> None:
    storage = f"sqlite:///{tmp_path}/optuna.db"
    command = [sys.executable, "-m", "tuner.cli", "tune", "--algorithm", "local_bo",
               "--regime", "HS-NH", "--trials", "50", "--storage", storage, "--scans", str(scans),
               "--holdout", "1", "--no-tracking", "--quiet", "--n-workers", "1"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(command, cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True,
                            preexec_fn=interruptible)
    # Interrupt only once a trial has completed and the next one is running (so the
    # FAIL below is the interrupted trial); a slow machine waits longer, never less.
    deadline = time.monotonic() + 600
    ready = False
    while time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.5)
        try:
            study = optuna.load_study(study_name="local_bo-HS-NH", storage=storage)
        except KeyError:
            continue
        if (len(study.get_trials(states=(State.COMPLETE,))) >= 1
                and study.get_trials(states=(State.RUNNING,))):
            ready = True
            break
    if not ready:
        proc.kill()
        pytest.fail(f"no trial completed before the interrupt (rc={proc.poll()}): "
                    f"{proc.communicate()[1][-2000:]}")
    proc.send_signal(signal.SIGINT)
    # The interrupted trial may sit in a BO step (torch code: the interrupt lands when it
    # returns); on a loaded shared machine that took over 60 s once (make test, -n 2).
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "rerun the same command to resume" in err
    study = optuna.load_study(study_name="local_bo-HS-NH", storage=storage)
    complete = len(study.get_trials(states=(State.COMPLETE,)))
    assert complete >= 1
    assert not study.get_trials(states=(State.RUNNING,))
    assert study.get_trials(states=(State.FAIL,))  # the interrupted trial
    # The next trial runs the paper defaults: a sampled Local BO config can take minutes.
    study.enqueue_trial(paper_default_params("local_bo"))
    resumed = subprocess.run([*command[:9], "1", *command[10:]], cwd=tmp_path, env=env,
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    study = optuna.load_study(study_name="local_bo-HS-NH", storage=storage)
    assert len(study.get_trials(states=(State.COMPLETE,))) == complete + 1


def test_a_resumed_study_refuses_other_scoring_settings(tmp_path: Path, scans: Path) -> None:
    run_study(_config(tmp_path, scans), 1, tracking=False)
    with pytest.raises(StudyError, match=r"compute='fixed', not 'measured'"):
        run_study(_config(tmp_path, scans, compute="measured"), 1, tracking=False)
    with pytest.raises(StudyError, match=r"seeds=1, not 2"):
        run_study(_config(tmp_path, scans, seeds=2), 1, tracking=False)
    with pytest.raises(StudyError, match=r"physics=.*'ideal'.*not .*'realistic'"):
        run_study(_config(tmp_path, scans, physics="realistic"), 1, tracking=False)


def test_a_study_under_physics_records_it_and_scores_on_the_physical_card(
    tmp_path: Path, scans: Path
) -> None:
    from algorithms.errors import ConfigError

    with pytest.raises(ConfigError, match="'wobbly'"):
        _config(tmp_path, scans, physics="wobbly").validate()
    outcome = run_study(_config(tmp_path, scans, physics="realistic", study_name="phys"), 1,
                        tracking=False)
    recorded = outcome.study.user_attrs["physics"]
    assert recorded["name"] == "realistic" and recorded["hysteresis"] is True
    ideal = run_study(_config(tmp_path, scans, study_name="flat"), 1, tracking=False)
    assert ideal.study.user_attrs["physics"]["name"] == "ideal"
    # Trial 0 is the paper default in both: the physics changes what it scores.
    assert outcome.study.trials[0].values != ideal.study.trials[0].values


def test_a_trial_whose_worker_died_is_failed_on_resume_and_gets_a_failed_mlflow_run(
    tmp_path: Path, scans: Path
) -> None:
    config = _config(tmp_path, scans, heartbeat_s=1)
    run_study(config, 1, tracking_uri=_tracking(tmp_path))
    # A worker that died between creating its trial and its first heartbeat left this:
    plain = optuna.storages.RDBStorage(config.storage)
    orphan_id = plain.create_new_trial(plain.get_study_id_from_name(config.name))
    orphan = plain.get_trial(orphan_id).number
    time.sleep(2 * config.heartbeat_s + 1.1)  # past the grace period (SQLite clock: 1 s steps)
    outcome = run_study(config, 1, tracking_uri=_tracking(tmp_path))
    assert outcome.study.trials[orphan].state == State.FAIL
    assert [t.state for t in outcome.study.trials] == [State.COMPLETE, State.FAIL, State.COMPLETE]
    client = MlflowClient(_tracking(tmp_path))
    experiment = client.get_experiment_by_name(config.name)
    (run,) = client.search_runs([experiment.experiment_id],
                                f"tags.`aligntune.trial_number` = '{orphan}'")
    assert run.info.status == "FAILED"
    assert run.data.tags["aligntune.failure"] == objective_module.STALE_FAILURE
    assert run.data.tags["mlflow.parentRunId"] == outcome.parent_run_id
