"""Run aligners on scenarios and score them against the ground truth.

One run is one aligner x scenario x seed; its trace is timed under every
requested regime (Eq. 2-3 is a pure function of the trace), so a run yields
one results row per regime. The run and its judgement are the kernel's
(:mod:`tuner.eval.runs`); this module makes the tasks, sends them through an
executor (:mod:`tuner.eval.executors`: a local process pool with one torch
thread per worker, ``jobs=1`` in-process for tests and the tuner's inner loop,
or Dask) and gathers the rows into one frame.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from algorithms.base import REGISTRY, make_aligner
from tuner.eval.arrays import result_columns
from tuner.eval.executors import (  # noqa: F401 - default_jobs re-exported for callers
    Executor,
    LocalExecutor,
    default_jobs,
)
from tuner.eval.runs import (  # noqa: F401 - re-exported for callers
    RESULT_COLUMNS,
    SUCCESS_RATIO,
    EvaluationSettings,
    RunOutcome,
    RunTask,
    describe_error,
    init_run_state,
    run_one,
    run_task,
    task_key,
)
from tuner.sim.scenarios import Scenario


@dataclass
class Evaluation:
    """The results of :func:`evaluate`."""

    results: pd.DataFrame
    paths: list[dict[str, Any]] = field(default_factory=list)


def is_noisy(settings: EvaluationSettings | None) -> bool:
    """True when ``settings`` add meter noise (then every aligner runs every seed)."""
    noise = settings.noise if settings is not None else None
    return noise is not None and (noise.relative > 0.0 or noise.absolute_w > 0.0)


def make_tasks(
    configs: Mapping[str, Mapping[str, Any]],
    n_scenarios: int,
    seeds: Iterable[int],
    all_seeds: bool = False,
) -> list[RunTask]:
    """All aligner x scenario x seed tasks.

    Deterministic aligners run the first seed only, unless ``all_seeds`` (under
    meter noise, :func:`is_noisy`: the readings, hence the path, vary per seed).
    """
    seeds = list(seeds)
    tasks = []
    for name, params in configs.items():
        every = all_seeds or make_aligner(name, params).stochastic
        aligner_seeds = seeds if every else seeds[:1]
        for index in range(n_scenarios):
            tasks += [RunTask(name, dict(params), index, seed) for seed in aligner_seeds]
    return tasks


def iter_outcomes(
    tasks: Sequence[RunTask],
    scenarios: Sequence[Scenario],
    settings: EvaluationSettings,
    jobs: int = 1,
    executor: Executor | None = None,
) -> Iterator[RunOutcome]:
    """Yield each benchmark task's outcome as it completes.

    Args:
        tasks: from :func:`make_tasks`.
        scenarios: the problems (shipped to each worker once).
        settings: regimes, compute mode, noise, physics.
        jobs: local worker processes when no ``executor`` is given (1: in-process).
        executor: where to run (default: ``LocalExecutor(jobs)``).
    """
    executor = executor or LocalExecutor(jobs)
    heavy = {name for name in {t.algorithm for t in tasks} if REGISTRY[name].expensive}
    pairs = executor.map_unordered(
        run_task, tasks, shared=(scenarios, settings), setup=init_run_state, key=task_key,
        first=lambda task: task.algorithm in heavy,  # BO first keeps every core busy
    )
    for _, outcome in pairs:
        yield outcome


def evaluate(
    configs: Mapping[str, Mapping[str, Any]],
    scenarios: Sequence[Scenario],
    settings: EvaluationSettings | None = None,
    seeds: Iterable[int] = (0,),
    jobs: int = 1,
    progress: Callable[[int], None] | None = None,
    executor: Executor | None = None,
) -> Evaluation:
    """Run every aligner of ``configs`` on every scenario and seed.

    Args:
        configs: aligner name -> parameter overrides (empty: paper defaults).
        scenarios: the problems.
        settings: regimes, compute mode, noise.
        seeds: seeds for stochastic aligners (deterministic ones run once, except
            under meter noise, when every aligner runs every seed).
        jobs: worker processes (1: in-process) when no ``executor`` is given.
        progress: called with the number of runs just completed.
        executor: where the runs execute (default: ``LocalExecutor(jobs)``;
            :class:`tuner.eval.executors.DaskExecutor` for a cluster).

    Returns:
        One results row per aligner x regime x scenario x seed, and the paths.
    """
    settings = settings or EvaluationSettings()
    tasks = make_tasks(configs, len(scenarios), seeds, all_seeds=is_noisy(settings))
    rows: list[dict[str, Any]] = []
    paths: list[dict[str, Any]] = []
    for outcome in iter_outcomes(tasks, scenarios, settings, jobs, executor):
        rows += outcome.rows
        paths.append(outcome.path)
        paths += outcome.extra_paths
        if progress is not None:
            progress(1)
    results = pd.DataFrame(rows, columns=result_columns(rows))
    sort_keys = ["algorithm", "regime", "scenario_id", "seed"]
    order = {name: i for i, name in enumerate(configs)}
    results = results.sort_values(
        sort_keys, key=lambda col: col.map(order) if col.name == "algorithm" else col
    ).reset_index(drop=True)
    paths.sort(key=lambda p: (order[p["algorithm"]], p["scenario_id"], p["seed"]))
    return Evaluation(results=results, paths=paths)
