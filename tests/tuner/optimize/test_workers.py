"""Several worker processes on one PostgreSQL study: concurrency, creation race, killed workers.

These tests need the PostgreSQL server of the machine (``127.0.0.1:5432``,
database ``test``; override with ``$ALIGNTUNE_TEST_POSTGRES``). Without it
they skip, except under CI (``$CI`` set), where they fail: the multi-worker
path must never pass by skipping.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterator
from functools import cache
from pathlib import Path
from typing import Any

import optuna
import pytest
from mlflow import MlflowClient

from search_spaces import paper_default_params
from tuner.errors import StudyError
from tuner.optimize import objective as objective_module
from tuner.optimize import run as tuning
from tuner.optimize import study as study_module
from tuner.optimize.config import StudyConfig, split_scenarios
from tuner.optimize.run import run_study
from tuner.optimize.storage import open_storage
from tuner.optimize.study import create_or_load
from tuner.sim.scenarios import build_suite

#: One xdist worker runs this module (``make test``: ``--dist loadgroup``): its
#: multi-process studies share the one PostgreSQL server.
pytestmark = pytest.mark.xdist_group("postgres")

State = optuna.trial.TrialState
WAIT_S = 300.0  # upper bound on any wait below; never asserted on


@pytest.fixture
def study_name(postgres: str) -> Iterator[str]:
    """A unique study name; the study is deleted at the end."""
    name = f"test-workers-{uuid.uuid4().hex[:12]}"
    yield name
    try:
        optuna.delete_study(study_name=name, storage=_storage(postgres))
    except KeyError:
        pass


def _command(name: str, storage: str, scans: Path, tracking: str, trials: int,
             algorithm: str = "fix_grad", *extra: str) -> list[str]:
    return [sys.executable, "-m", "tuner.cli", "tune", "--algorithm", algorithm,
            "--regime", "HS-NH", "--study-name", name, "--storage", storage,
            "--scans", str(scans), "--holdout", "1", "--compute", "fixed",
            "--trials", str(trials), "--tracking-uri", tracking, "--quiet", *extra]


def _env(**extra: str) -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1", **extra}


@cache
def _storage(url: str) -> optuna.storages.BaseStorage:
    """One storage (one connection pool) per URL for the whole module; polls reuse it.

    Its 1 s heartbeat only sets what :func:`_wait_stale` calls stale.
    """
    return open_storage(url, 1)


def _load(storage: str, name: str) -> optuna.Study:
    return optuna.load_study(study_name=name, storage=_storage(storage))


def _runs(tracking: str, experiment: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(parent runs by id, trial runs by id) of one MLflow experiment."""
    client = MlflowClient(tracking)
    found = client.get_experiment_by_name(experiment)
    runs = client.search_runs([found.experiment_id], max_results=1000)
    kinds = {kind: {r.info.run_id: r for r in runs if r.data.tags.get("aligntune.kind") == kind}
             for kind in ("study", "trial")}
    return kinds["study"], kinds["trial"]


def _wait_for(condition: Any, what: str, proc: subprocess.Popen | None = None) -> Any:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"process ended (exit {proc.returncode}) before {what}")
        time.sleep(0.1)
    pytest.fail(f"gave up waiting for {what}")


def _wait_stale(storage: str, name: str) -> None:
    """Until the storage calls every RUNNING trial stale (old heartbeat, or none past the grace)."""
    rdb = _storage(storage)
    study_id = rdb.get_study_id_from_name(name)

    def all_stale() -> bool:
        running = {t._trial_id for t in _load(storage, name).get_trials(states=(State.RUNNING,))}
        return running <= set(rdb._get_stale_trial_ids(study_id))

    _wait_for(all_stale, "the killed trial to go stale")


# --- concurrency ---------------------------------------------------------------------


@pytest.mark.slow
def test_concurrent_invocations_and_workers_share_one_study(
    postgres: str, study_name: str, scans: Path, tmp_path: Path
) -> None:
    tracking = f"sqlite:///{tmp_path}/mlflow.db"
    procs = [subprocess.Popen(_command(study_name, postgres, scans, tracking, 3), cwd=tmp_path,
                              env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]  # two fresh invocations race to create
    for proc in procs:
        out, err = proc.communicate(timeout=WAIT_S)
        assert proc.returncode == 0, err
        assert "3 new trials" in out
    workers = subprocess.run(_command(study_name, postgres, scans, tracking, 5, "fix_grad",
                                      "--n-workers", "2"),
                             cwd=tmp_path, env=_env(), capture_output=True, text=True,
                             timeout=WAIT_S)
    assert workers.returncode == 0, workers.stderr
    assert "5 new trials" in workers.stdout

    trials = _load(postgres, study_name).trials
    assert sorted(t.number for t in trials) == list(range(11))
    assert all(t.state in (State.COMPLETE, State.PRUNED) for t in trials)
    assert [t.number for t in trials if t.user_attrs["paper_default"]] == [0]
    parents, runs = _runs(tracking, study_name)
    assert len(parents) == 3
    assert {t.user_attrs["mlflow_run_id"] for t in trials} == set(runs)
    children = Counter(r.data.tags["mlflow.parentRunId"] for r in runs.values())
    assert children == {run_id: int(p.data.params["n_trials"]) for run_id, p in parents.items()}
    assert sorted(children.values()) == [3, 3, 5]
    numbers = sorted(int(r.data.tags["aligntune.trial_number"]) for r in runs.values())
    assert numbers == list(range(11))


def test_a_second_creator_waits_and_enqueues_no_second_paper_default(
    postgres: str, study_name: str, scans: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = StudyConfig(algorithm="fix_grad", regime="HS-NH", storage=postgres,
                         study_name=study_name, scans_dir=scans, holdout=1)
    split = split_scenarios(build_suite(scans), 1, seed=0)
    entered, release = threading.Event(), threading.Event()
    real_initialise = study_module._initialise

    def slow_initialise(*args: Any) -> None:
        entered.set()
        assert release.wait(WAIT_S)
        real_initialise(*args)

    monkeypatch.setattr(study_module, "_initialise", slow_initialise)
    opened: dict[str, optuna.Study] = {}

    def open_as(who: str) -> None:
        opened[who] = create_or_load(config, split, None)

    creator = threading.Thread(target=open_as, args=("creator",))
    creator.start()
    assert entered.wait(WAIT_S)  # the creator made the study and is initialising it
    joiner = threading.Thread(target=open_as, args=("joiner",))
    joiner.start()
    joiner.join(timeout=1.0)
    assert joiner.is_alive(), "the joiner must wait for the creator's attributes"
    release.set()
    creator.join(WAIT_S)
    joiner.join(WAIT_S)
    assert set(opened) == {"creator", "joiner"}
    assert opened["joiner"].user_attrs["holdout_datasets"] == split.heldout_datasets
    waiting = _load(postgres, study_name).get_trials(states=(State.WAITING,))
    assert [t.user_attrs["paper_default"] for t in waiting] == [True]


def test_a_study_never_initialised_by_aligntune_is_refused(
    postgres: str, study_name: str, scans: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    optuna.create_study(study_name=study_name, storage=_storage(postgres))
    monkeypatch.setattr(study_module, "INIT_WAIT_S", 0.3)
    config = StudyConfig(algorithm="fix_grad", regime="HS-NH", storage=postgres,
                         study_name=study_name, scans_dir=scans, holdout=1)
    with pytest.raises(StudyError, match="no aligntune attributes"):
        create_or_load(config, split_scenarios(build_suite(scans), 1, seed=0), None)


def test_bad_heartbeat_env_is_one_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ALIGNTUNE_HEARTBEAT_S", "0")
    with pytest.raises(StudyError, match="ALIGNTUNE_HEARTBEAT_S='0'"):
        StudyConfig(algorithm="fix_grad", regime="HS-H", storage="sqlite:///x.db")
    monkeypatch.setenv("ALIGNTUNE_HEARTBEAT_S", "2")
    assert StudyConfig(algorithm="fix_grad", regime="HS-H", storage="x").heartbeat_s == 2


# --- faults ---------------------------------------------------------------------------


def _complete(study: optuna.Study) -> dict[int, optuna.trial.FrozenTrial]:
    return {t.number: t for t in study.get_trials(states=(State.COMPLETE,))}


def _assert_kept(before: dict[int, optuna.trial.FrozenTrial], study: optuna.Study,
                 tracking: str) -> None:
    """Every trial COMPLETE before the kill is still COMPLETE, with its MLflow run."""
    after = _complete(study)
    client = MlflowClient(tracking)
    for number, trial in before.items():
        assert after[number].value == trial.value
        run = client.get_run(trial.user_attrs["mlflow_run_id"])
        assert run.info.status == "FINISHED"
        assert run.data.tags["aligntune.state"] == "COMPLETE"


@pytest.mark.slow
def test_sigkilled_worker_its_trial_fails_and_the_same_command_resumes(
    postgres: str, study_name: str, scans: Path, tmp_path: Path
) -> None:
    tracking = f"sqlite:///{tmp_path}/mlflow.db"
    env = _env(ALIGNTUNE_HEARTBEAT_S="1")
    command = _command(study_name, postgres, scans, tracking, 20, "local_bo")
    at = command.index("tune") + 1
    command[at:at] = ["--n-workers", "1"]  # one process: one trial is RUNNING when killed
    proc = subprocess.Popen(command, cwd=tmp_path, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def mid_trial() -> bool:
        try:
            states = {t.state for t in _load(postgres, study_name).get_trials()}  # one snapshot
        except KeyError:
            return False
        return {State.COMPLETE, State.RUNNING} <= states

    try:
        _wait_for(mid_trial, "a COMPLETE and a RUNNING trial", proc)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=WAIT_S)
    assert proc.returncode == -signal.SIGKILL
    frozen = _load(postgres, study_name)  # nothing writes to it any more
    complete = _complete(frozen)
    (killed,) = [t.number for t in frozen.get_trials(states=(State.RUNNING,))]
    _wait_stale(postgres, study_name)
    # The next trial runs the paper defaults: a sampled Local BO config can take minutes.
    frozen.enqueue_trial(paper_default_params("local_bo"))

    resumed = subprocess.run([*command[:-4], "1", *command[-3:]], cwd=tmp_path, env=env,
                             capture_output=True, text=True, timeout=WAIT_S)
    assert resumed.returncode == 0, resumed.stderr
    study = _load(postgres, study_name)
    assert study.trials[killed].state == State.FAIL
    assert not study.get_trials(states=(State.RUNNING,))
    _assert_kept(complete, study, tracking)
    assert len(_complete(study)) == len(complete) + 1
    _assert_failed_run(tracking, study_name, killed)
    parents, _ = _runs(tracking, study_name)
    statuses = sorted(run.info.status for run in parents.values())
    assert statuses == ["FINISHED", "KILLED"]  # the killed invocation's run closed by the next


def _assert_failed_run(tracking: str, study_name: str, number: int) -> None:
    """The trial the heartbeat failed has exactly one MLflow run: FAILED, saying why."""
    _, trial_runs = _runs(tracking, study_name)
    (run,) = [r for r in trial_runs.values()
              if r.data.tags["aligntune.trial_number"] == str(number)]
    assert run.info.status == "FAILED" and run.data.tags["aligntune.state"] == "FAIL"
    assert run.data.tags["aligntune.failure"] == objective_module.STALE_FAILURE


class _RecordingContext:
    """A multiprocessing context that remembers the processes it makes."""

    def __init__(self, context: Any, spawned: list[Any]) -> None:
        self._context, self._spawned = context, spawned

    def __getattr__(self, name: str) -> Any:
        return getattr(self._context, name)

    def Process(self, *args: Any, **kwargs: Any) -> Any:  # noqa: N802 (multiprocessing's name)
        process = self._context.Process(*args, **kwargs)
        self._spawned.append(process)
        return process


@pytest.mark.slow
def test_a_dead_worker_is_reported_and_completed_trials_are_kept(
    postgres: str, study_name: str, scans: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    tracking = f"sqlite:///{tmp_path}/mlflow.db"
    config = StudyConfig(algorithm="fix_grad", regime="HS-NH", storage=postgres,
                         study_name=study_name, scans_dir=scans, holdout=1, compute="fixed",
                         sampler="random", pruner="none", heartbeat_s=1)
    spawned: list[Any] = []
    real_context = tuning.get_context
    monkeypatch.setattr(tuning, "get_context",
                        lambda method: _RecordingContext(real_context(method), spawned))
    seen: dict[int, Any] = {}
    stop = threading.Event()

    def ready() -> bool:
        try:
            return bool(spawned and spawned[0].pid and _complete(_load(postgres, study_name)))
        except KeyError:
            return False

    def kill_worker_0() -> None:
        while not (stop.is_set() or ready()):
            time.sleep(0.1)
        if not stop.is_set():
            os.kill(spawned[0].pid, signal.SIGKILL)
            seen.update(_complete(_load(postgres, study_name)))

    killer = threading.Thread(target=kill_worker_0, daemon=True)
    killer.start()
    try:
        with pytest.raises(StudyError, match=r"aligntune-worker-0 exit -9 \(SIGKILL\)"):
            run_study(config, 60, n_workers=2, tracking_uri=tracking)
    finally:
        stop.set()
        killer.join(WAIT_S)
    assert seen
    study = _load(postgres, study_name)
    assert len(_complete(study)) >= 30  # worker 1 ran its whole share
    _assert_kept(seen, study, tracking)

    _wait_stale(postgres, study_name)
    complete = _complete(study)
    outcome = run_study(config, 1, tracking_uri=tracking)
    assert outcome.n_new_trials == 1
    assert not outcome.study.get_trials(states=(State.RUNNING,))
    _assert_kept(complete, outcome.study, tracking)
    assert len(_complete(outcome.study)) == len(complete) + 1
    for trial in outcome.study.get_trials(states=(State.FAIL,)):
        _assert_failed_run(tracking, study_name, trial.number)


@pytest.mark.slow
def test_processes_opening_an_empty_database_at_once_all_succeed(
        postgres: str, pg_execute: Callable[[str, str], None]) -> None:
    """Each RDBStorage creates the tables; on an empty schema the losers of that race retry."""
    schema = f"race_{uuid.uuid4().hex[:12]}"
    url = f"{postgres}?options=-csearch_path%3D{schema}"
    pg_execute(postgres, f"CREATE SCHEMA {schema}")
    code = f"from tuner.optimize.storage import open_storage; open_storage({url!r})"
    try:
        procs = [subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True)
                 for _ in range(4)]
        errors = [proc.communicate(timeout=WAIT_S)[1] for proc in procs]
        assert [proc.returncode for proc in procs] == [0] * 4, errors
    finally:
        pg_execute(postgres, f"DROP SCHEMA {schema} CASCADE")
