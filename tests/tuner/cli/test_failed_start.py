"""A ``tune`` whose start fails (the tracking store refuses it) leaves no study, no WAITING trial.

Before, the study was created (with trial 0, the paper default, WAITING) before
the tracking store was first touched, so a store that then refused the parent
run (a full disk, a file that is not a database, MLflow's retired file store)
left that study behind, and printed a warning line before the error.
"""

from __future__ import annotations

import errno
from pathlib import Path

import optuna
import pytest

from tuner.cli.main import main
from tuner.optimize.storage import open_storage
from tuner.sim.scans import bundled_scans_dir

State = optuna.trial.TrialState


@pytest.fixture(autouse=True)
def _isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
              tmp_path_factory: pytest.TempPathFactory) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("ALIGNTUNE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "surfaces"))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    (tmp_path / "one").mkdir()
    (tmp_path / "one" / "scan_01.csv").write_bytes(
        (bundled_scans_dir() / "scan_01.csv").read_bytes())


def _tune(tracking: str) -> list[str]:
    return ["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "1", "--scans",
            "one", "--holdout", "0", "--compute", "fixed", "--storage", "sqlite:///o.db",
            "--tracking-uri", tracking, "--quiet"]


def _studies(tmp_path: Path) -> list[str]:
    if not (tmp_path / "o.db").exists():
        return []
    storage = open_storage("sqlite:///o.db")
    return [s.study_name for s in optuna.get_all_study_summaries(storage)]


def _one_error(capsys: pytest.CaptureFixture[str], code: int) -> str:
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("aligntune: error: "), err
    return err


def test_a_tracking_file_that_is_not_a_database_leaves_no_study(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "notdb.db").write_text("hello\n")
    err = _one_error(capsys, main(_tune("sqlite:///notdb.db")))
    assert "file is not a database" in err
    assert _studies(tmp_path) == []
    assert (tmp_path / "notdb.db").read_text() == "hello\n"


def test_mlflows_retired_file_store_fails_before_the_study(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("MLFLOW_ALLOW_FILE_STORE", raising=False)
    (tmp_path / "mlruns").mkdir()
    _one_error(capsys, main(_tune((tmp_path / "mlruns").as_uri())))
    assert _studies(tmp_path) == []


def test_a_parent_run_refused_by_a_full_disk_leaves_no_waiting_trial(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    from tuner.tracking.tracker import Tracker

    def full(self: object, *args: object, **kwargs: object) -> str:
        raise OSError(errno.ENOSPC, "No space left on device", "mlflow.db")

    monkeypatch.setattr(Tracker, "start_parent_run", full)
    err = _one_error(capsys, main(_tune("sqlite:///m.db")))
    assert "No space left on device" in err
    assert _studies(tmp_path) == []  # the study made for the run is gone with its trial 0


def test_a_failed_start_keeps_a_study_that_already_had_trials(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    from tuner.tracking.tracker import Tracker

    assert main(_tune("sqlite:///m.db")) == 0
    capsys.readouterr()

    def full(self: object, *args: object, **kwargs: object) -> str:
        raise OSError(errno.ENOSPC, "No space left on device", "mlflow.db")

    monkeypatch.setattr(Tracker, "start_parent_run", full)
    _one_error(capsys, main(_tune("sqlite:///m.db")))
    study = optuna.load_study(study_name="fix_grad-HS-H", storage=open_storage("sqlite:///o.db"))
    assert [t.state for t in study.trials] == [State.COMPLETE]
