"""A tuning storage on a full disk: one line, exit 2, every trial already written kept.

The real check mounts a 2 MB tmpfs (root only; skipped where mounting is not
permitted), tunes into it, fills it, tunes again, frees the space and reads the
study back. The journal's own guarantees (a failed append leaves the file as it
was; a torn last record is cut when the journal is opened) are also checked
in-process with a simulated ``ENOSPC``, which needs no mount.
"""

from __future__ import annotations

import errno
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest

from tuner.cli.main import main
from tuner.optimize import journal
from tuner.optimize.storage import open_storage
from tuner.sim.scans import bundled_scans_dir

State = optuna.trial.TrialState


@pytest.fixture(autouse=True)
def _isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
              tmp_path_factory: pytest.TempPathFactory) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("ALIGNTUNE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "surfaces"))
    (tmp_path / "one").mkdir()
    (tmp_path / "one" / "scan_01.csv").write_bytes(
        (bundled_scans_dir() / "scan_01.csv").read_bytes())


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 2 MB tmpfs mounted on a fresh folder (unmounted at the end)."""
    folder = tmp_path / "disk"
    folder.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(folder)],
                             capture_output=True, text=True, check=False)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip() or mounted.returncode}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


def _fill(folder: Path) -> Path:
    """Write a file until the disk is full; returns it (delete it to free the space)."""
    filler = folder / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
    try:
        while True:
            os.write(fd, b"\0" * 4096)
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    finally:
        os.close(fd)
    return filler


def _tune(storage: str, trials: int = 2) -> list[str]:
    return ["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--trials", str(trials),
            "--scans", "one", "--holdout", "0", "--compute", "fixed", "--seeds", "1",
            "--storage", storage, "--no-tracking", "--quiet"]


def _states(storage: str) -> list[State]:
    study = optuna.load_study(study_name="fix_grad-HS-H", storage=open_storage(storage))
    return [t.state for t in study.trials]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["sqlite", "journal"])
def test_a_storage_on_a_full_disk_is_one_line_and_keeps_every_written_trial(
        small_disk: Path, kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    storage = (f"sqlite:///{small_disk / 'o.db'}" if kind == "sqlite"
               else f"journal:{small_disk / 'j.log'}")
    assert main(_tune(storage)) == 0
    assert _states(storage) == [State.COMPLETE] * 2
    capsys.readouterr()
    filler = _fill(small_disk)
    code = main(_tune(storage))
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("aligntune: error: "), err
    assert "space" in err or "disk is full" in err, err
    filler.unlink()  # space freed: what was written is all there, and the study resumes
    assert _states(storage)[:2] == [State.COMPLETE] * 2
    assert main(_tune(storage, 1)) == 0, capsys.readouterr().err
    assert _states(storage).count(State.COMPLETE) == 3


@pytest.mark.slow
def test_a_new_sqlite_storage_on_a_full_disk_leaves_no_empty_database(
        small_disk: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _fill(small_disk)
    code = main(_tune(f"sqlite:///{small_disk / 'o.db'}"))
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "disk is full" in err, err
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]


def test_a_journal_append_cut_short_leaves_the_file_as_it_was(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "j.log"
    backend = journal.WholeRecordJournalBackend(str(path))
    backend.append_logs([{"op_code": 0, "study_name": "s"}])
    before = path.read_bytes()
    real = os.write

    def half_then_full(fd: int, data: bytes) -> int:
        if len(data) > 8:
            real(fd, bytes(data[: len(data) // 2]))  # the disk takes half, then is full
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data)

    monkeypatch.setattr(journal.os, "write", half_then_full)
    with pytest.raises(OSError, match="No space"):
        backend.append_logs([{"op_code": 4, "study_id": 0, "payload": "x" * 100}])
    assert path.read_bytes() == before
    monkeypatch.setattr(journal.os, "write", real)
    backend.append_logs([{"op_code": 9}])
    assert [line for line in path.read_bytes().splitlines()] == [
        b'{"op_code":0,"study_name":"s"}', b'{"op_code":9}']


def test_a_torn_last_record_is_cut_when_the_journal_is_opened(tmp_path: Path) -> None:
    storage = f"journal:{tmp_path / 'j.log'}"
    optuna.create_study(study_name="s", storage=open_storage(storage)).optimize(
        lambda trial: trial.suggest_float("x", 0, 1), n_trials=2)
    whole = (tmp_path / "j.log").read_bytes()
    (tmp_path / "j.log").write_bytes(whole + b'{"op_code":4,"study_id":0,"datet')  # torn
    study = optuna.load_study(study_name="s", storage=open_storage(storage))
    assert (tmp_path / "j.log").read_bytes() == whole
    study.optimize(lambda trial: trial.suggest_float("x", 0, 1), n_trials=1)
    again = optuna.load_study(study_name="s", storage=open_storage(storage))
    assert [t.state for t in again.trials] == [State.COMPLETE] * 3


def test_a_full_surface_cache_is_one_line_and_leaves_no_partial_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import algorithms.files as files

    cache = tmp_path / "cache"
    monkeypatch.setenv("ALIGNTUNE_CACHE_DIR", str(cache))

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(files.os, "fsync", full)
    code = main(["scenarios", "--scans", "one"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "No space left" in err, err
    assert not [p for p in cache.rglob("*") if p.is_file()]


def test_a_file_that_is_not_a_journal_is_never_cut(tmp_path: Path) -> None:
    binary = bytes(range(128, 256)) * 4 + b"\nno newline at the end"
    (tmp_path / "x.bin").write_bytes(binary)
    journal.WholeRecordJournalBackend(str(tmp_path / "x.bin"))
    assert (tmp_path / "x.bin").read_bytes() == binary
    (tmp_path / "torn.log").write_bytes(b'{"op_code":0,"stu')  # a first record cut short
    journal.WholeRecordJournalBackend(str(tmp_path / "torn.log"), repair=False)
    assert (tmp_path / "torn.log").read_bytes() == b'{"op_code":0,"stu'  # export only reads
    journal.WholeRecordJournalBackend(str(tmp_path / "torn.log"))
    assert (tmp_path / "torn.log").read_bytes() == b""
