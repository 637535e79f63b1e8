"""Executors: the local pool and a real Dask cluster give the same rows; a killed worker loses none.

The cluster tests start ``dask scheduler`` and two ``dask worker`` processes on
127.0.0.1 (free ports, one thread each), each in its own process group, and kill
the groups in a ``finally``: no process outlives the module.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from tuner.errors import ClusterError
from tuner.eval import executors
from tuner.eval.evaluate import EvaluationSettings, evaluate, make_tasks, run_one
from tuner.eval.executors import (
    DaskExecutor,
    LocalExecutor,
    check_scheduler_address,
    unique_by_key,
)
from tuner.eval.runs import init_run_state, run_task, task_key
from tuner.sim.scenarios import Scenario, build_suite

ROOT = Path(__file__).resolve().parents[3]
HERE = Path(__file__).resolve().parent
DASK = str(Path(sys.executable).with_name("dask"))
SETTINGS = EvaluationSettings(compute="excluded")  # compute time differs run to run
CONFIGS: dict[str, dict[str, Any]] = {"local_bo": {}, "cross": {}, "fix_grad": {}}


@pytest.fixture(scope="module")
def suite() -> list[Scenario]:
    return build_suite()[:8]


# --- a wafer-shaped task: sequential inside, parallel across wafers -------------


def toy_wafer(state: dict[str, Any], wafer: tuple[int, tuple[int, ...]]) -> list[dict[str, Any]]:
    """Dies in order, each die's seed taken from the die before it (as a hint would be)."""
    from algorithms.base import make_aligner

    wafer_index, dies = wafer
    aligner = make_aligner("fix_grad")
    seed, rows = wafer_index, []
    for die in dies:
        outcome = run_one(aligner, state["scenarios"][die], seed, state["settings"],
                          state["regimes"])
        row = outcome.rows[0]
        rows.append({"wafer": wafer_index, "die": die, "seed": seed, "steps": row["steps"],
                     "final_x": row["final_x"], "final_y": row["final_y"]})
        seed = int(row["final_x"] * 1000) % 9973  # depends on the previous die
    return rows


def wafer_spec(spec: tuple[int, int]) -> list[dict[str, Any]]:
    """A self-contained wafer ``(wafer, n_dies)``, as ``run_wafer(spec)`` is: Gaussian dies
    whose peak drifts across the wafer; each die's search starts where the last one ended."""
    from algorithms.base import make_aligner
    from tuner.sim.probe_card import SimulatedStage

    wafer, n_dies = spec
    axis = np.arange(121.0)
    x, y = np.meshgrid(axis, axis, indexing="ij")
    aligner, seed, rows = make_aligner("fix_grad"), wafer, []
    for die in range(n_dies):
        peak = (40.0 + 6.0 * die + 3.0 * wafer, 70.0 - 4.0 * die)
        grid = 5e-5 * np.exp(-((x - peak[0]) ** 2 + (y - peak[1]) ** 2) / (2 * 12.0**2))
        scenario = Scenario(f"w{wafer}d{die}", "toy", 0, 0, grid, float(grid.max()), *peak)
        trace = aligner.run(SimulatedStage(scenario, seed=seed), seed=seed)
        rows.append({"wafer": wafer, "die": die, "seed": seed, "steps": trace.steps,
                     "final_x": trace.final_v[0], "final_y": trace.final_v[1]})
        seed = int(trace.final_v[0] * 1000) % 9973  # depends on the previous die
    return rows


def _wafer_rows(executor: executors.Executor, suite: list[Scenario]) -> pd.DataFrame:
    wafers = [(0, (0, 1, 2, 3)), (1, (4, 5, 6, 7))]
    pairs = executor.map_unordered(toy_wafer, wafers, shared=(suite, SETTINGS),
                                   setup=init_run_state, key=lambda w: w[0])
    rows = [row for _, wafer_rows in pairs for row in wafer_rows]
    return pd.DataFrame(rows).sort_values(["wafer", "die"]).reset_index(drop=True)


def _spec_rows(executor: executors.Executor) -> pd.DataFrame:
    pairs = executor.map_tasks(wafer_spec, [(0, 5), (1, 5), (2, 5)], key=lambda spec: spec[0])
    rows = [row for _, wafer_rows in pairs for row in wafer_rows]
    return pd.DataFrame(rows).sort_values(["wafer", "die"]).reset_index(drop=True)


# --- no cluster -----------------------------------------------------------------


def test_self_contained_wafer_tasks_run_in_process() -> None:
    rows = _spec_rows(LocalExecutor(1))
    assert len(rows) == 15 and rows["seed"].nunique() > 3
    assert rows.groupby("wafer")["die"].apply(list).tolist() == [list(range(5))] * 3


def test_results_are_deduped_by_task_key() -> None:
    pairs = iter([("a", 1), ("b", 2), ("a", 1), ("c", 3), ("b", 2)])
    assert list(unique_by_key(pairs, key=lambda t: t)) == [("a", 1), ("b", 2), ("c", 3)]


def test_duplicate_task_keys_are_refused(suite: list[Scenario]) -> None:
    with pytest.raises(ValueError, match="'x' occurs more than once"):
        list(LocalExecutor(1).map_unordered(run_task, ["x", "y", "x"], shared=None,
                                            key=lambda t: t))


def test_in_process_executor_yields_every_task_in_order(suite: list[Scenario]) -> None:
    tasks = make_tasks(CONFIGS, 2, [0])
    pairs = list(LocalExecutor(1).map_unordered(run_task, tasks, shared=(suite, SETTINGS),
                                                setup=init_run_state, key=task_key))
    assert [task for task, _ in pairs] == tasks
    assert all(len(outcome.rows) == len(SETTINGS.regimes) for _, outcome in pairs)


def test_local_pool_starts_the_heavy_tasks_first() -> None:
    tasks = ["light1", "heavy1", "light2", "heavy2"]
    assert executors._ordered(tasks, lambda t: t.startswith("heavy")) == [
        "heavy1", "heavy2", "light1", "light2"]


@pytest.mark.parametrize("address", ["foo", "tcp://host", "http://host:8786", "tcp://h:port"])
def test_a_malformed_scheduler_address_names_the_value(address: str) -> None:
    with pytest.raises(ClusterError, match="is not SCHEME://HOST:PORT"):
        check_scheduler_address(address)


@pytest.mark.slow
def test_unreachable_scheduler_is_one_line_exit_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    from tuner.cli.main import main

    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 1.0)
    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    out = tmp_path / "out"
    code = main(["benchmark", "--scheduler", address, "--algorithms", "cross",
                 "--no-tracking", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert address in err[0] and "cannot reach the Dask scheduler" in err[0]
    assert not out.exists()


# --- a real cluster: `dask scheduler` + two `dask worker` on 127.0.0.1 ----------


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _stop_groups(procs: list[subprocess.Popen[bytes]]) -> None:
    """SIGTERM every process group, then SIGKILL what is left; assert none survives."""
    for proc in reversed(procs):  # workers first, the scheduler last
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + 15.0
    for proc in procs:
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for proc in procs:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # a nanny's worker child, if still there
        except ProcessLookupError:
            pass
        proc.wait(timeout=10)
    groups = {proc.pid for proc in procs}
    deadline = time.monotonic() + 20.0
    while _live_members(groups) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _live_members(groups), "processes outlived the cluster"


def _live_members(groups: set[int]) -> list[int]:
    """Processes (zombies aside) whose process group is one of ``groups``."""
    live = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # exited meanwhile
            continue
        if fields[0] != "Z" and int(fields[2]) in groups:
            live.append(int(stat.parent.name))
    return live


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The address of a scheduler with two one-thread workers (torn down at module end)."""
    logs = tmp_path_factory.mktemp("dask-logs")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(HERE)])}
    procs: list[subprocess.Popen[bytes]] = []

    def start(name: str, argv: list[str]) -> None:
        log = open(logs / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        procs.append(subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT,
                                      start_new_session=True, cwd=ROOT))

    try:
        start("scheduler", [DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                            "--no-dashboard"])
        for i in range(2):
            start(f"worker{i}", [DASK, "worker", address, "--nthreads", "1", "--nworkers", "1",
                                 "--name", f"w{i}", "--host", "127.0.0.1", "--no-dashboard",
                                 "--memory-limit", "0", "--death-timeout", "120"])
        with DaskExecutor(address, connect_timeout_s=120.0) as probe:
            probe.client.wait_for_workers(2, timeout=120.0)
        yield address
    finally:
        _stop_groups(procs)


@pytest.mark.slow
def test_dask_benchmark_equals_the_local_pool_row_for_row(
    cluster: str, suite: list[Scenario]
) -> None:
    local = evaluate(CONFIGS, suite, SETTINGS, jobs=2)
    with DaskExecutor(cluster) as dask:
        assert dask.n_workers() == 2
        remote = evaluate(CONFIGS, suite, SETTINGS, executor=dask)
    assert len(remote.results) == len(make_tasks(CONFIGS, len(suite), [0])) * 4
    pd.testing.assert_frame_equal(local.results, remote.results, check_exact=True)
    assert local.paths == remote.paths


@pytest.mark.slow
def test_dask_wafers_equal_the_local_pool_row_for_row(
    cluster: str, suite: list[Scenario]
) -> None:
    local = _wafer_rows(LocalExecutor(1), suite)  # in-process: the pool equals it (evaluate tests)
    with DaskExecutor(cluster) as dask:
        remote = _wafer_rows(dask, suite)
    assert len(local) == 8 and local["seed"].nunique() > 2  # seeds chain die to die
    pd.testing.assert_frame_equal(local, remote, check_exact=True)
    with DaskExecutor(cluster) as dask:  # self-contained wafers, as run_wafer(spec) is
        pd.testing.assert_frame_equal(_spec_rows(LocalExecutor(1)), _spec_rows(dask),
                                      check_exact=True)


@pytest.mark.slow
def test_dask_cli_benchmark_writes_the_local_results(
    cluster: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from tuner.cli.main import main

    common = ["benchmark", "--algorithms", "cross,fix_grad", "--compute", "excluded",
              "--no-tracking", "--quiet"]
    assert main([*common, "--jobs", "1", "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--scheduler", cluster, "--out", str(tmp_path / "dask")]) == 0
    capsys.readouterr()
    local = pd.read_csv(tmp_path / "local" / "results.csv")
    remote = pd.read_csv(tmp_path / "dask" / "results.csv")
    pd.testing.assert_frame_equal(local, remote, check_exact=True)


def _busy_worker(client: Any, pids: dict[str, int], timeout_s: float = 30.0) -> str:
    """A worker of ``pids`` that holds tasks (polled: under load the scheduler may lag)."""
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        busy = [w for w, keys in client.processing().items() if keys and w in pids]
        if busy:
            return busy[0]
        time.sleep(0.05)
    raise AssertionError(f"no worker of {sorted(pids)} held a task within {timeout_s} s")


@pytest.mark.slow
def test_a_worker_killed_mid_run_loses_and_duplicates_nothing(
    cluster: str, suite: list[Scenario]
) -> None:
    tasks = make_tasks(CONFIGS, len(suite), [0])
    local = {task_key(t): o.rows for t, o in LocalExecutor(1).map_unordered(
        run_task, tasks, shared=(suite, SETTINGS), setup=init_run_state, key=task_key)}
    with DaskExecutor(cluster) as dask:
        client = dask.client
        client.wait_for_workers(2, timeout=60.0)
        pids = client.run(os.getpid)  # worker address -> worker process id
        got: list[tuple[Any, Any]] = []
        victim = None
        pairs = dask.map_unordered(run_task, tasks, shared=(suite, SETTINGS),
                                   setup=init_run_state, key=task_key,
                                   first=lambda t: t.algorithm == "local_bo")
        for task, outcome in pairs:
            got.append((task_key(task), outcome.rows))
            if victim is None and len(got) == 2:
                victim = _busy_worker(client, pids)
                os.kill(pids[victim], signal.SIGKILL)  # mid-run: it holds a running task
        after = client.run(os.getpid)
    assert victim is not None and pids[victim] not in after.values()
    counts = Counter(key for key, _ in got)
    assert set(counts) == set(local) and set(counts.values()) == {1}
    for key, rows in got:
        assert pd.DataFrame(rows).equals(pd.DataFrame(local[key])), key


@pytest.mark.slow
def test_a_two_wafer_campaign_on_dask_equals_the_in_process_campaign(cluster: str) -> None:
    from tuner.wafer.campaign import WaferRun, run_campaign

    specs = [WaferRun("fix_grad", {}, "HS-NH", wafer, 3, "affine", 12, compute="excluded")
             for wafer in range(2)]
    local = pd.DataFrame(run_campaign(specs))
    with DaskExecutor(cluster) as dask:
        remote = pd.DataFrame(run_campaign(specs, executor=dask))
    assert sorted(local["wafer"].unique()) == [0, 1] and len(local) == 24
    pd.testing.assert_frame_equal(local, remote, check_exact=True)
