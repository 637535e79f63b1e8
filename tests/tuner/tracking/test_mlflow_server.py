"""The team set-up of the README against a real ``mlflow server``: workers log over HTTP.

A tracking server is started on a free local port with its own SQLite backend
and artifact folder; a study with two worker processes, ``compare`` and
``export`` then talk to it by URL only, as on a team's machines.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from mlflow import MlflowClient

STARTUP_S = 180.0  # upper bound on the server's start; never asserted on


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _healthy(url: str) -> bool:
    try:
        with urllib.request.urlopen(f"{url}/health", timeout=2) as response:
            return response.status == 200
    except OSError:
        return False


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The URL of a running MLflow tracking server, stopped at the end."""
    folder = tmp_path_factory.mktemp("mlflow-server")
    url = f"http://127.0.0.1:{_free_port()}"
    mlflow_cli = Path(sys.executable).with_name("mlflow")
    proc = subprocess.Popen(
        [str(mlflow_cli), "server", "--backend-store-uri", f"sqlite:///{folder}/backend.db",
         "--artifacts-destination", str(folder / "artifacts"), "--host", "127.0.0.1",
         "--port", url.rsplit(":", 1)[1], "--workers", "1"],
        cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + STARTUP_S
        while not _healthy(url):
            if proc.poll() is not None:
                pytest.fail(f"mlflow server exited {proc.returncode}: {proc.stderr.read()[-2000:]}")
            if time.monotonic() > deadline:
                pytest.fail("mlflow server did not become healthy")
            time.sleep(0.5)
        yield url
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _aligntune(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tuner.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_workers_compare_and_export_log_to_a_tracking_server(
    server: str, scans: Path, tmp_path: Path
) -> None:
    storage = f"sqlite:///{tmp_path}/optuna.db"
    tune = _aligntune("tune", "--algorithm", "fix_grad", "--regime", "HS-NH", "--trials", "4",
                      "--n-workers", "2", "--scans", str(scans), "--holdout", "1",
                      "--compute", "fixed", "--storage", storage, "--tracking-uri", server,
                      "--quiet", cwd=tmp_path)
    assert tune.returncode == 0, tune.stderr
    client = MlflowClient(server)
    experiment = client.get_experiment_by_name("fix_grad-HS-NH")
    runs = client.search_runs([experiment.experiment_id])
    kinds = [r.data.tags["aligntune.kind"] for r in runs]
    assert sorted(kinds) == ["study"] + ["trial"] * 4
    (parent,) = [r for r in runs if r.data.tags["aligntune.kind"] == "study"]
    assert parent.info.status == "FINISHED"
    assert {r.data.tags["aligntune.trial_number"] for r in runs if r is not parent} == {
        "0", "1", "2", "3"}
    assert all(r.data.tags["mlflow.parentRunId"] == parent.info.run_id
               for r in runs if r is not parent)
    parent_artifacts = {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert {"best_trial_results.csv", "data_profile_best_vs_paper.png"} <= parent_artifacts
    assert not list(tmp_path.rglob("mlflow.db"))  # nothing tracked locally

    compare = _aligntune("compare", "--tracking-uri", server, "--format", "csv", cwd=tmp_path)
    assert compare.returncode == 0, compare.stderr
    assert "fix_grad,HS-NH,fix_grad-HS-NH" in compare.stdout

    out = tmp_path / "tuned.yaml"
    # Two workers make the 4-trial study's best trial vary (the gate of one trial does not:
    # tests/tuner/optimize/test_gate.py), and with it the gate's verdict on one held-out scan:
    # this test is about what export logs, so it allows a regression.
    export = _aligntune("export", "--study-name", "fix_grad-HS-NH", "--storage", storage,
                        "--out", str(out), "--tracking-uri", server, "--allow-regression",
                        cwd=tmp_path)
    assert export.returncode == 0, export.stderr
    run_id = yaml.safe_load(out.read_text())["provenance"]["mlflow_run_id"]
    exported = client.get_run(run_id)
    assert exported.data.tags["aligntune.exported"] == "true"
    assert exported.data.tags["aligntune.gate"] in ("better", "no_evidence", "worse")
    # the exported config and the export gate's table (tuned vs paper default on the hold-out)
    assert [a.path for a in client.list_artifacts(run_id, "export")] == [
        "export/gate.md", "export/tuned.yaml"]
    copy = client.download_artifacts(run_id, "export/tuned.yaml", str(tmp_path))
    assert Path(copy).read_text() == out.read_text()
