"""Running an aligner on a bench: plan and check its first moves, then run with latencies.

Before anything moves, :func:`plan_first_moves` runs the aligner on a dark card
(every reading 0 W) over the full 0-120 V range and keeps its first moves;
:func:`check_plan` refuses the run if one of them leaves the bench limits (the
config was tuned for a wider range than the bench allows; clipping would silently
change what it does). :func:`run_on_bench` runs the aligner on a
:class:`~algorithms.hardware.visa_stage.VisaStage` and puts the per-call latencies
into the trace.
"""

from __future__ import annotations

from typing import Any

from algorithms.errors import PlanComplete, StageLimitError
from algorithms.hardware.bench import BenchConfig
from algorithms.hardware.visa_stage import LIMIT_TOLERANCE_V, VisaStage, quantise_v
from algorithms.stage import STAGE_MAX_V, STAGE_MIN_V, Trace


class _PlanningStage:
    """A dark card over the full 0-120 V range that records moves and never moves."""

    def __init__(self, n_moves: int) -> None:
        self.bounds_v = (STAGE_MIN_V, STAGE_MAX_V)
        self.moves_v: list[tuple[float, float]] = []
        self._n = n_moves
        self._position_v = (STAGE_MIN_V, STAGE_MIN_V)

    @property
    def position_v(self) -> tuple[float, float]:
        return self._position_v

    def move_to(self, x_v: float, y_v: float) -> None:
        self._position_v = (
            quantise_v(float(x_v), STAGE_MIN_V, STAGE_MAX_V),
            quantise_v(float(y_v), STAGE_MIN_V, STAGE_MAX_V),
        )
        self.moves_v.append(self._position_v)
        if len(self.moves_v) >= self._n:
            raise PlanComplete

    def measure(self) -> float:
        return 0.0


def plan_first_moves(aligner: Any, n_moves: int = 7, seed: int = 0) -> list[tuple[float, float]]:
    """The first ``n_moves`` targets ``aligner`` commands on a dark card (0 W), 0-120 V.

    Nothing is moved. The first moves of every bundled aligner (the seed
    cross-scan, a raster's first row, the Latin-hypercube seed) do not depend on
    measured power; later ones may differ on a real card.
    """
    stage = _PlanningStage(n_moves)
    try:
        aligner.run(stage, seed=seed)
    except PlanComplete:
        pass
    except Exception:  # noqa: BLE001 - a dark card may upset an aligner: plan what was seen
        pass
    return stage.moves_v


def check_plan(bench: BenchConfig, moves_v: list[tuple[float, float]]) -> None:
    """Refuse a plan that leaves the bench limits, before anything moves.

    Raises:
        StageLimitError: naming the move, the axis, the value and the limits.
    """
    for index, move in enumerate(moves_v, start=1):
        for name, value_v in zip(("x", "y"), move):
            axis = getattr(bench.axes, name)
            if not axis.min_v - LIMIT_TOLERANCE_V <= value_v <= axis.max_v + LIMIT_TOLERANCE_V:
                raise StageLimitError(
                    f"planned move {index} {name}={value_v:g} V is outside the bench limits "
                    f"{axis.min_v:g}-{axis.max_v:g} V of axis {name}; refused before any move "
                    "(the config was tuned for a wider range)"
                )


def open_bench_stage(bench: BenchConfig) -> Any:
    """The (unopened) stage the bench file's piezo ``driver`` selects; use it as a context manager.

    ``visa``: :class:`VisaStage` (ASCII piezo over VISA); ``gcs``:
    :class:`~algorithms.hardware.gcs_stage.GcsStage` (a PI controller through PIPython).
    """
    if bench.piezo.driver == "gcs":
        from algorithms.hardware.gcs_stage import GcsStage

        return GcsStage(bench)
    return VisaStage(bench)


def run_on_bench(aligner: Any, stage: VisaStage, seed: int = 0) -> Trace:
    """Run ``aligner`` on an open ``stage``; the trace carries the per-call latencies.

    On a fault the partial trace (latencies included) is attached to the
    exception as ``partial_trace``, as :meth:`algorithms.base.Aligner.run` does.
    """
    n_moves, n_measures = len(stage.move_latencies_s), len(stage.measure_latencies_s)

    def attach(trace: Trace) -> Trace:
        trace.move_latency_s = stage.move_latencies_s[n_moves:]
        trace.measure_latency_s = stage.measure_latencies_s[n_measures:]
        return trace

    try:
        return attach(aligner.run(stage, seed=seed))
    except Exception as exc:
        partial = getattr(exc, "partial_trace", None)
        if partial is not None:
            attach(partial)
        raise
