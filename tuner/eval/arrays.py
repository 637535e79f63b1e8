"""Fiber-array runs (issue 18): an aligner on one die of the simulated array card.

:func:`tuner.eval.runs.run_problem` dispatches a run here when its problem is an
:class:`ArrayProblem` (a die seed and the array's spec) rather than a
:class:`~tuner.sim.scenarios.Scenario`; the pool, the tasks, the judgement
(:func:`tuner.eval.runs.judge`) and the results frame are the single-stage ones,
with the :data:`ARRAY_COLUMNS` added.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from algorithms.base import Aligner
from algorithms.stage import Trace
from tuner.eval.regimes import Regime
from tuner.eval.runs import (
    RESULT_COLUMNS,
    VERDICT_COLUMNS,
    EvaluationSettings,
    RunOutcome,
    attempt,
    judge,
    judgement_columns,
    per_regime,
    run_problem,
    timed_rows,
)

#: Extra columns of a fiber-array run (issue 18), after :data:`RESULT_COLUMNS`.
ARRAY_COLUMNS = [
    "channels", "min_accuracy", "uniformity_db", "final_y1", "final_y2", "final_tilt_mrad",
    "die_rotation_mrad",
]


@dataclass(frozen=True)
class ArrayProblem:
    """One seeded die of the simulated array card: a problem for an array aligner.

    Passed where a :class:`Scenario` goes (light to pickle: the die is built, and
    cached, in the process that runs it).

    Attributes:
        die_seed: seed of :func:`tuner.sim.array_card.make_die`.
        spec: the array and how dies vary (channels, rotation range, loopback).
    """

    die_seed: int
    spec: Any = None  # tuner.sim.array_card.ArrayDieSpec (None: its defaults)

    @property
    def scenario_id(self) -> str:
        return f"die_{self.die_seed:04d}"

    @property
    def dataset(self) -> str:
        """Each die is its own "scan": studies hold out whole dies by this name."""
        return self.scenario_id

    def die(self) -> Any:
        """The placed die (:class:`tuner.sim.array_card.ArrayDie`)."""
        from tuner.sim.array_card import ArrayDieSpec, make_die

        return make_die(self.die_seed, self.spec if self.spec is not None else ArrayDieSpec())


def array_problems(die_seeds: Iterable[int], spec: Any = None) -> list[ArrayProblem]:
    """One :class:`ArrayProblem` per die seed, all of ``spec``."""
    return [ArrayProblem(int(seed), spec) for seed in die_seeds]


@run_problem.register
def _run_array_problem(
    problem: ArrayProblem, aligner: Aligner, seed: int, settings: EvaluationSettings,
    regimes: Sequence[Regime],
) -> RunOutcome:
    return run_array(aligner, problem, seed, settings, regimes)


def run_array(
    aligner: Aligner,
    problem: ArrayProblem,
    seed: int,
    settings: EvaluationSettings,
    regimes: Sequence[Regime],
) -> RunOutcome:
    """Run ``aligner`` on one die of the array card, scored by the die's ground truth.

    An array aligner (``stage_kind == "array"``) drives the
    :class:`~tuner.sim.array_card.SimulatedArrayStage`; a single-stage aligner
    is accepted on a one-channel die only, through
    :class:`~algorithms.array_stage.ChannelView` (zero tilt). ``accuracy`` is
    the worst channel's power over its own maximum (``min_accuracy``),
    ``success`` that every channel reaches :data:`~tuner.eval.runs.SUCCESS_RATIO`;
    the trace, its moves ``(x, y1, y2)``, is timed under each regime (a reset
    when any actuator lowers in the H regimes). The card's physics is ideal (the
    ``physics`` setting does not apply); ``noise`` is each reading's.
    A regime-aware aligner runs once per regime, as in :func:`tuner.eval.runs.run_one`.
    """
    if aligner.regime_aware and len(regimes) > 1:
        return per_regime(lambda built, one: run_array(built, problem, seed, settings, one),
                          aligner, regimes)
    from algorithms.array_stage import ArrayTrace, ChannelView
    from tuner.sim.array_card import SimulatedArrayStage

    die = problem.die()
    stage = SimulatedArrayStage(die, noise=settings.noise, seed=seed)
    single = aligner.stage_kind != "array"
    if single and stage.channels != 1:
        raise ValueError(
            f"aligner {aligner.name!r} is single-stage; a die of {stage.channels} channels "
            "needs an array aligner"
        )
    run = attempt(aligner, ChannelView(stage, 0) if single else stage, seed,
                  empty_trace=Trace if single else ArrayTrace)
    trace = run.trace
    x_v, y1_v, y2_v = stage.position_v if (run.error or single) else trace.final_v
    score = die.score(x_v, y1_v, y2_v)
    worst = int(np.argmin(score["accuracies"]))
    # The die's success is its worst channel's: min_accuracy is the worst channel's ratio.
    judgement = judge(run, score["powers_w"][worst], die.truth.own_max_w[worst])
    readings = np.asarray(trace.powers_w, dtype=float).reshape(len(trace.powers_w), -1)
    moves = [[m[0], m[1], m[1]] if single else list(m) for m in trace.moves_v]
    base = {
        "algorithm": aligner.name, "scenario_id": problem.scenario_id, "dataset": die.design,
        "offset_x": die.centre_v[0], "offset_y": die.centre_v[1], "seed": seed,
        "steps": trace.steps, "final_x": x_v, "final_y": 0.5 * (y1_v + y2_v),
        "final_power_w": judgement.final_power_w,
        "measured_power_w": float(readings.min(axis=1).max()) if readings.size else math.nan,
        "max_power_w": judgement.max_power_w,
        "accuracy": judgement.accuracy,
        "success": judgement.success,
        "error": run.error,
        "actual_final_x": x_v, "actual_final_y": 0.5 * (y1_v + y2_v), "position_error_v": 0.0,
        "channels": stage.channels, "min_accuracy": score["min_accuracy"],
        "uniformity_db": score["uniformity_db"], "final_y1": y1_v, "final_y2": y2_v,
        "final_tilt_mrad": die.geometry.tilt_rad(y2_v - y1_v) * 1e3,
        "die_rotation_mrad": die.die_rotation_rad * 1e3,
        **judgement_columns(judgement),
    }
    path = {"algorithm": aligner.name, "scenario_id": problem.scenario_id, "seed": seed,
            "moves": moves}
    return RunOutcome(rows=timed_rows(base, trace, regimes, settings), path=path)


def result_columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """:data:`RESULT_COLUMNS`, :data:`ARRAY_COLUMNS` when any row is an array run, then
    :data:`~tuner.eval.runs.VERDICT_COLUMNS` (appended last: no column moves)."""
    if any("channels" in row for row in rows):
        return RESULT_COLUMNS + ARRAY_COLUMNS + VERDICT_COLUMNS
    return RESULT_COLUMNS + VERDICT_COLUMNS


def parse_die_seeds(text: str) -> list[int]:
    """Die seeds from ``"K"`` (dies 0 to K-1) or ``"A-B"`` (dies A to B, inclusive).

    Raises:
        ValueError: anything else, naming the text and the expected forms.
    """
    value = text.strip()
    try:
        if "-" in value:
            low, high = (int(part) for part in value.split("-", 1))
            if 0 <= low <= high:
                return list(range(low, high + 1))
        elif int(value) >= 1:
            return list(range(int(value)))
    except ValueError:
        pass
    raise ValueError(f"dies {text!r}: expected a count K >= 1 or a seed range A-B with 0 <= A <= B")
