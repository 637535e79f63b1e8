"""``tune-all`` as a campaign: resume as a whole, the summary file and table, the estimate."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import optuna
import pytest

from tuner.cli.campaign import Campaign, Progress, StudyEntry, read_summary, summary_table
from tuner.optimize.run import resolve_workers
from tuner.optimize.trial_record import TrialRecord

optuna.logging.set_verbosity(optuna.logging.WARNING)


class FakeStudies:
    """A fast stand-in for ``run_study``: trial values from a table, on a real SQLite storage.

    Trial 0 of a study is its paper default (value 10); trial ``k`` has value ``10 - k``.
    ``interrupt_at`` = (study name, trials): raise KeyboardInterrupt once that study
    holds that many trials, as a Ctrl-C would.
    """

    def __init__(self, storage: str, interrupt_at: tuple[str, int] | None = None) -> None:
        self.storage, self.interrupt_at = storage, interrupt_at
        self.calls: list[tuple[str, int, float | None]] = []

    def __call__(self, config: Any, n_trials: int, timeout_s: float | None,
                 progress: Any) -> optuna.Study:
        self.calls.append((config.name, n_trials, timeout_s))
        study = optuna.create_study(study_name=config.name, storage=self.storage,
                                    load_if_exists=True)

        def objective(trial: optuna.Trial) -> float:
            number = trial.number
            if self.interrupt_at == (config.name, number):
                raise KeyboardInterrupt
            TrialRecord(paper_default=number == 0, metrics={
                "expected_s_per_die": 10.0 - number,
                "heldout_expected_s_per_die": 11.0 - number}).write(trial)
            return 10.0 - number

        done = [0]

        def count(study: optuna.Study, trial: Any) -> None:
            done[0] += 1
            progress(done[0], n_trials)

        study.optimize(objective, n_trials=n_trials, callbacks=[count])
        return study


def _campaign(tmp_path: Path, run: FakeStudies, names: tuple[str, ...] = ("a-HS-H", "b-HS-H"),
              target: int = 3, timeout_s: float | None = None) -> Campaign:
    configs = [SimpleNamespace(name=n, storage=run.storage, heartbeat_s=30) for n in names]
    return Campaign(configs, target, timeout_s, tmp_path / "summary.json", run, gate=False)


def test_a_campaign_runs_every_study_and_writes_its_summary(tmp_path: Path) -> None:
    run = FakeStudies(f"sqlite:///{tmp_path}/o.db")
    entries = _campaign(tmp_path, run).execute()
    assert [c[:2] for c in run.calls] == [("a-HS-H", 3), ("b-HS-H", 3)]
    assert [(e.state, e.stopped, e.trials, e.best_trial) for e in entries] == [
        ("done", "trials", 3, 2), ("done", "trials", 3, 2)]
    first = entries[0]
    assert (first.default_s_per_die, first.best_s_per_die) == (10.0, 8.0)
    assert (first.heldout_default_s_per_die, first.heldout_best_s_per_die) == (11.0, 9.0)
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["trials"] == 3 and data["timeout_s"] is None
    assert data["studies"][0]["gate_difference_s"] is None  # NaN is written as null
    assert (tmp_path / "summary.md").read_text().strip() == summary_table(entries)


def test_a_rerun_skips_finished_studies_and_resumes_the_unfinished_one(tmp_path: Path) -> None:
    storage = f"sqlite:///{tmp_path}/o.db"
    interrupted = FakeStudies(storage, interrupt_at=("b-HS-H", 1))
    with pytest.raises(KeyboardInterrupt):
        _campaign(tmp_path, interrupted).execute()
    saved = read_summary(tmp_path / "summary.json")
    assert saved["a-HS-H"].state == "done" and saved["b-HS-H"].state == "running"
    assert saved["b-HS-H"].wall_s > 0.0

    resumed = FakeStudies(storage)
    entries = _campaign(tmp_path, resumed).execute()
    assert resumed.calls == [("b-HS-H", 2, None)]  # a is skipped; b has 1 of 3 trials
    assert [(e.state, e.trials) for e in entries] == [("done", 3), ("done", 3)]
    again = FakeStudies(storage)
    _campaign(tmp_path, again).execute()
    assert again.calls == []  # everything finished: nothing runs


def test_a_larger_target_tops_finished_studies_up(tmp_path: Path) -> None:
    storage = f"sqlite:///{tmp_path}/o.db"
    _campaign(tmp_path, FakeStudies(storage), names=("a-HS-H",)).execute()
    more = FakeStudies(storage)
    (entry,) = _campaign(tmp_path, more, names=("a-HS-H",), target=5).execute()
    assert more.calls == [("a-HS-H", 2, None)] and entry.trials == 5 and entry.best_trial == 4


def test_the_time_budget_is_shared_by_the_runs_of_a_study(tmp_path: Path) -> None:
    storage = f"sqlite:///{tmp_path}/o.db"
    with pytest.raises(KeyboardInterrupt):
        _campaign(tmp_path, FakeStudies(storage, ("a-HS-H", 1)), names=("a-HS-H",),
                  timeout_s=600.0).execute()
    spent = read_summary(tmp_path / "summary.json")["a-HS-H"].wall_s
    resumed = FakeStudies(storage)
    _campaign(tmp_path, resumed, names=("a-HS-H",), timeout_s=600.0).execute()
    ((_, n_trials, timeout_s),) = resumed.calls
    assert n_trials == 2 and timeout_s == pytest.approx(600.0 - spent)


def test_a_study_that_spent_its_time_is_done() -> None:
    from tuner.cli.campaign import is_done

    spent = StudyEntry("s", state="done", trials=4, wall_s=601.0, stopped="timeout")
    assert is_done(spent, 30, 600.0)
    assert not is_done(spent, 30, 1200.0)  # a larger budget resumes it
    assert not is_done(StudyEntry("s", state="running", trials=4, wall_s=601.0), 30, 600.0)


def test_the_summary_table_shows_best_vs_default_and_the_gate() -> None:
    entries = [
        StudyEntry("fix_grad-HS-H", "done", 30, 421.0, "trials", 2.5, 17, 1.75, 2.6, 1.9,
                   "better", -0.7),
        StudyEntry("local_bo-HS-H", "done", 12, 900.0, "timeout", 60.0, 0, 60.0, 61.0, 61.0,
                   "no_evidence", 0.0),
        StudyEntry("peak_fit-HS-H"),
    ]
    lines = summary_table(entries).splitlines()
    assert lines[0].startswith("| study | state | trials | wall s | paper default s/die |")
    assert lines[2] == ("| fix_grad-HS-H | done (trials) | 30 | 421 | 2.50 | 17 | 1.75 | 2.60 "
                        "| 1.90 | better (-0.70) |")
    assert "| done (timeout) | 12 | 900 |" in lines[3] and "no_evidence (+0.00)" in lines[3]
    assert lines[4] == "| peak_fit-HS-H | pending | 0 | 0 | - | - | - | - | - | - |"


def test_the_estimate_of_the_time_left() -> None:
    entries = [StudyEntry("a", "done", 10, 100.0), StudyEntry("b", "running", 4, 40.0),
               StudyEntry("c")]
    progress = Progress(entries, target=10, timeout_s=None, clock=lambda: 0.0)
    # b: 2 trials in 20 s this run (10 s a trial) -> 4 trials left = 40 s; c: 10 x 10 s
    assert progress.left_s(entries[1], 2, 20.0) == pytest.approx(140.0)
    capped = Progress(entries, target=10, timeout_s=50.0, clock=lambda: 0.0)
    # b may spend 50 - 40 - 20 < 0 more; c at most 50 s
    assert capped.left_s(entries[1], 2, 20.0) == pytest.approx(50.0)
    fresh = [StudyEntry("a"), StudyEntry("b")]
    assert math.isnan(Progress(fresh, 10, None).left_s(fresh[0], 0, 0.0))  # nothing timed yet


def test_progress_lines_are_throttled(caplog: pytest.LogCaptureFixture) -> None:
    now = [0.0]
    entries = [StudyEntry("a", "running")]
    progress = Progress(entries, target=10, timeout_s=None, clock=lambda: now[0])
    with caplog.at_level("INFO", logger="tuner.campaign"):
        for second in (1.0, 2.0, 3.0, 15.0):
            now[0] = second
            progress.trial(entries[0], int(second), second)
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2
    assert lines[0] == "study 1/1 a: trial 1/10, 1 s in this study; campaign: 0 min 09 s left"


@pytest.mark.parametrize(("workers", "trials", "cores", "expected"), [
    ("auto", 30, 2, 2), ("auto", 9, 2, 1), ("auto", 30, 8, 6), ("auto", 1, 4, 1), (3, 1, 2, 3),
])
def test_auto_workers(workers: int | str, trials: int, cores: int, expected: int) -> None:
    assert resolve_workers(workers, trials, cores) == expected


@pytest.mark.slow
def test_tune_all_end_to_end_resumes_from_its_summary(
    scans: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from tuner.cli.main import main

    monkeypatch.chdir(tmp_path)
    argv = ["tune-all", "--algorithms", "fix_grad", "--regimes", "HS-H", "--scans", str(scans),
            "--holdout", "1", "--holdout-families", "0", "--compute", "fixed", "--no-tracking",
            "--storage", f"sqlite:///{tmp_path}/o.db", "--summary", str(tmp_path / "s.json"),
            "--timeout-s", "600"]
    assert main([*argv, "--trials", "2"]) == 0
    first = capsys.readouterr().out
    assert "| fix_grad-HS-H | done (trials) | 2 |" in first
    assert "campaign: 1 studies" in first
    assert main([*argv, "--trials", "3"]) == 0  # tops the study up by one trial
    out = capsys.readouterr().out
    assert "study fix_grad-HS-H: 1 new trials" in out
    saved = read_summary(tmp_path / "s.json")["fix_grad-HS-H"]
    assert (saved.state, saved.trials) == ("done", 3)
    assert saved.gate in ("better", "no_evidence", "worse")
    assert (tmp_path / "s.md").read_text().splitlines()[2].startswith("| fix_grad-HS-H | done")
