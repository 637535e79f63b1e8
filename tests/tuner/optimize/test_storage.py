"""The heartbeat storage: no RUNNING trial escapes it, even one whose worker died before beating."""

from __future__ import annotations

import time
from pathlib import Path

import optuna
import pytest

from tuner.optimize.storage import open_storage

State = optuna.trial.TrialState
# ask() outside optimize() is how these tests stand in for a worker; Optuna warns of it.
pytestmark = pytest.mark.filterwarnings("ignore:Heartbeat of storage:UserWarning")


def _plain_storage(url: str) -> optuna.storages.RDBStorage:
    """Optuna's own storage, without a heartbeat: what a worker killed before its first
    beat leaves.
    """
    return optuna.storages.RDBStorage(url)


def _wait_past_grace(storage: optuna.storages.RDBStorage) -> None:
    """Past the grace period; SQLite's CURRENT_TIMESTAMP has 1 s resolution, hence the
    extra 1.1 s.
    """
    time.sleep(storage.grace_period + 1.1)


def _has_heartbeat(storage: optuna.storages.RDBStorage, trial_id: int) -> bool:
    from optuna.storages._rdb import models

    with storage.scoped_session() as session:
        return models.TrialHeartbeatModel.where_trial_id(trial_id, session) is not None


def test_a_new_trial_has_its_heartbeat_at_once(tmp_path: Path) -> None:
    storage = open_storage(f"sqlite:///{tmp_path}/s.db", heartbeat_s=1)
    study = optuna.create_study(study_name="s", storage=storage)
    trial = study.ask()  # through Optuna's cache, as in optimize()
    assert _has_heartbeat(storage, trial._trial_id)
    study_id = storage.get_study_id_from_name("s")
    assert storage._get_stale_trial_ids(study_id) == []
    _wait_past_grace(storage)
    assert storage._get_stale_trial_ids(study_id) == [trial._trial_id]


def test_an_enqueued_trial_gets_its_heartbeat_when_it_starts(tmp_path: Path) -> None:
    storage = open_storage(f"sqlite:///{tmp_path}/s.db", heartbeat_s=1)
    study = optuna.create_study(study_name="s", storage=storage)
    study.enqueue_trial({"x": 1.0})
    trial = study.ask()
    assert trial.number == 0 and trial.params == {} and trial.suggest_float("x", 0, 2) == 1.0
    assert _has_heartbeat(storage, trial._trial_id)
    _wait_past_grace(storage)
    assert storage._get_stale_trial_ids(study._study_id) == [trial._trial_id]


def test_a_running_trial_without_any_heartbeat_is_failed_when_the_study_runs_again(
    tmp_path: Path,
) -> None:
    url = f"sqlite:///{tmp_path}/s.db"
    optuna.create_study(study_name="s", storage=_plain_storage(url)).ask()  # never beats
    storage = open_storage(url, heartbeat_s=3)  # the check below must run inside 6 s
    study = optuna.load_study(study_name="s", storage=storage)
    orphan = study.get_trials(states=(State.RUNNING,))[0]
    assert storage._get_stale_trial_ids(study._study_id) == []  # inside the grace period
    _wait_past_grace(storage)
    study.optimize(lambda trial: trial.suggest_float("x", 0, 1), n_trials=1)
    assert study.trials[orphan.number].state == State.FAIL
    assert [t.state for t in study.trials] == [State.FAIL, State.COMPLETE]


def test_finished_trials_are_never_stale(tmp_path: Path) -> None:
    storage = open_storage(f"sqlite:///{tmp_path}/s.db", heartbeat_s=1)
    study = optuna.create_study(study_name="s", storage=storage)
    for state in (State.COMPLETE, State.FAIL, State.PRUNED):
        study.tell(study.ask(), 1.0 if state == State.COMPLETE else None, state=state)
    _wait_past_grace(storage)
    assert storage._get_stale_trial_ids(study._study_id) == []


ASKER = """
import json, pathlib, sys, time, warnings
import optuna
from tuner.optimize.storage import open_storage
warnings.simplefilter("ignore")
optuna.logging.set_verbosity(optuna.logging.ERROR)
url, folder, index, rounds = sys.argv[1], pathlib.Path(sys.argv[2]), sys.argv[3], int(sys.argv[4])
study = optuna.load_study(study_name="s", storage=open_storage(url, 30))
(folder / f"ready-{index}").touch()
numbers = []
for round_ in range(rounds):
    while not (folder / f"go-{round_}").exists():
        time.sleep(0.001)
    numbers.append(study.ask().number)
(folder / f"asked-{index}.json").write_text(json.dumps(numbers))
"""


def test_sqlite_workers_never_pop_the_same_enqueued_trial(tmp_path: Path) -> None:
    """Optuna on plain pysqlite lets two processes pop one WAITING trial (seen in 5 of 10 tries)."""
    import json
    import subprocess
    import sys

    url, n_workers, rounds = f"sqlite:///{tmp_path}/s.db", 4, 5
    study = optuna.create_study(study_name="s", storage=open_storage(url, 30))
    for value in range(n_workers * rounds):
        study.enqueue_trial({"x": float(value)})
    procs = [subprocess.Popen([sys.executable, "-c", ASKER, url, str(tmp_path), str(i),
                               str(rounds)]) for i in range(n_workers)]
    deadline = time.monotonic() + 120
    while len(list(tmp_path.glob("ready-*"))) < n_workers and time.monotonic() < deadline:
        time.sleep(0.01)
    for round_ in range(rounds):  # each round, all workers ask at once
        (tmp_path / f"go-{round_}").touch()
        time.sleep(0.2)
    for proc in procs:
        assert proc.wait(timeout=120) == 0
    asked = [n for i in range(n_workers)
             for n in json.loads((tmp_path / f"asked-{i}.json").read_text())]
    assert sorted(asked) == list(range(n_workers * rounds))  # each trial popped exactly once


def test_sqlite_transactions_take_the_write_lock_at_their_first_read(tmp_path: Path) -> None:
    """The race above, made deterministic: a pop is read-then-update, and it is safe only
    if a transaction that has only *read* already holds SQLite's write lock (BEGIN
    IMMEDIATE). Inside a storage transaction that has run one SELECT, a second
    connection must fail to take the write lock at once; with pysqlite's deferred
    BEGIN (the regression the process race catches about half the time) it succeeds.
    The race test repeated k times would catch it with 1 - 0.5**k (k = 7: 99.2 %);
    this check catches it every time."""
    import sqlite3

    url = f"sqlite:///{tmp_path}/lock.db"
    storage = open_storage(url, 30)
    optuna.create_study(study_name="lock", storage=storage).enqueue_trial({"x": 1.0})
    with storage.engine.connect() as connection:
        waiting = connection.exec_driver_sql(
            "SELECT count(*) FROM trials WHERE state = 'WAITING'").scalar()
        assert waiting == 1
        other = sqlite3.connect(tmp_path / "lock.db", timeout=0, isolation_level=None)
        try:
            with pytest.raises(sqlite3.OperationalError, match="locked"):
                other.execute("BEGIN IMMEDIATE")
        finally:
            other.close()
    # Once the transaction ends the lock is free again.
    other = sqlite3.connect(tmp_path / "lock.db", timeout=0, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    other.execute("ROLLBACK")
    other.close()
