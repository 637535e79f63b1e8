"""Wall time of the benchmark on the local process pool vs a Dask cluster, in the same run.

Starts ``dask scheduler`` and two ``dask worker --nthreads 1`` processes on
127.0.0.1 (as a team would on its machines, only local), then times, one after
the other on the same machine:

1. the local pool with ``--jobs`` workers (spawn and imports included, as
   ``aligntune benchmark`` pays them on every run);
2. Dask, cold: the first run on the freshly started workers (the connection,
   the code check, shipping the scenarios and the workers' first imports included);
3. Dask, warm: a second run on the same workers (what a long-lived cluster costs);

and their ratios (target: Dask within 1.3x of the local pool). Then it splits the
overhead: the local pool's start-up (two trivial runs), Dask's connection, and
Dask's per-task round trip (no-op tasks). The rows of every run are checked to be
equal (the compute-time columns aside: they are measured, so they differ).

Run: ``.venv/bin/python bench/bench_dask.py [--scenarios 24] [--jobs 2]``
(``--scenarios 72`` is the whole default benchmark).
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pandas as pd
import torch

from algorithms import REGISTRY
from tuner.eval.evaluate import EvaluationSettings, evaluate
from tuner.eval.executors import DaskExecutor
from tuner.sim.scenarios import build_suite

ROOT = Path(__file__).resolve().parents[1]
DASK = str(Path(sys.executable).with_name("dask"))
#: Columns that hold measured compute time (differ from run to run).
TIMED = ["compute_s", "time_s", "time_au"]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@contextmanager
def local_cluster(n_workers: int) -> Iterator[str]:
    """`dask scheduler` + `n_workers` one-thread `dask worker` processes; yields the address."""
    address = f"tcp://127.0.0.1:{_free_port()}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    argvs = [[DASK, "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
              "--no-dashboard"]]
    argvs += [[DASK, "worker", address, "--nthreads", "1", "--nworkers", "1", "--host",
               "127.0.0.1", "--no-dashboard", "--memory-limit", "0"]] * n_workers
    procs = []
    try:
        for argv in argvs:
            procs.append(subprocess.Popen(argv, env=env, start_new_session=True, **quiet))
        with DaskExecutor(address, connect_timeout_s=120.0) as probe:
            probe.client.wait_for_workers(n_workers, timeout=120.0)
        yield address
    finally:
        for proc in reversed(procs):
            os.killpg(proc.pid, signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                pass
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()


def _untimed(results: pd.DataFrame) -> pd.DataFrame:
    return results.drop(columns=TIMED)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=24, help="first N of the 72 (default 24)")
    parser.add_argument("--jobs", type=int, default=2, help="local workers = Dask workers")
    args = parser.parse_args()
    torch.set_num_threads(1)
    suite = build_suite()
    scenarios = suite[: args.scenarios]
    configs = {name: {} for name in REGISTRY.of_kind("single")}
    settings = EvaluationSettings()
    print(f"benchmark: {len(configs)} aligners x {len(scenarios)} of {len(suite)} scenarios x "
          f"1 seed, {len(settings.regimes)} regimes; {args.jobs} workers each; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machine)")

    started = time.perf_counter()
    local = evaluate(configs, scenarios, settings, jobs=args.jobs).results
    local_s = time.perf_counter() - started
    started = time.perf_counter()
    evaluate({"fix_grad": {}}, scenarios[:2], settings, jobs=args.jobs)
    pool_start_s = time.perf_counter() - started

    with local_cluster(args.jobs) as address:
        started = time.perf_counter()
        with DaskExecutor(address).connect() as dask:
            connect_s = time.perf_counter() - started
            cold = evaluate(configs, scenarios, settings, executor=dask).results
        cold_s = time.perf_counter() - started
        started = time.perf_counter()
        with DaskExecutor(address) as dask:
            warm = evaluate(configs, scenarios, settings, executor=dask).results
            warm_s = time.perf_counter() - started
            n_noop = len(local) // len(settings.regimes)
            started = time.perf_counter()
            # no-op tasks (max(0, i)): the scheduler round trip alone
            list(dask.map_unordered(max, list(range(n_noop)), shared=0))
            noop_s = time.perf_counter() - started

    same = all(_untimed(local).equals(_untimed(other)) for other in (cold, warm))
    print(f"local pool, {args.jobs} jobs:           {local_s:7.2f} s wall")
    print(f"dask, {args.jobs} workers, cold (1st run): {cold_s:7.2f} s wall  "
          f"ratio {cold_s / local_s:.2f}x  (target <= 1.3x)")
    print(f"dask, {args.jobs} workers, warm (2nd run): {warm_s:7.2f} s wall  "
          f"ratio {warm_s / local_s:.2f}x")
    print(f"overheads: local pool start-up (spawn + imports, 2 runs) {pool_start_s:.2f} s; "
          f"dask connect + code check {connect_s:.2f} s; dask round trip "
          f"{1e3 * noop_s / n_noop:.1f} ms/task ({n_noop} no-op tasks, {noop_s:.2f} s)")
    print(f"rows equal to the local pool's (compute-time columns aside): {same}")


if __name__ == "__main__":
    main()
