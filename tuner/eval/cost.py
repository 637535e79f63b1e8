"""The production objective: expected seconds per die, with a bootstrap interval.

A die costs its alignment time; a failed alignment costs its own time plus what
the failure costs the line, which depends on whether the aligner noticed it
(its verdict, :mod:`algorithms.verdict`):

- a *detected* failure (verdict ``suspect`` or ``no_light`` on a failed run) costs
  a failure cost ``C`` (default :data:`DEFAULT_FAILURE_COST_S` = 60 s of operator
  intervention: the paper's "manual intervention");
- an *undetected* failure (verdict ``ok`` on a failed run) is measured as a
  misaligned die: an escape cost ``E`` (default :data:`DEFAULT_ESCAPE_COST_S` = 600 s)::

    cost_i = time_s_i + C * detected_i + E * undetected_i
    expected seconds per die = mean_i cost_i

Windows are judged by their ground-truth class (``window_class``,
:mod:`tuner.eval.windows`): on a ``lit`` window a run fails when
:func:`tuner.eval.profiles.solved` is false; on a ``dark`` window (no light to
align on) a run is right when its verdict is ``no_light`` (it costs its search
time) and fails otherwise; ``ambiguous`` windows are counted but neither scored
nor priced. The success rate is over lit windows only, the mean cost over lit and
dark ones. A frame without ``window_class`` is all lit; one without ``verdict``
(older results) prices every failure as detected, as before verdicts existed;
the kernel (:mod:`tuner.eval.runs`) writes ``ok`` for a run whose aligner gave
no verdict, so its failures count as undetected.

The mean runs over every scored run of an ``(algorithm, regime)`` group (one run
is one die). :func:`tuner.eval.profiles.solved` is false when success is false
or ``error`` holds text. An errored run is a failure (a detected one: its verdict
is ``suspect``, reason ``error``), as in :func:`tuner.eval.profiles.summary_table`
(so on lit windows ``failure_rate = 1 - success_pct / 100`` there, exactly);
unlike that table's mean time, which leaves errored runs out,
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
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from tuner.eval.intervals import clusters_of, mean_interval, success_interval
from tuner.eval.profiles import order_algorithms, order_regimes, solved
from tuner.eval.regimes import SECONDS_PER_AU

#: Failure cost in seconds: one operator intervention per detected failed die.
DEFAULT_FAILURE_COST_S = 60.0
#: Escape cost in seconds: a failed die the aligner called ``ok`` is measured misaligned.
DEFAULT_ESCAPE_COST_S = 600.0

COST_COLUMNS = [
    "algorithm", "regime", "n_runs", "n_failures", "failure_rate", "mean_time_s",
    "failure_cost_s", "expected_s_per_die", "expected_s_low", "expected_s_high",
    "expected_au_per_die", "expected_au_low", "expected_au_high",
    "success_low", "success_high",
    "escape_cost_s", "n_detected", "n_undetected", "n_lit", "n_dark", "n_ambiguous",
    "success_rate",
]


def _check_cost(failure_cost_s: float, name: str = "failure_cost_s") -> None:
    if not (math.isfinite(failure_cost_s) and failure_cost_s >= 0.0):
        raise ValueError(f"{name}={failure_cost_s!r}; expected a finite number >= 0 s")


@dataclass(frozen=True)
class RunStatus:
    """Each run of a results frame classified for scoring (boolean arrays, one per row).

    Attributes:
        lit, dark, ambiguous: the window's ground-truth class (:attr:`scored`: lit
            or dark, the runs success and cost are computed on).
        right: handled right: solved on a lit window, ``no_light`` on a dark one.
        detected: a scored run that failed with a verdict other than ``ok``.
        undetected: a scored run that failed with the verdict ``ok``.
    """

    lit: np.ndarray
    dark: np.ndarray
    ambiguous: np.ndarray
    right: np.ndarray
    detected: np.ndarray
    undetected: np.ndarray

    @property
    def scored(self) -> np.ndarray:
        """Lit or dark: the runs that are scored and priced."""
        return self.lit | self.dark


def run_status(results: pd.DataFrame) -> RunStatus:
    """The scoring rule of the module docstring applied to every row of ``results``."""
    n = len(results)
    window = (results["window_class"].astype(str).to_numpy() if "window_class" in results.columns
              else np.full(n, "lit"))
    lit, dark = window == "lit", window == "dark"
    if "verdict" in results.columns:
        verdict = results["verdict"].astype(str).to_numpy()
    else:  # no verdicts recorded: every failure priced as detected
        verdict = np.full(n, "suspect")
    right = np.where(dark, verdict == "no_light", solved(results))
    failed = (lit | dark) & ~right
    return RunStatus(lit, dark, ~(lit | dark), right & (lit | dark),
                     failed & (verdict != "ok"), failed & (verdict == "ok"))


def _time_s(results: pd.DataFrame) -> np.ndarray:
    missing = [c for c in ("time_s", "success") if c not in results.columns]
    if missing:
        raise ValueError(f"results frame lacks columns {missing}; got {list(results.columns)}")
    time_s = pd.to_numeric(results["time_s"], errors="coerce").to_numpy(float)
    return np.where(np.isfinite(time_s), time_s, 0.0)


def priced_costs_s(
    results: pd.DataFrame,
    failure_cost_s: float = DEFAULT_FAILURE_COST_S,
    escape_cost_s: float = DEFAULT_ESCAPE_COST_S,
) -> np.ndarray:
    """Every run's cost in seconds, one per row (an ambiguous window's run: its time).

    Its ``time_s`` (NaN as 0), plus ``failure_cost_s`` for a detected failure or
    ``escape_cost_s`` for an undetected one (see the module docstring).

    Args:
        results: rows with ``time_s``, ``success``, optionally ``error``, ``verdict``
            and ``window_class``.
        failure_cost_s: seconds charged per detected failure (>= 0).
        escape_cost_s: seconds charged per undetected failure (>= 0).
    """
    _check_cost(failure_cost_s)
    _check_cost(escape_cost_s, "escape_cost_s")
    time_s = _time_s(results)
    status = run_status(results)
    return (time_s + failure_cost_s * status.detected.astype(float)
            + escape_cost_s * status.undetected.astype(float))


def run_costs_s(
    results: pd.DataFrame,
    failure_cost_s: float = DEFAULT_FAILURE_COST_S,
    escape_cost_s: float = DEFAULT_ESCAPE_COST_S,
) -> np.ndarray:
    """:func:`priced_costs_s` of the scored runs only (ambiguous windows left out)."""
    costs = priced_costs_s(results, failure_cost_s, escape_cost_s)
    return costs[run_status(results).scored]


def expected_cost(
    results: pd.DataFrame,
    failure_cost_s: float = DEFAULT_FAILURE_COST_S,
    confidence: float = 0.95,
    seed: int = 0,
    escape_cost_s: float = DEFAULT_ESCAPE_COST_S,
) -> dict[str, float]:
    """Expected seconds (and a.u.) per die of one group of runs, with its interval.

    Args:
        results: one group's rows (``time_s``, ``success``, optional ``error``,
            ``verdict``, ``window_class``).
        failure_cost_s: seconds per detected failure.
        confidence: interval level.
        seed: seed of the cost interval's bootstrap (the success interval is exact).
        escape_cost_s: seconds per undetected failure.

    Returns:
        ``n_runs, n_failures, failure_rate, mean_time_s, failure_cost_s,
        expected_s_per_die, expected_s_low, expected_s_high`` and the same three
        in a.u., ``success_low, success_high`` (the success-rate interval on lit
        windows, 0-1), then ``escape_cost_s, n_detected, n_undetected, n_lit,
        n_dark, n_ambiguous`` and ``success_rate`` (on lit windows; NaN without
        any). ``n_runs`` counts the scored (lit and dark) runs.
    """
    costs = run_costs_s(results, failure_cost_s, escape_cost_s)
    if costs.size == 0:
        raise ValueError("expected_cost needs at least one lit or dark run, got none")
    status = run_status(results)
    clusters = clusters_of(results)
    lit_ok = status.right[status.lit]
    low_s, high_s = mean_interval(costs, confidence, seed, clusters[status.scored])
    s_low, s_high = (success_interval(lit_ok, confidence, clusters[status.lit]) if lit_ok.size
                     else (math.nan, math.nan))
    expected_s = float(costs.mean())
    failures = int((status.detected | status.undetected).sum())
    return {
        "n_runs": int(costs.size),
        "n_failures": failures,
        "failure_rate": failures / costs.size,
        "mean_time_s": float(_time_s(results)[status.scored].mean()),
        "failure_cost_s": float(failure_cost_s),
        "expected_s_per_die": expected_s,
        "expected_s_low": low_s,
        "expected_s_high": high_s,
        "expected_au_per_die": expected_s / SECONDS_PER_AU,
        "expected_au_low": low_s / SECONDS_PER_AU,
        "expected_au_high": high_s / SECONDS_PER_AU,
        "success_low": s_low,
        "success_high": s_high,
        "escape_cost_s": float(escape_cost_s),
        "n_detected": int(status.detected.sum()),
        "n_undetected": int(status.undetected.sum()),
        "n_lit": int(status.lit.sum()),
        "n_dark": int(status.dark.sum()),
        "n_ambiguous": int(status.ambiguous.sum()),
        "success_rate": float(lit_ok.mean()) if lit_ok.size else math.nan,
    }


def cost_table(
    results: pd.DataFrame,
    failure_cost_s: float = DEFAULT_FAILURE_COST_S,
    confidence: float = 0.95,
    seed: int = 0,
    escape_cost_s: float = DEFAULT_ESCAPE_COST_S,
) -> pd.DataFrame:
    """:func:`expected_cost` per ``(algorithm, regime)``, in the paper's order.

    Args:
        results: the benchmark's results frame (``algorithm, regime, time_s,
            success``, optional ``error``).
        failure_cost_s: seconds per detected failure (a float, or :func:`fallback_cost_s`).
        escape_cost_s: seconds per undetected failure.

    Returns:
        Frame with :data:`COST_COLUMNS`.
    """
    for column in ("algorithm", "regime"):
        if column not in results.columns:
            raise ValueError(f"results frame lacks column {column!r}; got {list(results.columns)}")
    rows = [
        {"algorithm": algorithm, "regime": regime,
         **expected_cost(group, failure_cost_s, confidence, seed, escape_cost_s)}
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
        results: one group's rows (``success``, optional ``error``, ``verdict``,
            ``window_class``); the rate is on lit windows (on dark ones, a
            ``no_light`` verdict, when the group holds no lit window).
        min_success: the required lower bound, a fraction in ``[0, 1]``.
    """
    if not (math.isfinite(min_success) and 0.0 <= min_success <= 1.0):
        raise ValueError(f"min_success={min_success!r}; expected a fraction in [0, 1]")
    if len(results) == 0:
        raise ValueError("min_success_constraint needs at least one run, got an empty frame")
    status = run_status(results)
    mask = status.lit if status.lit.any() else status.scored
    ok = status.right[mask]
    if ok.size == 0:
        raise ValueError("min_success_constraint needs a lit or dark run, got only ambiguous ones")
    low, _ = success_interval(ok, confidence, clusters_of(results)[mask])
    return float(min_success - low)


def meets_min_success(results: pd.DataFrame, min_success: float, **kwargs: Any) -> bool:
    """True when the success lower bound is at least ``min_success``."""
    return min_success_constraint(results, min_success, **kwargs) <= 0.0
