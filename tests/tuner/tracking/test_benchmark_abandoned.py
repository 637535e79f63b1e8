"""A SIGKILLed ``benchmark`` leaves its MLflow run RUNNING; the next benchmark closes it KILLED."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tuner.tracking import tags as T
from tuner.tracking.benchmark_run import BenchmarkRun
from tuner.tracking.provenance import process_identity, process_tags
from tuner.tracking.tracker import BENCHMARK_EXPERIMENT, Tracker


@pytest.mark.skipif(process_identity() is None, reason="needs Linux /proc")
def test_a_benchmark_closes_the_run_of_a_killed_benchmark(tmp_path: Path) -> None:
    store = f"sqlite:///{tmp_path / 'm.db'}"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    tracker = Tracker(store, BENCHMARK_EXPERIMENT)
    killed = tracker._create_run("killed", {T.KIND: "benchmark", **process_tags(),
                                            T.PID: dead.stdout.strip()}, {}, {})
    alive = tracker._create_run("alive", {T.KIND: "benchmark", **process_tags()}, {}, {})
    with BenchmarkRun(store, "next", {}, {}) as run:
        assert run.run_id is not None
    client = tracker.client
    assert client.get_run(killed).info.status == "KILLED"
    assert "ended without closing it" in client.get_run(killed).data.tags[T.FAILURE]
    assert client.get_run(alive).info.status == "RUNNING"  # this process: still running
