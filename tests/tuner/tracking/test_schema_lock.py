"""Several processes meeting a fresh PostgreSQL tracking database: one builds MLflow's schema.

Each test makes its own database on the machine's PostgreSQL server
(``$ALIGNTUNE_TEST_POSTGRES``, default ``127.0.0.1:5432`` as user postgres) and
drops it afterwards; without a server they skip (fail under CI, as the
multi-worker tests do).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import optuna
import pytest

from tuner.errors import TrackingError
from tuner.optimize.storage import open_storage
from tuner.sim.scans import bundled_scans_dir
from tuner.tracking.schema_lock import schema_lock

pytestmark = pytest.mark.xdist_group("postgres")
ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture
def fresh_database(postgres: str, pg_execute: Callable[[str, str], None]) -> Iterator[str]:
    """The URL of a new, empty database (dropped at the end)."""
    name = f"aligntune_t_{uuid.uuid4().hex[:12]}"
    pg_execute(postgres, f"CREATE DATABASE {name}")
    try:
        yield postgres.rsplit("/", 1)[0] + f"/{name}"
    finally:
        pg_execute(postgres, f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")


def test_a_held_schema_lock_makes_the_next_process_wait_then_fail_in_one_line(
        fresh_database: str) -> None:
    with schema_lock(fresh_database):
        started = time.monotonic()
        with pytest.raises(TrackingError) as info, schema_lock(fresh_database, wait_s=0.3):
            pass
        assert time.monotonic() - started >= 0.3
    assert "another process has been creating its tables for 0 s" in str(info.value)
    with schema_lock(fresh_database, wait_s=0.3):  # released: the next one gets it at once
        pass


def test_schema_lock_is_a_no_op_for_sqlite(tmp_path: Path) -> None:
    with schema_lock(f"sqlite:///{tmp_path / 'm.db'}", wait_s=0.0):
        pass
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_four_tune_processes_on_a_fresh_tracking_database_all_succeed_quietly(
        fresh_database: str, tmp_path: Path, pg_execute: Callable[[str, str], None]) -> None:
    """The four of them used to race on MLflow's CREATE TABLE: UniqueViolation, exit 2."""
    store = fresh_database.rsplit("/", 1)[0] + f"/{fresh_database.rsplit('/', 1)[1]}_st"
    pg_execute(fresh_database, f"CREATE DATABASE {store.rsplit('/', 1)[1]}")
    scans = tmp_path / "one"
    scans.mkdir()
    (scans / "scan_01.csv").write_bytes((bundled_scans_dir() / "scan_01.csv").read_bytes())
    command = [sys.executable, "-m", "tuner.cli", "tune", "--algorithm", "fix_grad",
               "--regime", "HS-H", "--trials", "2", "--scans", str(scans), "--holdout", "0",
               "--compute", "fixed", "--storage", store, "--tracking-uri", fresh_database,
               "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "ALIGNTUNE_CACHE_DIR": str(tmp_path / "c")}
    try:
        procs = [subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True) for _ in range(4)]
        errors = [proc.communicate(timeout=600)[1] for proc in procs]
        assert [proc.returncode for proc in procs] == [0] * 4, errors
        assert errors == [""] * 4  # no UniqueViolation warning, no retry chatter
        study = optuna.load_study(study_name="fix_grad-HS-H", storage=open_storage(store))
        states = [t.state for t in study.trials]
        finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
        assert len(states) == 8 and all(state in finished for state in states), states
        assert states.count(optuna.trial.TrialState.COMPLETE) >= 5  # the pruners' startup
    finally:
        pg_execute(fresh_database,
                   f"DROP DATABASE IF EXISTS {store.rsplit('/', 1)[1]} WITH (FORCE)")
