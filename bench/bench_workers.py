"""Benchmark: study throughput with 1, 2 and 4 local worker processes on one PostgreSQL study.

Each row is a fresh Local BO study (three bundled scans, one held out,
``compute=fixed``) that runs ``--trials`` trials through
:func:`tuner.optimize.run.run_study` with ``n_workers=k``. Every trial runs the
paper-default parameters (enqueued), so all rows do the same work and only
the parallelism differs. Torch runs on one thread in every process (workers
already do), so k workers use at most k cores; on a machine with c cores the
ratio to one worker is bounded by min(k, c).

Two rates are printed: over the invocation's wall time (includes spawning and
importing the workers) and over the trials' own span (first start to last
completion in the storage). No MLflow logging. Prints figures; never passes or
fails on time.

Run: ``.venv/bin/python bench/bench_workers.py [--trials 8] [--workers 1,2,4]
[--storage postgresql://postgres@127.0.0.1:5432/test]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path

import optuna
import torch

from search_spaces import paper_default_params
from tuner.optimize.config import StudyConfig, build_study_config, load_scenarios
from tuner.optimize.run import run_study
from tuner.optimize.storage import open_storage
from tuner.optimize.study import create_or_load
from tuner.sim.scans import bundled_scans_dir

DEFAULT_STORAGE = "postgresql://postgres@127.0.0.1:5432/test"
SCANS = ("scan_01", "scan_04", "scan_07")


@dataclass(frozen=True)
class Row:
    """One worker count's figures."""

    workers: int
    trials: int
    wall_s: float
    span_s: float

    @property
    def per_min_wall(self) -> float:
        return 60.0 * self.trials / self.wall_s

    @property
    def per_min_span(self) -> float:
        return 60.0 * self.trials / self.span_s


def _scans(folder: Path) -> Path:
    for name in SCANS:
        shutil.copy(bundled_scans_dir() / f"{name}.csv", folder / f"{name}.csv")
    return folder


def _prepare(config: StudyConfig, n_trials: int) -> None:
    """Create the study and enqueue ``n_trials`` paper-default trials in all."""
    split = config.fresh_split(load_scenarios(config))
    study = create_or_load(config, split, None)  # enqueues trial 0
    params = paper_default_params(config.algorithm)
    for _ in range(n_trials - 1):
        study.enqueue_trial(params, user_attrs={"paper_default": False}, skip_if_exists=False)


def measure(storage: str, scans: Path, algorithm: str, n_trials: int, workers: int) -> Row:
    """Run one fresh study with ``workers`` processes; delete it afterwards."""
    name = f"bench-workers-{workers}-{uuid.uuid4().hex[:8]}"
    config = build_study_config(algorithm, "HS-NH", storage, study_name=name, scans_dir=scans,
                                holdout=1, compute="fixed", pruner="none")
    _prepare(config, n_trials)
    try:
        outcome = run_study(config, n_trials, n_workers=workers, tracking=False)
        done = outcome.study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
        span = max(t.datetime_complete for t in done) - min(t.datetime_start for t in done)
        return Row(workers, len(done), outcome.wall_s, span.total_seconds())
    finally:
        optuna.delete_study(study_name=name, storage=open_storage(storage))


def table(rows: list[Row], algorithm: str) -> str:
    """A Markdown table with each rate's ratio to the first row."""
    base = rows[0]
    lines = [
        f"{algorithm}, {rows[0].trials} trials per row, cores available: "
        f"{len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count()}",
        "| workers | trials | wall (s) | trials/min (wall) | x1 | trial span (s) "
        "| trials/min (span) | x1 |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for row in rows:
        lines.append(
            f"| {row.workers} | {row.trials} | {row.wall_s:.1f} | {row.per_min_wall:.2f} | "
            f"{row.per_min_wall / base.per_min_wall:.2f} | {row.span_s:.1f} | "
            f"{row.per_min_span:.2f} | {row.per_min_span / base.per_min_span:.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--storage", default=DEFAULT_STORAGE)
    parser.add_argument("--algorithm", default="local_bo")
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--workers", default="1,2,4", help="comma-separated worker counts")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as in the worker processes
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    counts = [int(k) for k in args.workers.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        scans = _scans(Path(tmp))
        rows = []
        for workers in counts:
            rows.append(measure(args.storage, scans, args.algorithm, args.trials, workers))
            print(f"  {workers} worker(s): {rows[-1].wall_s:.1f} s", flush=True)
    print(table(rows, args.algorithm))


if __name__ == "__main__":
    main()
