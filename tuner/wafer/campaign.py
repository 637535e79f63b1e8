"""Wafer campaigns: each wafer's dies in probe order, each search hinted by the dies before.

:func:`run_wafer` is a pure top-level function of a :class:`WaferRun` (picklable,
no shared state), so an executor can run wafers in parallel (sequential inside a
wafer: the predictor learns die by die). :func:`run_campaign` runs them in a
plain loop; :func:`summarise` gives one row per wafer;
:func:`expected_seconds_per_wafer` is the production objective of a wafer run
(for tuning an aligner for wafers).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from algorithms import make_aligner
from tuner.eval.cost import (
    DEFAULT_ESCAPE_COST_S,
    DEFAULT_FAILURE_COST_S,
    priced_costs_s,
    run_status,
)
from tuner.eval.regimes import ComputeMode, get_regime, time_trace
from tuner.eval.runs import VERDICT_COLUMNS, attempt, judge_on_stage, judgement_columns
from tuner.sim.probe_card import SimulatedStage
from tuner.sim.wafer import WaferParams, make_wafer
from tuner.wafer.predictor import Predictor, PredictorSettings

#: Columns of ``dies.csv`` in order.
DIE_COLUMNS = (
    "wafer", "die", "col", "row", "order", "x_mm", "y_mm", "time_h", "algorithm", "regime",
    "prior", "steps", "motion_s", "compute_s", "time_s", "time_au", "accuracy", "success",
    "pred_x", "pred_y", "pred_sigma", "found_x", "found_y", "true_x", "true_y",
    "pred_error_v", "hinted", "trusted", "final_power_w", "max_power_w", "error",
    *VERDICT_COLUMNS,
)


@dataclass(frozen=True)
class WaferRun:
    """Everything one wafer's run depends on.

    Attributes:
        algorithm: registry name of the aligner.
        params: overrides of its defaults.
        regime: regime name (timing, and the motion model of regime-aware aligners).
        wafer: wafer number in the campaign.
        seed: campaign seed (design, fields, noise and aligner seeds).
        prior: ``"none"``, ``"affine"`` or ``"gp"``.
        dies: how many dies of the probe order (None: all).
        wafer_params: the wafer and its field.
        compute: compute-time mode (:func:`tuner.eval.regimes.time_trace`).
        predictor: the predictor's knobs.
        physics: the card's piezo physics (None or ``"ideal"``: the paper's exact
            card; otherwise the stage walks the regime's hysteresis strategy
            and each die is judged where the flexure is).
    """

    algorithm: str
    params: Mapping[str, Any] = field(default_factory=dict)
    regime: str = "HS-NH"
    wafer: int = 0
    seed: int = 0
    prior: str = "affine"
    dies: int | None = 200
    wafer_params: WaferParams = field(default_factory=WaferParams)
    compute: ComputeMode = "measured"
    predictor: PredictorSettings | None = None
    physics: Any = None


def _die_seed(seed: int, wafer: int, die: int) -> int:
    return int(np.random.SeedSequence([seed, wafer, die, 3]).generate_state(1)[0])


def run_wafer(spec: WaferRun) -> list[dict[str, Any]]:
    """Align every die of one wafer in probe order; one row per die (``DIE_COLUMNS``).

    An aligner error on a die is caught: the row carries it in ``error`` and
    counts as a failure, the wafer goes on.
    """
    regime = get_regime(spec.regime)
    aligner = make_aligner(spec.algorithm, dict(spec.params), motion=regime.motion)
    wp = spec.wafer_params
    settings = spec.predictor or PredictorSettings(
        radius_mm=0.5 * wp.diameter_mm - wp.edge_exclusion_mm)
    predictor = Predictor(spec.prior, settings)
    rows = []
    for wd in make_wafer(spec.seed, spec.wafer, wp, spec.dies):
        die, scenario = wd.die, wd.scenario()
        hint = predictor.predict(die.x_mm, die.y_mm, wd.time_h)
        seed = _die_seed(spec.seed, spec.wafer, die.index)
        stage = SimulatedStage(scenario, noise=wd.noise, seed=seed, physics=spec.physics,
                               motion=regime.motion)
        run = attempt(aligner, stage, seed, hint=hint)
        trace = run.trace
        end = judge_on_stage(run, stage, scenario)
        found_x, found_y = end.final_v
        best_w = max(trace.powers_w, default=0.0)
        trusted = predictor.observe(die.x_mm, die.y_mm, wd.time_h, (found_x, found_y),
                                    best_w, hint)
        timing = time_trace(trace, regime, spec.compute)
        pred_x, pred_y = (hint.x_v, hint.y_v) if hint else (math.nan, math.nan)
        rows.append({
            "wafer": spec.wafer, "die": die.index, "col": die.col, "row": die.row,
            "order": die.order, "x_mm": die.x_mm, "y_mm": die.y_mm, "time_h": wd.time_h,
            "algorithm": spec.algorithm, "regime": regime.name, "prior": spec.prior,
            "steps": trace.steps, "motion_s": timing.motion_s, "compute_s": timing.compute_s,
            "time_s": timing.time_s, "time_au": timing.time_au,
            "accuracy": end.judgement.accuracy, "success": end.judgement.success,
            "pred_x": pred_x, "pred_y": pred_y,
            "pred_sigma": hint.sigma_v if hint else math.nan,
            "found_x": found_x, "found_y": found_y,
            "true_x": wd.optimum_v[0], "true_y": wd.optimum_v[1],
            "pred_error_v": math.hypot(pred_x - wd.optimum_v[0], pred_y - wd.optimum_v[1]),
            "hinted": hint is not None, "trusted": trusted,
            "final_power_w": end.judgement.final_power_w, "max_power_w": scenario.max_power_w,
            "error": run.error, **judgement_columns(end.judgement),
        })
    return rows


def run_campaign(
    specs: Sequence[WaferRun],
    progress: Callable[[int, int], None] | None = None,
    executor: Any = None,
) -> list[dict[str, Any]]:
    """Run every wafer; all die rows, wafer after wafer.

    Args:
        specs: one :class:`WaferRun` per wafer (each sequential inside).
        progress: called with (wafers done, wafers) after each wafer.
        executor: a :class:`tuner.eval.executors.Executor` running wafers in
            parallel (local pool or Dask); None runs them in order in-process.
    """
    if executor is None:
        done = ((spec, run_wafer(spec)) for spec in specs)
    else:
        done = executor.map_tasks(run_wafer, specs, key=lambda spec: spec.wafer)
    by_wafer: dict[int, list[dict[str, Any]]] = {}
    for k, (spec, rows) in enumerate(done):
        by_wafer[spec.wafer] = rows
        if progress is not None:
            progress(k + 1, len(specs))
    return [row for wafer in sorted(by_wafer) for row in by_wafer[wafer]]


def summarise(dies: Any) -> Any:
    """One row per (algorithm, regime, prior, wafer): totals, failures, time percentiles.

    The failures are split last into ``detected_failures`` and ``undetected_failures``
    by the dies' verdicts (:func:`tuner.eval.cost.run_status`).

    Args:
        dies: the die rows as a pandas DataFrame.
    """
    import pandas as pd

    out = []
    for key, group in dies.groupby(["algorithm", "regime", "prior", "wafer"], sort=False):
        t = group["time_au"]
        out.append({
            "algorithm": key[0], "regime": key[1], "prior": key[2], "wafer": key[3],
            "dies": len(group), "total_time_s": float(group["time_s"].sum()),
            "total_time_au": float(t.sum()), "failures": int((~group["success"]).sum()),
            "mean_steps": float(group["steps"].mean()),
            "p50_time_au": float(t.quantile(0.5)), "p90_time_au": float(t.quantile(0.9)),
            "p99_time_au": float(t.quantile(0.99)), "max_time_au": float(t.max()),
            "median_pred_error_v": float(group["pred_error_v"].median()),
            "hinted_dies": int(group["hinted"].sum()),
            "detected_failures": int(run_status(group).detected.sum()),
            "undetected_failures": int(run_status(group).undetected.sum()),
        })
    return pd.DataFrame(out)


def expected_seconds_per_wafer(
    rows: Sequence[Mapping[str, Any]],
    failure_cost_s: float = DEFAULT_FAILURE_COST_S,
    escape_cost_s: float = DEFAULT_ESCAPE_COST_S,
) -> float:
    """Mean over wafers of the dies' costs (:func:`tuner.eval.cost.priced_costs_s`).

    A die costs its alignment seconds, plus ``failure_cost_s`` when it failed and
    its verdict said so, or ``escape_cost_s`` when it failed with the verdict ``ok``.

    Args:
        rows: die rows of :func:`run_wafer` (one or more wafers).
        failure_cost_s: seconds charged per detected failed die (operator intervention).
        escape_cost_s: seconds charged per undetected failed die (measured misaligned).
    """
    import pandas as pd

    if not rows:
        raise ValueError("no die rows; expected the rows of at least one wafer")
    frame = pd.DataFrame(list(rows))
    costs = priced_costs_s(frame, failure_cost_s, escape_cost_s)
    totals: dict[Any, float] = {}
    for wafer, cost in zip(frame["wafer"], costs):
        totals[wafer] = totals.get(wafer, 0.0) + float(cost)
    return math.fsum(totals.values()) / len(totals)
