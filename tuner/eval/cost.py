"""The production objective: expected seconds per die, with a bootstrap interval.

A die costs its alignment time; a failed alignment costs its own time plus a
failure cost ``C`` (default :data:`DEFAULT_FAILURE_COST_S` = 60 s of operator
intervention: the paper's "manual intervention")::

    cost_i = time_s_i + C * failed_i
    expected seconds per die = mean_i cost_i = mean time + failure rate x C

The mean runs over every run of an ``(algorithm, regime)`` group (one run is
one die). A run fails when :func:`tuner.eval.profiles.solved` is false: success is
false, or ``error`` holds text. An errored run is a failure, as in
:func:`tuner.eval.profiles.summary_table` (so ``failure_rate = 1 - success_pct / 100``
there, exactly); unlike that table's mean time, which leaves errored runs out,
an errored run here contributes the time its partial trace took (``time_s``,
0 s when missing), because the line spent it.

Alternative failure cost: an automatic fallback instead of an operator. With
``C`` = the regime's Ref-Coarse+Fine time (:func:`fallback_cost_s`; about
11.6 s in HS-H, 10 s in HS-NH, 153 s in LS-H and 112 s in LS-NH on the bundled
suite, ``docs/benchmark/summary.md``), the objective is the line's time per die
when every failure is rescued by the slow but sure raster (100 % success in the
paper's benchmark).

The interval is a seeded percentile bootstrap of the mean cost that resamples
scans, not runs (:func:`tuner.eval.intervals.mean_interval`); the success
interval is exact on the scans' effective sample size
(:func:`tuner.eval.intervals.success_interval`); a group whose runs all cost the
same gets ``(value, value)``. a.u. are seconds
divided by :data:`tuner.eval.regimes.SECONDS_PER_AU`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from tuner.eval.intervals import clusters_of, mean_interval, success_interval
from tuner.eval.profiles import order_algorithms, order_regimes, solved
from tuner.eval.regimes import SECONDS_PER_AU

#: Failure cost in seconds: one operator intervention per failed die.
DEFAULT_FAILURE_COST_S = 60.0

COST_COLUMNS = [
    "algorithm", "regime", "n_runs", "n_failures", "failure_rate", "mean_time_s",
    "failure_cost_s", "expected_s_per_die", "expected_s_low", "expected_s_high",
    "expected_au_per_die", "expected_au_low", "expected_au_high",
    "success_low", "success_high",
]


def _check_cost(failure_cost_s: float) -> None:
    if not (math.isfinite(failure_cost_s) and failure_cost_s >= 0.0):
        raise ValueError(f"failure_cost_s={failure_cost_s!r}; expected a finite number >= 0 s")


def run_costs_s(
    results: pd.DataFrame, failure_cost_s: float = DEFAULT_FAILURE_COST_S
) -> np.ndarray:
    """Each run's cost in seconds: its ``time_s`` (NaN as 0) plus ``failure_cost_s`` if it failed.

    Args:
        results: rows with ``time_s``, ``success`` and optionally ``error``.
        failure_cost_s: seconds charged per failed run (>= 0).
    """
    _check_cost(failure_cost_s)
    missing = [c for c in ("time_s", "success") if c not in results.columns]
    if missing:
        raise ValueError(f"results frame lacks columns {missing}; got {list(results.columns)}")
    time_s = pd.to_numeric(results["time_s"], errors="coerce").to_numpy(float)
    time_s = np.where(np.isfinite(time_s), time_s, 0.0)
    return time_s + failure_cost_s * (~solved(results)).astype(float)


def expected_cost(
    results: pd.DataFrame,
    failure_cost_s: float = DEFAULT_FAILURE_COST_S,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, float]:
    """Expected seconds (and a.u.) per die of one group of runs, with its interval.

    Args:
        results: one group's rows (``time_s``, ``success``, optional ``error``).
        failure_cost_s: seconds per failed run.
        confidence: interval level.
        seed: seed of the cost interval's bootstrap (the success interval is exact).

    Returns:
        ``n_runs, n_failures, failure_rate, mean_time_s, failure_cost_s,
        expected_s_per_die, expected_s_low, expected_s_high`` and the same three
        in a.u., plus ``success_low, success_high`` (the success-rate interval, 0-1).
    """
    costs = run_costs_s(results, failure_cost_s)
    if costs.size == 0:
        raise ValueError("expected_cost needs at least one run, got an empty frame")
    ok = solved(results)
    clusters = clusters_of(results)
    low_s, high_s = mean_interval(costs, confidence, seed, clusters)
    s_low, s_high = success_interval(ok, confidence, clusters)
    expected_s = float(costs.mean())
    failures = int((~ok).sum())
    return {
        "n_runs": int(costs.size),
        "n_failures": failures,
        "failure_rate": failures / costs.size,
        "mean_time_s": float(run_costs_s(results, 0.0).mean()),
        "failure_cost_s": float(failure_cost_s),
        "expected_s_per_die": expected_s,
        "expected_s_low": low_s,
        "expected_s_high": high_s,
        "expected_au_per_die": expected_s / SECONDS_PER_AU,
        "expected_au_low": low_s / SECONDS_PER_AU,
        "expected_au_high": high_s / SECONDS_PER_AU,
        "success_low": s_low,
        "success_high": s_high,
    }


def cost_table(
    results: pd.DataFrame,
    failure_cost_s: float = DEFAULT_FAILURE_COST_S,
    confidence: float = 0.95,
    seed: int = 0,
) -> pd.DataFrame:
    """:func:`expected_cost` per ``(algorithm, regime)``, in the paper's order.

    Args:
        results: the benchmark's results frame (``algorithm, regime, time_s,
            success``, optional ``error``).
        failure_cost_s: seconds per failed run (a float, or :func:`fallback_cost_s`).

    Returns:
        Frame with :data:`COST_COLUMNS`.
    """
    for column in ("algorithm", "regime"):
        if column not in results.columns:
            raise ValueError(f"results frame lacks column {column!r}; got {list(results.columns)}")
    rows = [
        {"algorithm": algorithm, "regime": regime,
         **expected_cost(group, failure_cost_s, confidence, seed)}
        for (algorithm, regime), group in results.groupby(["algorithm", "regime"])
    ]
    table = pd.DataFrame(rows, columns=COST_COLUMNS)
    rank_a = {n: i for i, n in enumerate(order_algorithms(table["algorithm"]))}
    rank_r = {n: i for i, n in enumerate(order_regimes(table["regime"]))}
    table = table.sort_values(
        ["algorithm", "regime"],
        key=lambda col: col.map(rank_a if col.name == "algorithm" else rank_r),
    )
    return table.reset_index(drop=True)


def fallback_cost_s(
    results: pd.DataFrame, regime: str, algorithm: str = "ref_coarse_fine"
) -> float:
    """Mean ``time_s`` of ``algorithm``'s runs in ``regime``: the cost of an automatic fallback.

    Raises:
        ValueError: ``results`` holds no such runs.
    """
    rows = results[(results["algorithm"] == algorithm) & (results["regime"] == regime)]
    if rows.empty:
        raise ValueError(
            f"no {algorithm!r} runs in regime {regime!r} to price a fallback; "
            "benchmark it alongside, or give failure_cost_s in seconds"
        )
    return float(pd.to_numeric(rows["time_s"], errors="coerce").mean())


def min_success_constraint(
    results: pd.DataFrame, min_success: float, confidence: float = 0.95
) -> float:
    """``min_success`` minus the success rate's lower bound (``--min-success P``).

    Optuna's ``constraints_func`` convention: a value <= 0 is feasible, so a
    config is infeasible when its success lower bound falls below ``min_success``.
    The bound is exact on the scans' effective sample size, so no finite number of
    successes reaches 1 (an all-success group is feasible only below its bound).

    Args:
        results: one group's rows (``success``, optional ``error``).
        min_success: the required lower bound, a fraction in ``[0, 1]``.
    """
    if not (math.isfinite(min_success) and 0.0 <= min_success <= 1.0):
        raise ValueError(f"min_success={min_success!r}; expected a fraction in [0, 1]")
    if len(results) == 0:
        raise ValueError("min_success_constraint needs at least one run, got an empty frame")
    low, _ = success_interval(solved(results), confidence, clusters_of(results))
    return float(min_success - low)


def meets_min_success(results: pd.DataFrame, min_success: float, **kwargs: Any) -> bool:
    """True when the success lower bound is at least ``min_success``."""
    return min_success_constraint(results, min_success, **kwargs) <= 0.0
