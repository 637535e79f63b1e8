"""Run aligners on scenarios and score them against the ground truth.

One run is one aligner x scenario x seed; its trace is timed under every
requested regime (Eq. 2-3 is a pure function of the trace), so a run yields
one results row per regime. Runs go through an executor
(:mod:`tuner.eval.executors`): a local process pool with one torch thread per
worker (``jobs=1`` runs in-process: tests, the tuner's inner loop), or Dask.
"""

from __future__ import annotations

import os
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from algorithms.base import Aligner, make_aligner
from algorithms.errors import AligntuneError, StageFaultError
from algorithms.stage import Trace
from tuner.eval.executors import Executor, iter_outcomes
from tuner.eval.executors import default_jobs  # noqa: F401 - re-exported for callers
from tuner.eval.regimes import PAPER_REGIMES, ComputeMode, Regime, get_regime, time_trace
from tuner.sim.physics import PhysicsConfig
from tuner.sim.probe_card import MeterNoise, SimulatedStage
from tuner.sim.scenarios import Scenario

#: Success threshold: final true power >= 95 % of the window's maximum (paper 3.5).
SUCCESS_RATIO = 0.95

RESULT_COLUMNS = [
    "algorithm", "regime", "scenario_id", "dataset", "offset_x", "offset_y", "seed",
    "steps", "motion_s", "compute_s", "time_s", "time_au", "final_x", "final_y",
    "final_power_w", "measured_power_w", "max_power_w", "accuracy", "success", "error",
    "actual_final_x", "actual_final_y", "position_error_v",
]
@dataclass(frozen=True)
class RunTask:
    """One aligner x scenario x seed to run."""

    algorithm: str
    params: Mapping[str, Any]
    scenario_index: int
    seed: int


@dataclass
class RunOutcome:
    """What one run produced: its rows (one per regime) and its path.

    A regime-aware aligner runs once per regime: ``path`` is the first
    regime's, ``extra_paths`` the others' (each path then names its regime).
    """

    rows: list[dict[str, Any]]
    path: dict[str, Any]
    extra_paths: list[dict[str, Any]] = field(default_factory=list)


@dataclass(frozen=True)
class EvaluationSettings:
    """How runs are timed and what the stage adds.

    Attributes:
        regimes: regime names to time each trace under.
        compute: compute-time mode of :func:`tuner.eval.regimes.time_trace`.
        compute_s_per_move: seconds per decision in the ``"fixed"`` mode.
        noise: meter noise of the simulated stage (None: noiseless).
        physics: piezo physics of the stage (None or ideal: the paper's exact card;
            otherwise each regime gets its own run, since the path the flexure
            walks depends on the hysteresis strategy).
    """

    regimes: Sequence[str] = PAPER_REGIMES
    compute: ComputeMode = "measured"
    compute_s_per_move: float = 0.0
    noise: MeterNoise | None = None
    physics: PhysicsConfig | None = None


@dataclass
class Evaluation:
    """The results of :func:`evaluate`."""

    results: pd.DataFrame
    paths: list[dict[str, Any]] = field(default_factory=list)


def run_one(
    aligner: Aligner,
    scenario: Scenario,
    seed: int,
    settings: EvaluationSettings,
    regimes: Sequence[Regime] | None = None,
) -> RunOutcome:
    """Run ``aligner`` once on ``scenario`` and score it under every regime.

    An exception inside the aligner is caught: the rows carry its text in
    ``error`` and count as failures, so one bad scenario never stops a study.
    A regime-aware aligner (``regime_aware``) is rebuilt with each regime's
    motion model and run once per regime; a regime-blind one runs once and
    its trace is timed under every regime.
    """
    regimes = regimes or [get_regime(name) for name in settings.regimes]
    from tuner.eval.arrays import ArrayProblem, run_array

    if isinstance(scenario, ArrayProblem):  # a die of the fiber-array card (issue 18)
        return run_array(aligner, scenario, seed, settings, regimes)
    physical = settings.physics is not None and not settings.physics.is_ideal
    if not (aligner.regime_aware or physical):
        return _run_scored(aligner, scenario, seed, settings, regimes)
    # The trace depends on the regime (the aligner plans with its motion model, or
    # the flexure's path follows the hysteresis strategy): one run per regime.
    outcomes = [
        _run_scored(_for_regime(aligner, regime), scenario, seed, settings, [regime])
        for regime in regimes
    ]
    for outcome, regime in zip(outcomes, regimes):
        outcome.path["regime"] = regime.name
    return RunOutcome(
        rows=[row for outcome in outcomes for row in outcome.rows],
        path=outcomes[0].path,
        extra_paths=[outcome.path for outcome in outcomes[1:]],
    )


def _for_regime(aligner: Aligner, regime: Regime) -> Aligner:
    """``aligner`` itself if it is regime-blind, else rebuilt with ``regime``'s motion model."""
    if not aligner.regime_aware:
        return aligner
    return type(aligner)(aligner.params, motion=regime.motion)


def _run_scored(
    aligner: Aligner,
    scenario: Scenario,
    seed: int,
    settings: EvaluationSettings,
    regimes: Sequence[Regime],
) -> RunOutcome:
    """One run of ``aligner`` (as built), its trace timed under each of ``regimes``.

    Under non-ideal physics ``regimes`` holds one regime: the stage walks that
    regime's hysteresis strategy and the run is judged where the flexure is.
    """
    physical = settings.physics is not None and not settings.physics.is_ideal
    if physical:
        stage = SimulatedStage(scenario, noise=settings.noise, seed=seed,
                               physics=settings.physics, motion=regimes[0].motion)
    else:
        stage = SimulatedStage(scenario, noise=settings.noise, seed=seed)
    error = ""
    try:
        trace = aligner.run(stage, seed=seed)
    except Exception as exc:  # noqa: BLE001 - one bad scenario must not kill a study
        trace = getattr(exc, "partial_trace", None) or Trace()
        error = describe_error(exc)
    final_x, final_y = trace.final_v if not error else stage.position_v
    if stage.card is None:
        actual_x, actual_y = final_x, final_y
        final_power_w = stage.true_power_w(final_x, final_y)
    else:
        actual_x, actual_y = stage.actual_position_v
        final_power_w = stage.true_power_at_actual_w()
    accuracy = final_power_w / scenario.max_power_w if scenario.max_power_w > 0 else 0.0
    base = {
        "algorithm": aligner.name,
        "scenario_id": scenario.scenario_id,
        "dataset": scenario.dataset,
        "offset_x": scenario.offset_x,
        "offset_y": scenario.offset_y,
        "seed": seed,
        "steps": trace.steps,
        "final_x": final_x,
        "final_y": final_y,
        "final_power_w": final_power_w,
        "measured_power_w": max(trace.powers_w, default=float("nan")),
        "max_power_w": scenario.max_power_w,
        "accuracy": accuracy,
        "success": (not error) and accuracy >= SUCCESS_RATIO,
        "error": error,
        "actual_final_x": actual_x,
        "actual_final_y": actual_y,
        "position_error_v": float(np.hypot(actual_x - final_x, actual_y - final_y)),
    }
    rows = []
    for regime in regimes:
        timing = time_trace(trace, regime, settings.compute, settings.compute_s_per_move)
        rows.append(
            {
                **base,
                "regime": regime.name,
                "motion_s": timing.motion_s,
                "compute_s": timing.compute_s,
                "time_s": timing.time_s,
                "time_au": timing.time_au,
            }
        )
    path = {
        "algorithm": aligner.name,
        "scenario_id": scenario.scenario_id,
        "seed": seed,
        "moves": [[x, y] for x, y in trace.moves_v],
    }
    return RunOutcome(rows=rows, path=path)


def describe_error(exc: BaseException) -> str:
    """One line for the ``error`` column: stage faults are labelled as such."""
    if isinstance(exc, StageFaultError):
        return f"stage fault: {exc}"
    if isinstance(exc, AligntuneError):
        return f"{type(exc).__name__}: {exc}"
    last = traceback.extract_tb(exc.__traceback__)[-1]
    return f"{type(exc).__name__}: {exc} ({os.path.basename(last.filename)}:{last.lineno})"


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
    from tuner.eval.arrays import result_columns

    results = pd.DataFrame(rows, columns=result_columns(rows))
    sort_keys = ["algorithm", "regime", "scenario_id", "seed"]
    order = {name: i for i, name in enumerate(configs)}
    results = results.sort_values(
        sort_keys, key=lambda col: col.map(order) if col.name == "algorithm" else col
    ).reset_index(drop=True)
    paths.sort(key=lambda p: (order[p["algorithm"]], p["scenario_id"], p["seed"]))
    return Evaluation(results=results, paths=paths)
