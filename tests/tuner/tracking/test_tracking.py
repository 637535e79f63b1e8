"""MLflow tracking: URIs, parent/nested runs, artifacts, comparison and the compare CLI."""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from tuner.cli.compare import add_parser, cmd_compare, markdown_table
from tuner.errors import TrackingError
from tuner.tracking import provenance as tracking
from tuner.tracking import tags as T
from tuner.tracking import tracker as tracker_module
from tuner.tracking.benchmark_run import BenchmarkRun, log_benchmark_run
from tuner.tracking.compare import COMPARE_COLUMNS, compare_runs
from tuner.tracking.tracker import Tracker
from tuner.tracking.uris import mask_uri, resolve_tracking_uri

_REAL_GIT = tracking._git


@pytest.fixture(scope="module", autouse=True)
def _no_git() -> object:
    """The tests never shell out to git (provenance reads the commit with it)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(tracking, "_git", lambda *args: None)
        yield


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> str:
    """One migrated SQLite store for the whole module (first use costs seconds)."""
    folder = tmp_path_factory.mktemp("mlflow")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    _ = Tracker(uri, "warmup").experiment_id
    return uri


def _study(
    uri: str, name: str, algorithm: str, objectives: list[float], default_index: int,
    score_metric: str = "train_score",
) -> tuple[Tracker, str, list[str]]:
    """A fake study: a parent run and one COMPLETE trial per objective.

    ``score_metric="objective"`` writes the score the way aligntune did before it
    was named ``train_score`` (an old store).
    """
    tracker = Tracker(uri, name)
    tags = {T.ALGORITHM: algorithm, T.REGIME: "HS-H"}
    parent = tracker.start_parent_run(name, {**tags, T.STUDY: name}, {"n_trials": 3})
    run_ids = []
    for number, objective in enumerate(objectives):
        extra = {T.PAPER_DEFAULT: "true"} if number == default_index else {}
        metrics = {
            score_metric: objective,
            "success_rate": objective / 2,
            "median_time_s": 10 * objective,
            "mean_steps": 100 + number,
            "heldout_score": objective - 0.1,
        }
        run_ids.append(
            tracker.log_trial_run(parent, number, {"x": number}, metrics, extra, "COMPLETE")
        )
    tracker.finish_parent_run(parent, {"best_objective": max(objectives)}, {})
    return tracker, parent, run_ids


# ----------------------------------------------------------------------------- URIs


@pytest.mark.parametrize(
    ("uri", "masked"),
    [
        ("postgresql://user:secret@host/db", "postgresql://user:***@host/db"),
        ("mysql+pymysql://u:p%40ss@h:3306/db", "mysql+pymysql://u:***@h:3306/db"),
        ("http://host:5000/?password=hunter2&x=1", "http://host:5000/?password=***&x=1"),
        ("https://h/api?token=abc", "https://h/api?token=***"),
        ("postgresql://user@host/db", "postgresql://user@host/db"),
        ("sqlite:////tmp/runs/mlflow.db", "sqlite:////tmp/runs/mlflow.db"),
        ("http://127.0.0.1:5000", "http://127.0.0.1:5000"),
        ("runs/mlruns", "runs/mlruns"),
    ],
)
def test_mask_uri(uri: str, masked: str) -> None:
    assert mask_uri(uri) == masked


def test_default_tracking_uri_is_absolute_sqlite(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    uri = resolve_tracking_uri(None)
    assert uri == f"sqlite:///{tmp_path.resolve() / 'runs' / 'mlflow.db'}"
    assert not (tmp_path / "runs").exists()  # made on first use, not by resolving


def test_artifact_location_beside_sqlite_db(tmp_path: Path) -> None:
    location = tracker_module._artifact_location(f"sqlite:///{tmp_path / 'mlflow.db'}", "my study")
    assert location == (tmp_path / "mlartifacts" / "my_study").as_uri()
    assert tracker_module._artifact_location("http://h:5000", "x") is None


def test_unreachable_server_fails_fast_with_masked_uri() -> None:
    with pytest.raises(TrackingError) as info:
        _ = Tracker("http://alice:secret@127.0.0.1:9", "x").experiment_id
    message = str(info.value)
    assert "http://alice:***@127.0.0.1:9" in message and "secret" not in message
    assert "\n" not in message and "expected" in message


@pytest.mark.parametrize(
    ("uri", "fragment"),
    [("foo://bar", "unsupported tracking URI"), ("sqlite://x.db", "malformed SQLite")],
)
def test_malformed_uri_raises_one_line(uri: str, fragment: str) -> None:
    with pytest.raises(TrackingError, match=fragment) as info:
        _ = Tracker(uri, "x").experiment_id
    assert "\n" not in str(info.value)


def test_sqlite_in_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(TrackingError, match="missing folder"):
        _ = Tracker(f"sqlite:///{tmp_path / 'no' / 'mlflow.db'}", "x").experiment_id


def test_provenance_reads_version_and_commit(monkeypatch: pytest.MonkeyPatch) -> None:
    answers = {"rev-parse": "abc123", "status": " M tuner/x.py"}
    monkeypatch.setattr(tracking, "_git", lambda *args: answers[args[0]])
    info = tracking.provenance()
    assert info["aligntune.git_commit"] == "abc123" and info["aligntune.git_dirty"] == "true"
    assert info["aligntune.version"]
    monkeypatch.setattr(tracking, "_git", lambda *args: None)
    info = tracking.provenance()
    assert info["aligntune.git_commit"] == "unknown" and info["aligntune.git_dirty"] == "unknown"


def test_git_output_or_none(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_git(*args: object, **kwargs: object) -> None:
        raise FileNotFoundError("git")

    monkeypatch.setattr(subprocess, "run", no_git)
    assert _REAL_GIT("rev-parse", "HEAD") is None
    done = subprocess.CompletedProcess(["git"], 0, stdout="abc123\n", stderr="")
    monkeypatch.setattr(subprocess, "run", lambda *args, **kwargs: done)
    assert _REAL_GIT("rev-parse", "HEAD") == "abc123"


# ----------------------------------------------------------------------------- runs


def test_tracker_is_picklable_without_client(store: str) -> None:
    tracker = Tracker(store, "pickled")
    _ = tracker.experiment_id
    clone = pickle.loads(pickle.dumps(tracker))
    assert clone._client_obj is None
    assert clone.experiment_id == tracker.experiment_id


def test_parent_and_nested_trial_runs(store: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tracker_module, "provenance", lambda: {"aligntune.git_commit": "abc"})
    tracker = Tracker(store, "nested")
    parent = tracker.start_parent_run("study-n", {"aligntune.study": "study-n"}, {"trials": 3})
    results = pd.DataFrame({"scenario_id": ["a", "b"], "success": [True, False]})
    states = ["COMPLETE", "PRUNED", "FAIL"]
    start_ms, end_ms = 1_700_000_000_000, 1_700_000_000_230  # a 230 ms trial, long ago
    ids = [
        tracker.log_trial_run(
            parent, n, {"lr": 0.1 * n, "mode": "x"}, {"train_score": n, "skip": None,
                                                       "nan": math.nan}, {"k": n}, state,
            results if n == 0 else None, start_ms=start_ms + n, end_ms=end_ms + n,
            step_metrics={"intermediate_train_score": {9: 0.5, 18: 0.25 * n}},
        )
        for n, state in enumerate(states)
    ]  # fmt: skip
    tracker.finish_parent_run(parent, {"best": 0.0}, {"done": "yes"}, [])
    client = tracker.client
    for n, (run_id, state) in enumerate(zip(ids, states)):
        run = client.get_run(run_id)
        assert run.info.run_name == f"trial-{n}"
        assert run.data.tags["mlflow.parentRunId"] == parent
        assert run.data.tags["aligntune.state"] == state and run.data.tags["k"] == str(n)
        assert run.data.params == {"lr": str(0.1 * n), "mode": "x"}
        assert run.data.metrics == {"train_score": n, "intermediate_train_score": 0.25 * n}
        history = client.get_metric_history(run_id, "intermediate_train_score")
        assert [(m.step, m.value) for m in history] == [(9, 0.5), (18, 0.25 * n)]
        assert (run.info.start_time, run.info.end_time) == (start_ms + n, end_ms + n)
        assert run.info.status == {"COMPLETE": "FINISHED", "PRUNED": "KILLED",
                                   "FAIL": "FAILED"}[state]
    parent_run = client.get_run(parent)
    assert parent_run.info.status == "FINISHED"
    assert parent_run.data.tags["aligntune.git_commit"] == "abc"
    assert parent_run.data.tags["done"] == "yes"
    assert [a.path for a in client.list_artifacts(ids[0])] == ["results.csv"]
    pd.testing.assert_frame_equal(tracker.trial_results(ids[0]), results)
    with pytest.raises(TrackingError, match="results.csv"):
        tracker.trial_results(ids[1])


@pytest.mark.skipif(tracking.process_identity() is None, reason="needs Linux /proc")
def test_abandoned_parent_runs_on_this_host_are_closed_killed(store: str) -> None:
    tracker = Tracker(store, "abandoned")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    dead_pid = int(dead.stdout)  # that process has exited
    boot, namespace, pid, start = tracking.process_identity().split(":")
    assert pid == str(os.getpid())

    def parent(name: str, **tags: str) -> str:
        return tracker.start_parent_run(name, {getattr(T, k): v for k, v in tags.items()}, {})

    def legacy(name: str, identity: str) -> str:  # written before the separate fields
        return tracker._create_run(name, {T.KIND: "study", T.HOST: tracking.socket.gethostname(),
                                          T.PROCESS: identity}, {}, {})

    live = parent("live")  # this process
    here = tracker.client.get_run(live).data.tags
    assert (here[T.BOOT_ID], here[T.PID_NAMESPACE], here[T.PID], here[T.PROCESS_START_TICKS]) == (
        boot, namespace, pid, start)
    gone = parent("gone", PID=str(dead_pid))
    recycled = parent("recycled", PROCESS_START_TICKS=str(int(start) + 1))
    container = parent("container", PID=str(dead_pid), PID_NAMESPACE="pid[1]")
    rebooted = parent("rebooted", PID=str(dead_pid), BOOT_ID="another-boot")
    remote = parent("remote", PID=str(dead_pid), HOST="another-host")
    garbled = parent("garbled", PID="not-a-pid")
    done = parent("done", PID=str(dead_pid))
    tracker.finish_parent_run(done, {}, {}, [])
    old_gone = legacy("old-gone", f"{boot}:{namespace}:{dead_pid}:{start}")
    old_live = legacy("old-live", f"{boot}:{namespace}:{pid}:{start}")

    assert sorted(tracker.close_abandoned_parent_runs()) == sorted([gone, recycled, old_gone])
    status = {run_id: tracker.client.get_run(run_id).info.status
              for run_id in (live, gone, recycled, container, rebooted, remote, garbled, done,
                             old_gone, old_live)}
    assert status == {live: "RUNNING", gone: "KILLED", recycled: "KILLED", container: "RUNNING",
                      rebooted: "RUNNING", remote: "RUNNING", garbled: "RUNNING", done: "FINISHED",
                      old_gone: "KILLED", old_live: "RUNNING"}
    assert f"pid {dead_pid}" in tracker.client.get_run(gone).data.tags[T.FAILURE]
    assert tracker.close_abandoned_parent_runs() == []


def test_bad_state_and_metric_name_the_value(store: str) -> None:
    tracker = Tracker(store, "bad-values")
    parent = tracker.start_parent_run("p", {}, {})
    with pytest.raises(TrackingError, match="'RUNNING'.*COMPLETE"):
        tracker.log_trial_run(parent, 0, {}, {}, {}, "RUNNING")
    with pytest.raises(TrackingError, match="'train_score' = 'high'"):
        tracker.log_trial_run(parent, 0, {}, {"train_score": "high"}, {}, "COMPLETE")
    with pytest.raises(TrackingError, match="'DONE'"):
        tracker.finish_parent_run(parent, {}, {}, [], status="DONE")


def test_finish_parent_run_logs_artifacts(store: str, tmp_path: Path) -> None:
    (tmp_path / "a.txt").write_text("a")
    (tmp_path / "b.txt").write_text("b")
    tracker = Tracker(store, "artifacts")
    parent = tracker.start_parent_run("p", {}, {})
    tracker.finish_parent_run(parent, {}, {}, {"plots": tmp_path / "a.txt", "": tmp_path / "b.txt"})
    client = tracker.client
    assert {a.path for a in client.list_artifacts(parent)} == {"plots", "b.txt"}
    assert [a.path for a in client.list_artifacts(parent, "plots")] == ["plots/a.txt"]


def _bench_frames() -> tuple[pd.DataFrame, pd.DataFrame]:
    """A two-aligner summary and its results: every run costs time_s + 60 s if it failed."""
    summary = pd.DataFrame({
        "algorithm": ["fix_grad", "cross"], "regime": ["HS-H", "HS-H"], "n_runs": [2, 2],
        "n_errors": [0, 0], "success_pct": [50.0, 100.0], "success_low_pct": [0.0, 100.0],
        "success_high_pct": [100.0, 100.0], "mean_time_au": [2.0, 3.0], "score": [0.5, math.nan],
    })
    results = pd.DataFrame({
        "algorithm": ["fix_grad", "fix_grad", "cross", "cross"], "regime": ["HS-H"] * 4,
        "time_s": [1.0, 3.0, 2.0, 2.0], "success": [True, False, True, True], "error": [""] * 4,
    })
    return summary, results


def test_log_benchmark_run(store: str, tmp_path: Path) -> None:
    out = tmp_path / "bench"
    out.mkdir()
    (out / "results.csv").write_text("a\n1\n")
    (out / "summary.md").write_text("# s\n")
    summary, results = _bench_frames()
    run_id = log_benchmark_run(store, out, summary, results, {"note": "t"},
                               {"seeds_per_scenario": 2})
    client = Tracker(store, "benchmark").client
    run = client.get_run(run_id)
    assert run.data.metrics == {}  # the aligners' runs hold them
    # One nested run per aligner, named after it: four headline statistics per regime,
    # none of the constant counts, no NaN score; fix_grad: (1 + 3 + 60) / 2 = 32 s per die.
    children = client.search_runs(
        [run.info.experiment_id], f"tags.`mlflow.parentRunId` = '{run_id}'")
    assert {c.info.run_name: c.data.metrics for c in children} == {
        "fix_grad": {"success_pct/HS-H": 50.0, "mean_time_au/HS-H": 2.0,
                     "expected_s_per_die/HS-H": 32.0, "score/HS-H": 0.5},
        "cross": {"success_pct/HS-H": 100.0, "mean_time_au/HS-H": 3.0,
                  "expected_s_per_die/HS-H": 2.0},
    }
    assert {c.data.tags["aligntune.kind"] for c in children} == {"benchmark_aligner"}
    assert {c.info.status for c in children} == {"FINISHED"}
    assert run.data.params == {"seeds_per_scenario": "2"} and run.data.tags["note"] == "t"
    assert run.info.status == "FINISHED"
    assert {a.path for a in client.list_artifacts(run_id)} == {"results.csv", "summary.md",
                                                              "tables"}
    tables = {a.path for a in client.list_artifacts(run_id, "tables")}
    assert tables == {"tables/headline.json", "tables/summary.json", "tables/expected_cost.json"}
    headline = mlflow_table(store, run_id, "tables/headline.json")
    assert list(headline.columns) == [
        "algorithm", "regime", "success_pct", "success_ci95_low_pct", "success_ci95_high_pct",
        "mean_time_au", "score", "expected_s_per_die", "expected_s_ci95_low",
        "expected_s_ci95_high"]
    assert headline["mean_time_au"].tolist() == ["2.000", "3.000"]  # one count of decimals


def _natural_key(text: str) -> list[tuple[int, object]]:
    """How MLflow's table view orders cells: as text, digit runs compared as integers."""
    import re

    return [(0, int(part)) if part.isdigit() else (1, part)
            for part in re.split(r"([0-9]+)", str(text).lower()) if part]


def test_sortable_table_columns_sort_as_numbers_in_natural_text_order() -> None:
    from tuner.tracking.benchmark_run import sortable_table

    values = [0.8781, 1.281, 1.0565, 14.31, 2.4289, 2.431, 100.0, 0.0]
    table = sortable_table(pd.DataFrame({"x": values, "n": range(8), "name": list("abcdefgh")}))
    cells = table["x"].tolist()
    assert sorted(cells, key=_natural_key) == [cells[i] for i in
                                               sorted(range(8), key=values.__getitem__)]
    assert sorted([str(v) for v in values], key=_natural_key)[:3] == ["0.0", "0.8781", "1.281"]
    assert table["n"].tolist() == list(range(8)) and table["name"].tolist() == list("abcdefgh")
    with_nan = sortable_table(pd.DataFrame({"x": [1.5, math.nan]}))["x"]
    assert with_nan[0] == "1.500" and pd.isna(with_nan[1])


def mlflow_table(store: str, run_id: str, name: str) -> pd.DataFrame:
    """A table logged with ``log_table``, read back from the run's artifacts."""
    import json
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        local = Tracker(store, "benchmark").client.download_artifacts(run_id, name, tmp)
        data = json.loads(Path(local).read_text())
    return pd.DataFrame(data["data"], columns=data["columns"])


def test_benchmark_run_spans_the_work_and_fails_with_it(store: str, tmp_path: Path) -> None:
    with BenchmarkRun(store, "spans", {}, {}) as run:
        client = run.tracker.client
        during = client.get_run(run.run_id)
        assert during.info.status == "RUNNING"  # visible while the benchmark works
        before_ms = int(__import__("time").time() * 1000)
        (tmp_path / "bench").mkdir()
        summary, results = _bench_frames()
        run.log_outputs(tmp_path / "bench", summary, results)
    after = client.get_run(run.run_id)
    assert after.info.start_time == during.info.start_time <= before_ms <= after.info.end_time
    assert after.info.status == "FINISHED"
    with pytest.raises(ValueError, match="boom"), BenchmarkRun(store, "fails", {}, {}) as failed:
        raise ValueError("boom")
    gone = client.get_run(failed.run_id)
    assert gone.info.status == "FAILED" and gone.data.tags[T.FAILURE] == "boom"
    assert gone.data.metrics == {}


# ----------------------------------------------------------------------------- compare


@pytest.fixture(scope="module")
def two_studies(store: str) -> dict[str, list[str]]:
    _, _, grad = _study(store, "study-grad", "fix_grad", [0.4, 0.8, 0.6], default_index=0)
    _, _, bo = _study(store, "study-bo", "local_bo", [0.7, 0.5], default_index=1)
    return {"fix_grad": grad, "local_bo": bo}


def test_compare_lists_best_beside_baseline(store: str, two_studies: dict[str, list[str]]) -> None:
    table = compare_runs(store)
    assert list(table.columns) == COMPARE_COLUMNS
    rows = {row["study"]: row for row in table.to_dict("records")}
    grad, bo = rows["study-grad"], rows["study-bo"]
    assert grad["algorithm"] == "fix_grad" and grad["regime"] == "HS-H"
    assert grad["run_id"] == two_studies["fix_grad"][1]
    assert grad["objective"] == 0.8 and grad["baseline_objective"] == 0.4
    assert grad["success_rate"] == 0.4 and grad["baseline_success_rate"] == 0.2
    assert grad["mean_steps"] == 101 and grad["baseline_mean_steps"] == 100
    assert bo["run_id"] == two_studies["local_bo"][0]
    assert bo["objective"] == 0.7 and bo["baseline_objective"] == 0.5
    assert bo["heldout_score"] == pytest.approx(0.6)
    ours = table[table["study"].isin(["study-grad", "study-bo"])]
    assert ours["algorithm"].tolist() == ["local_bo", "fix_grad"]  # paper order


def test_compare_reads_the_old_objective_metric(store: str) -> None:
    _, _, old = _study(store, "study-old", "cross", [0.3, 0.9], default_index=0,
                       score_metric="objective")
    row = compare_runs(store).set_index("study").loc["study-old"]
    assert row["run_id"] == old[1]
    assert row["objective"] == 0.9 and row["baseline_objective"] == 0.3


def test_compare_empty_store(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'never.db'}"
    assert compare_runs(uri).empty
    assert not (tmp_path / "never.db").exists()


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="aligntune")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


@pytest.mark.parametrize("fmt", ["table", "csv", "markdown"])
def test_cmd_compare_formats(
    store: str, two_studies: dict[str, list[str]], fmt: str, capsys: pytest.CaptureFixture[str]
) -> None:
    args = _parse(["compare", "--tracking-uri", store, "--format", fmt])
    assert args.func is cmd_compare
    assert cmd_compare(args) == 0
    out = capsys.readouterr().out
    assert "study-grad" in out and two_studies["fix_grad"][1] in out
    if fmt == "markdown":
        assert out.splitlines()[1].startswith("| --- |")
    assert ("believe the heldout_ columns" in out) == (fmt != "csv")


def test_compare_shows_the_held_out_figures_beside_the_training_ones(tmp_path: Path) -> None:
    """Winner's curse: the best run's held-out expected s/die next to its training one."""
    uri = f"sqlite:///{tmp_path / 'curse.db'}"
    tracker = Tracker(uri, "curse")
    tags = {T.ALGORITHM: "fix_grad", T.REGIME: "HS-H", T.OBJECTIVE_METRIC: "expected_s_per_die",
            T.DIRECTION: "minimize"}
    parent = tracker.start_parent_run("curse", {**tags, T.STUDY: "curse"}, {})
    for number, (train_s, heldout_s) in enumerate([(4.0, 4.1), (2.0, 3.5), (3.0, 3.0)]):
        extra = {T.PAPER_DEFAULT: "true"} if number == 0 else {}
        metrics = {"expected_s_per_die": train_s, "heldout_expected_s_per_die": heldout_s,
                   "success_ci95_low": 0.95, "heldout_success_rate": 0.9,
                   "heldout_success_ci95_low": 0.8}
        tracker.log_trial_run(parent, number, {"x": number}, metrics, extra, "COMPLETE")
    tracker.finish_parent_run(parent, {}, {})
    row = compare_runs(uri).iloc[0]
    assert row["expected_s_per_die"] == 2.0 and row["heldout_expected_s_per_die"] == 3.5
    assert row["optimism_s_per_die"] == pytest.approx(1.5)
    assert row["baseline_heldout_expected_s_per_die"] == 4.1
    assert row["heldout_success_ci95_low"] == 0.8 and row["success_ci95_low"] == 0.95


def test_cmd_compare_empty_store(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    uri = f"sqlite:///{tmp_path / 'none.db'}"
    assert cmd_compare(_parse(["compare", "--tracking-uri", uri])) == 0
    assert capsys.readouterr().err.strip() == f"aligntune: no tuned runs in {uri}"


def test_markdown_table_escapes_and_blanks_nan() -> None:
    frame = pd.DataFrame({"a": ["x|y"], "b": [math.nan], "c": [0.123456]})
    assert markdown_table(frame).splitlines() == [
        "| a | b | c |", "| --- | --- | --- |", "| x\\|y | - | 0.1235 |"
    ]  # fmt: skip


# ----------------------------------------------------------------------------- processes


def _experiment_id(args: tuple[str, str]) -> str:
    return Tracker(*args).experiment_id


@pytest.mark.slow
def test_processes_create_one_experiment_on_a_fresh_store(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'fresh.db'}"
    with multiprocessing.get_context("spawn").Pool(3) as pool:
        ids = pool.map(_experiment_id, [(uri, "race")] * 3)
    assert len(set(ids)) == 1
