"""One run and its judgement: the kernel the benchmark, fiber arrays and wafers share.

A run is one aligner on one problem with one seed. Every mode goes through the
same three steps:

1. :func:`attempt`: run the aligner on a stage; an exception is caught and the
   run keeps its *partial trace* (``exc.partial_trace``, else an empty trace),
   its error text and the verdict ``suspect`` with reason ``error``. A run whose
   aligner set no verdict counts as ``ok`` (its failures are then undetected).
2. :func:`judge`: the run against the truth: accuracy is the true power where the
   run ended over the window's maximum, success is no error and accuracy of at
   least :data:`SUCCESS_RATIO`; the window's class (:mod:`tuner.eval.windows`)
   rides along. :func:`judge_on_stage` is the single-stage form (the position
   the run ended at, and the power the flexure really sees there).
3. :func:`timed_rows`: the trace timed under every regime (Eq. 2-3), one row each.

Which problem a run is on is dispatched by its type (:func:`run_problem`): a
:class:`~tuner.sim.scenarios.Scenario` here, a fiber-array die in
:mod:`tuner.eval.arrays` (registered there). The task functions the executors
run (:func:`init_run_state`, :func:`run_task`, :func:`task_key`) live here too.
"""

from __future__ import annotations

import json
import os
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import singledispatch
from typing import Any

import numpy as np

from algorithms.base import Aligner, make_aligner
from algorithms.errors import AligntuneError, StageFaultError
from algorithms.stage import Trace
from algorithms.verdict import Verdict
from tuner.eval.regimes import PAPER_REGIMES, ComputeMode, Regime, get_regime, time_trace
from tuner.eval.windows import window_class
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
#: The aligner's own verdict and the window's class, appended after every mode's columns.
VERDICT_COLUMNS = [
    "verdict", "verdict_reason", "at_stroke_edge", "coarse_move_x_um", "coarse_move_y_um",
    "recovery_rung", "window_class",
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

    @property
    def physical(self) -> bool:
        """True when the card has non-ideal piezo physics."""
        return self.physics is not None and not self.physics.is_ideal


# ----------------------------------------------------------------------------- the kernel


@dataclass(frozen=True)
class Attempt:
    """What one aligner run left behind, whether it finished or raised.

    Attributes:
        trace: the run's trace (the partial trace when it raised).
        error: one line describing the exception ("" when it finished).
        verdict: the aligner's own verdict (``ok`` when it set none;
            ``suspect``/``error`` when it raised).
    """

    trace: Any
    error: str
    verdict: Verdict


#: The verdict of a run that raised.
ERROR_VERDICT = Verdict("suspect", reason="error")


def attempt(
    aligner: Aligner,
    stage: Any,
    seed: int,
    hint: Any = None,
    empty_trace: Callable[[], Any] = Trace,
) -> Attempt:
    """Run ``aligner`` on ``stage``; an exception becomes an error with its partial trace.

    Args:
        aligner: the aligner, as built.
        stage: the stage it drives.
        seed: the run's seed.
        hint: a prior for the search (wafers); None runs unhinted, as the aligner's
            ``run`` does by default.
        empty_trace: the trace of a run that raised without a partial trace.
    """
    try:
        trace = (aligner.run(stage, seed=seed) if hint is None
                 else aligner.run(stage, seed=seed, hint=hint))
    except Exception as exc:  # noqa: BLE001 - one bad problem must not kill a study
        partial = getattr(exc, "partial_trace", None) or empty_trace()
        return Attempt(partial, describe_error(exc), ERROR_VERDICT)
    return Attempt(trace, "", getattr(trace, "verdict", None) or Verdict())


@dataclass(frozen=True)
class Judgement:
    """A run judged against the truth.

    Attributes:
        final_power_w: true power where the run ended, in watts.
        max_power_w: the maximum of the window's ground truth, in watts.
        accuracy: ``final_power_w / max_power_w`` (0 for a window without power).
        success: no error and ``accuracy >= SUCCESS_RATIO``.
        verdict: the aligner's own verdict (:attr:`Attempt.verdict`).
        window_class: ``lit``, ``dark`` or ``ambiguous`` (:mod:`tuner.eval.windows`).
    """

    final_power_w: float
    max_power_w: float
    accuracy: float
    success: bool
    verdict: Verdict
    window_class: str = "lit"


def judge(
    run: Attempt, final_power_w: float, max_power_w: float, window: str = "lit"
) -> Judgement:
    """The one rule that judges a run against the truth (see the module docstring).

    Args:
        run: the run.
        final_power_w: the true power where it ended, in watts.
        max_power_w: the window's true maximum, in watts.
        window: the window's class.
    """
    accuracy = final_power_w / max_power_w if max_power_w > 0 else 0.0
    success = (not run.error) and accuracy >= SUCCESS_RATIO
    return Judgement(final_power_w, max_power_w, accuracy, success, run.verdict, window)


def scenario_window_class(scenario: Scenario) -> str:
    """The class of ``scenario``'s window against its scan (``lit`` when the scan is unknown)."""
    scan_peak_w = getattr(scenario, "scan_peak_w", None)
    if scan_peak_w is None:
        return "lit"
    return window_class(scenario.max_power_w, scan_peak_w, getattr(scenario, "scan_floor_w", 0.0))


@dataclass(frozen=True)
class StageEnd:
    """Where a single-stage run ended: commanded and actual position, and its judgement."""

    final_v: tuple[float, float]
    actual_v: tuple[float, float]
    judgement: Judgement


def judge_on_stage(run: Attempt, stage: SimulatedStage, scenario: Scenario) -> StageEnd:
    """Judge a single-stage run where it ended on the simulated card.

    The commanded end is the trace's final position, or the stage's position
    when the run raised; the truth is read where the flexure really is (the
    commanded point on an ideal card).
    """
    final_x, final_y = run.trace.final_v if not run.error else stage.position_v
    if stage.card is None:
        actual_x, actual_y = final_x, final_y
        final_power_w = stage.true_power_w(final_x, final_y)
    else:
        actual_x, actual_y = stage.actual_position_v
        final_power_w = stage.true_power_at_actual_w()
    judgement = judge(run, final_power_w, scenario.max_power_w, scenario_window_class(scenario))
    return StageEnd((final_x, final_y), (actual_x, actual_y), judgement)


def verdict_columns(verdict: Verdict) -> dict[str, Any]:
    """The :data:`VERDICT_COLUMNS` of a verdict, ``window_class`` excepted (it is the truth's)."""
    return {"verdict": verdict.verdict, "verdict_reason": verdict.reason,
            "at_stroke_edge": verdict.at_stroke_edge,
            "coarse_move_x_um": verdict.coarse_move_x_um,
            "coarse_move_y_um": verdict.coarse_move_y_um, "recovery_rung": verdict.rung}


def judgement_columns(judgement: Judgement) -> dict[str, Any]:
    """All :data:`VERDICT_COLUMNS` of a judged run."""
    return {**verdict_columns(judgement.verdict), "window_class": judgement.window_class}


def timed_rows(
    base: Mapping[str, Any], trace: Any, regimes: Sequence[Regime], settings: EvaluationSettings
) -> list[dict[str, Any]]:
    """``base`` once per regime with the trace's timing under it (Eq. 2-3)."""
    rows = []
    for regime in regimes:
        timing = time_trace(trace, regime, settings.compute, settings.compute_s_per_move)
        rows.append({**base, "regime": regime.name, "motion_s": timing.motion_s,
                     "compute_s": timing.compute_s, "time_s": timing.time_s,
                     "time_au": timing.time_au})
    return rows


def describe_error(exc: BaseException) -> str:
    """One line for the ``error`` column: stage faults are labelled as such."""
    if isinstance(exc, StageFaultError):
        return f"stage fault: {exc}"
    if isinstance(exc, AligntuneError):
        return f"{type(exc).__name__}: {exc}"
    last = traceback.extract_tb(exc.__traceback__)[-1]
    return f"{type(exc).__name__}: {exc} ({os.path.basename(last.filename)}:{last.lineno})"


# ----------------------------------------------------------------------------- problems


def for_regime(aligner: Aligner, regime: Regime) -> Aligner:
    """``aligner`` itself if it is regime-blind, else rebuilt with ``regime``'s motion model."""
    if not aligner.regime_aware:
        return aligner
    return type(aligner)(aligner.params, motion=regime.motion)


def per_regime(
    run: Callable[[Aligner, Sequence[Regime]], RunOutcome],
    aligner: Aligner,
    regimes: Sequence[Regime],
) -> RunOutcome:
    """``run`` once per regime (with the aligner rebuilt for it), outcomes merged.

    Each path then names its regime; the first regime's path is the outcome's.
    """
    outcomes = [run(for_regime(aligner, regime), [regime]) for regime in regimes]
    for outcome, regime in zip(outcomes, regimes):
        outcome.path["regime"] = regime.name
    return RunOutcome(
        rows=[row for outcome in outcomes for row in outcome.rows],
        path=outcomes[0].path,
        extra_paths=[outcome.path for outcome in outcomes[1:]],
    )


@singledispatch
def run_problem(
    problem: Any, aligner: Aligner, seed: int, settings: EvaluationSettings,
    regimes: Sequence[Regime],
) -> RunOutcome:
    """Run ``aligner`` once on ``problem`` and score it under every regime (by problem type).

    Registered: :class:`~tuner.sim.scenarios.Scenario` (:func:`run_scenario`) and
    :class:`tuner.eval.arrays.ArrayProblem`.
    """
    raise TypeError(
        f"no runner for a problem of type {type(problem).__name__}; expected a Scenario "
        "or an ArrayProblem"
    )


def run_one(
    aligner: Aligner,
    scenario: Any,
    seed: int,
    settings: EvaluationSettings,
    regimes: Sequence[Regime] | None = None,
) -> RunOutcome:
    """Run ``aligner`` once on ``scenario`` (any registered problem) under every regime.

    An exception inside the aligner is caught (:func:`attempt`): the rows carry
    its text in ``error`` and count as failures, so one bad scenario never stops
    a study. A regime-aware aligner (``regime_aware``) is rebuilt with each
    regime's motion model and run once per regime; a regime-blind one runs once
    and its trace is timed under every regime.
    """
    regimes = regimes or [get_regime(name) for name in settings.regimes]
    return run_problem(scenario, aligner, seed, settings, regimes)


@run_problem.register
def run_scenario(
    problem: Scenario, aligner: Aligner, seed: int, settings: EvaluationSettings,
    regimes: Sequence[Regime],
) -> RunOutcome:
    """A single-stage run on one window (once per regime: under physics, or regime-aware)."""
    if not (aligner.regime_aware or settings.physical):
        return _run_on_window(aligner, problem, seed, settings, regimes)
    # The trace depends on the regime (the aligner plans with its motion model, or
    # the flexure's path follows the hysteresis strategy): one run per regime.
    return per_regime(
        lambda built, one: _run_on_window(built, problem, seed, settings, one),
        aligner, regimes)


def _run_on_window(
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
    if settings.physical:
        stage = SimulatedStage(scenario, noise=settings.noise, seed=seed,
                               physics=settings.physics, motion=regimes[0].motion)
    else:
        stage = SimulatedStage(scenario, noise=settings.noise, seed=seed)
    run = attempt(aligner, stage, seed)
    end = judge_on_stage(run, stage, scenario)
    (final_x, final_y), (actual_x, actual_y) = end.final_v, end.actual_v
    base = {
        "algorithm": aligner.name,
        "scenario_id": scenario.scenario_id,
        "dataset": scenario.dataset,
        "offset_x": scenario.offset_x,
        "offset_y": scenario.offset_y,
        "seed": seed,
        "steps": run.trace.steps,
        "final_x": final_x,
        "final_y": final_y,
        "final_power_w": end.judgement.final_power_w,
        "measured_power_w": max(run.trace.powers_w, default=float("nan")),
        "max_power_w": scenario.max_power_w,
        "accuracy": end.judgement.accuracy,
        "success": end.judgement.success,
        "error": run.error,
        "actual_final_x": actual_x,
        "actual_final_y": actual_y,
        "position_error_v": float(np.hypot(actual_x - final_x, actual_y - final_y)),
        **judgement_columns(end.judgement),
    }
    path = {
        "algorithm": aligner.name,
        "scenario_id": scenario.scenario_id,
        "seed": seed,
        "moves": [[x, y] for x, y in run.trace.moves_v],
    }
    return RunOutcome(rows=timed_rows(base, run.trace, regimes, settings), path=path)


# ----------------------------------------------------------------------------- executor tasks


def init_run_state(shared: tuple[Sequence[Any], EvaluationSettings]) -> dict[str, Any]:
    """A worker's benchmark state: the problems, settings, regimes and an aligner cache."""
    scenarios, settings = shared
    regimes = [get_regime(name) for name in settings.regimes]
    return {"scenarios": scenarios, "settings": settings, "regimes": regimes, "aligners": {}}


def run_task(state: dict[str, Any], task: RunTask) -> RunOutcome:
    """One benchmark run on a worker (aligners are built once per worker and config)."""
    aligners = state["aligners"]
    config = (task.algorithm, json.dumps(task.params, sort_keys=True))  # params may hold lists
    if config not in aligners:
        aligners[config] = make_aligner(task.algorithm, task.params)
    scenario = state["scenarios"][task.scenario_index]
    return run_one(aligners[config], scenario, task.seed, state["settings"], state["regimes"])


def task_key(task: RunTask) -> tuple[str, str, int, int]:
    """A benchmark task's identity: aligner, its parameters, scenario, seed."""
    return (task.algorithm, json.dumps(task.params, sort_keys=True), task.scenario_index,
            task.seed)
