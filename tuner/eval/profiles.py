"""Data profiles (paper Eq. 6), the tuner's score and the summary table.

Intervals live in :mod:`tuner.eval.intervals` (re-exported here).

The paper-layout markdown tables live in :mod:`tuner.report.tables`.

The input everywhere is the benchmark's results frame: one row per aligner x regime
x scenario x seed with the columns of the design contract (``algorithm, regime,
scenario_id, seed, steps, time_s, time_au, accuracy, success, error, ...``).

A *problem* is one ``(scenario_id, seed)`` pair of a regime; ``|P|`` is the number of
distinct problems that regime holds over all algorithms, so an algorithm with a
missing row for a problem counts it as unsolved. A run *solves* its problem when
``success`` is true and ``error`` is empty (an empty string or NaN); a run with an
error is unsolved, is left out of the mean steps, time and accuracy, and counts as
a failure in the success rate.

Data profile (Eq. 6), for each regime and algorithm ``s``::

    rho_s(k) = |{p in P : n_{s,p} <= k}| / |P|

where ``n_{s,p}`` is the run's steps (or time) when it solved ``p`` and ``+inf`` otherwise.

Score (the tuner's objective): the normalised area under the *time* data profile on
a logarithmic time axis between a lower bound ``low`` and an upper bound ``high``
(both in a.u., per regime)::

    score = 1 / ln(high / low) * integral_{low}^{high} rho(t) d ln t
          = mean over p of  solved_p * clip(ln(high / max(t_p, low)) / ln(high / low), 0, 1)

An unsolved problem scores 0, a problem solved at or below ``low`` scores 1 and one
solved at or above ``high`` scores 0; 1.0 means every problem solved instantly. The
log axis makes halving a time worth the same anywhere in ``[low, high]``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Literal

import numpy as np
import pandas as pd

from algorithms.base import REGISTRY
from tuner.eval.intervals import clusters_of, mean_interval, success_interval  # noqa: F401
from tuner.eval.regimes import REGIMES, Regime

ProfileBy = Literal["steps", "time_s", "time_au"]

#: The paper's seven aligners in the order of its Tables 2-5 (declared on the classes).
PAPER_ORDER: tuple[str, ...] = tuple(sorted(
    (name for name, cls in REGISTRY.items() if cls.paper_order is not None),
    key=lambda name: REGISTRY[name].paper_order,
))
#: Regime column order of the paper's tables.
REGIME_ORDER: tuple[str, ...] = tuple(REGIMES)

#: Per-regime ``(low, high)`` time bounds of the score, in a.u. The paper's Table 3
#: mean times lie inside them, Ref-Coarse near the top.
DEFAULT_SCORE_BOUNDS_AU: dict[str, tuple[float, float]] = {
    "HS-H": (0.5, 50.0),
    "HS-NH": (0.25, 25.0),
    "LS-H": (5.0, 500.0),
    "LS-NH": (2.5, 250.0),
    # Beyond the paper: an approach costs between NH and H, so the H bounds.
    "HS-A": (0.5, 50.0),
    "LS-A": (5.0, 500.0),
}

#: The move the bounds of a user's own regime are scaled by (V): a typical fine step.
_BOUNDS_MOVE_V = 10.0


def regime_score_bounds_au(regime: Regime) -> tuple[float, float]:
    """The score bounds of ``regime``: its own entry, else scaled from the paper's.

    A regime from a file gets the bounds of the HS regime of its hysteresis kind,
    scaled by what a :data:`_BOUNDS_MOVE_V` move costs under it against under HS
    (both in a.u.), so the score keeps its meaning on a faster or slower card.
    """
    if regime.name in DEFAULT_SCORE_BOUNDS_AU:
        return DEFAULT_SCORE_BOUNDS_AU[regime.name]
    base = REGIMES["HS-NH" if regime.hysteresis == "compensated" else "HS-H"]
    low, high = DEFAULT_SCORE_BOUNDS_AU[base.name]
    scale = _move_au(regime) / _move_au(base)
    return (low * scale, high * scale)


def _move_au(regime: Regime) -> float:
    """A.u. of one :data:`_BOUNDS_MOVE_V` move with its settle under ``regime``."""
    return (_BOUNDS_MOVE_V / regime.slew_v_per_s + regime.settle_s) / regime.au_s


_PROBLEM = ["scenario_id", "seed"]
_REQUIRED = ("algorithm", "regime", "scenario_id", "seed", "success")


def display_name(algorithm: str) -> str:
    """The aligner's :attr:`~algorithms.base.Aligner.display_name` (any other name as is)."""
    return REGISTRY[algorithm].display_name if algorithm in set(REGISTRY) else algorithm


def order_algorithms(names: Iterable[str]) -> list[str]:
    """Distinct names in the paper's order, any others after it alphabetically."""
    unique = set(names)
    known = [n for n in PAPER_ORDER if n in unique]
    return known + sorted(unique - set(PAPER_ORDER))


def order_regimes(names: Iterable[str]) -> list[str]:
    """Distinct regime names in the order of :data:`REGIME_ORDER`, others after."""
    unique = set(names)
    known = [n for n in REGIME_ORDER if n in unique]
    return known + sorted(unique - set(REGIME_ORDER))


# ----------------------------------------------------------------------------- run status


def _check_columns(results: pd.DataFrame, extra: Sequence[str] = ()) -> None:
    missing = [c for c in (*_REQUIRED, *extra) if c not in results.columns]
    if missing:
        raise ValueError(
            f"results frame lacks columns {missing}; got {list(results.columns)}"
        )


def _as_bool(values: pd.Series) -> np.ndarray:
    """Booleans from a bool column or one read back from CSV as text."""
    if values.dtype == bool:
        return values.to_numpy()
    text = values.astype(str).str.strip().str.lower()
    return text.isin(("true", "1", "1.0", "yes")).to_numpy()


def errored(results: pd.DataFrame) -> np.ndarray:
    """True for rows whose ``error`` holds text (absent column: no errors)."""
    if "error" not in results.columns:
        return np.zeros(len(results), dtype=bool)
    error = results["error"]
    return (error.notna() & (error.astype(str).str.strip() != "")).to_numpy()


def solved(results: pd.DataFrame) -> np.ndarray:
    """True for rows that succeeded without an error."""
    return _as_bool(results["success"]) & ~errored(results)


def lit_runs(results: pd.DataFrame) -> pd.DataFrame:
    """The runs on lit windows (``window_class``; a frame without it, or without any
    lit window, is returned whole)."""
    if "window_class" not in results.columns:
        return results
    lit = results[results["window_class"].astype(str) == "lit"]
    return lit if len(lit) else results


def problem_counts(results: pd.DataFrame) -> pd.Series:
    """``|P|`` per regime: distinct ``(scenario_id, seed)`` pairs over all algorithms."""
    return results.drop_duplicates(["regime", *_PROBLEM]).groupby("regime").size()


def solved_budgets(
    results: pd.DataFrame, by: str
) -> dict[tuple[str, str], np.ndarray]:
    """Sorted budgets of the solved runs per ``(regime, algorithm)``.

    A problem with several rows keeps its best run; unsolved problems are left
    out, so ``len`` of each array is that algorithm's number of solved problems.
    """
    budget = results[by].to_numpy(dtype=float)
    frame = results.assign(_budget=np.where(solved(results), budget, np.inf))
    frame = frame.sort_values("_budget").drop_duplicates(["regime", "algorithm", *_PROBLEM])
    out: dict[tuple[str, str], np.ndarray] = {}
    for (regime, algorithm), group in frame.groupby(["regime", "algorithm"]):
        values = group["_budget"].to_numpy()
        out[(regime, algorithm)] = np.sort(values[np.isfinite(values)])
    return out


# ----------------------------------------------------------------------------- data profile


def _default_grid(
    budgets: Mapping[tuple[str, str], np.ndarray], regime: str, grid: Any
) -> np.ndarray:
    values = np.concatenate(
        [v for (r, _), v in budgets.items() if r == regime] + [np.zeros(0)]
    )
    if grid is None:
        return np.unique(values)
    positive = values[values > 0]
    if len(positive) == 0:
        return np.unique(values)
    return np.geomspace(positive.min(), positive.max(), int(grid))


def data_profile(
    results: pd.DataFrame,
    by: ProfileBy = "steps",
    grid: Sequence[float] | np.ndarray | int | None = None,
) -> pd.DataFrame:
    """The data profile rho_s(k) of Eq. 6 for every regime and algorithm.

    Args:
        results: the benchmark's results frame.
        by: the budget: ``"steps"`` (measurements), ``"time_s"`` (seconds) or
            ``"time_au"`` (a.u.).
        grid: budgets at which to evaluate the profile. ``None``: every distinct
            budget at which some algorithm of the regime solved a problem (the
            exact step function); an ``int`` n: n log-spaced budgets between the
            smallest and largest of those; a sequence: those budgets.

    Returns:
        Tidy frame with columns ``regime, algorithm, budget, fraction``
        (fraction of the regime's problems solved within ``budget``, 0-1).
    """
    if by not in ("steps", "time_s", "time_au"):
        raise ValueError(f"by={by!r}; expected 'steps', 'time_s' or 'time_au'")
    _check_columns(results, (by,))
    n_problems = problem_counts(results)
    budgets = solved_budgets(results, by)
    explicit = grid is not None and not isinstance(grid, (int, np.integer))
    rows: list[pd.DataFrame] = []
    for regime in order_regimes(results["regime"]):
        points = (
            np.sort(np.asarray(grid, dtype=float))
            if explicit
            else _default_grid(budgets, regime, grid)
        )
        algorithms = results.loc[results["regime"] == regime, "algorithm"]
        for algorithm in order_algorithms(algorithms):
            values = budgets.get((regime, algorithm), np.zeros(0))
            count = np.searchsorted(values, points, side="right")
            rows.append(
                pd.DataFrame(
                    {
                        "regime": regime,
                        "algorithm": algorithm,
                        "budget": points,
                        "fraction": count / n_problems[regime],
                    }
                )
            )
    columns = ["regime", "algorithm", "budget", "fraction"]
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=columns)


# ----------------------------------------------------------------------------- score


def check_bounds(low_au: float, high_au: float) -> None:
    """Raise ValueError unless ``0 < low_au < high_au`` (finite)."""
    if not (math.isfinite(low_au) and math.isfinite(high_au)):
        raise ValueError(
            f"score bounds must be finite, got ({low_au=}, {high_au=})"
        )
    if low_au <= 0 or high_au <= low_au:
        raise ValueError(
            f"score bounds must satisfy 0 < low < high, got ({low_au=}, {high_au=})"
        )


def score_runs(
    time_au: np.ndarray, solved_mask: np.ndarray, low_au: float, high_au: float
) -> float:
    """Normalised log-time area under the time data profile of one set of problems.

    Args:
        time_au: ``(n,)`` alignment time of each problem's run in a.u. (ignored,
            may be NaN, where the problem is unsolved).
        solved_mask: ``(n,)`` True where the run solved its problem.
        low_au: time in a.u. at or below which a solved problem scores 1.
        high_au: time in a.u. at or above which a solved problem scores 0.

    Returns:
        The score in ``[0, 1]``: mean of the per-problem scores (see module docs).

    Raises:
        ValueError: bad bounds, mismatched shapes, or no problems.
    """
    check_bounds(low_au, high_au)
    times = np.asarray(time_au, dtype=float).ravel()
    mask = np.asarray(solved_mask, dtype=bool).ravel()
    if times.shape != mask.shape or times.size == 0:
        raise ValueError(
            f"time_au and solved need the same non-zero length, got {times.size} and {mask.size}"
        )
    with np.errstate(invalid="ignore"):
        safe = np.where(mask & np.isfinite(times), np.maximum(times, low_au), high_au)
    per_problem = np.clip(np.log(high_au / safe) / math.log(high_au / low_au), 0.0, 1.0)
    return float(np.mean(np.where(mask, per_problem, 0.0)))


def _resolve_bounds(
    bounds_au: Mapping[str, tuple[float, float]] | None,
) -> Mapping[str, tuple[float, float]]:
    bounds = DEFAULT_SCORE_BOUNDS_AU if bounds_au is None else bounds_au
    for low, high in bounds.values():
        check_bounds(float(low), float(high))
    return bounds


def _score_frame(
    results: pd.DataFrame, bounds: Mapping[str, tuple[float, float]], strict: bool
) -> pd.DataFrame:
    n_problems = problem_counts(results)
    frame = results.assign(_solved=solved(results))
    rows = []
    for (regime, algorithm), group in frame.groupby(["regime", "algorithm"]):
        if regime not in bounds:
            if strict:
                raise ValueError(
                    f"no score bounds for regime {regime!r}; expected one of {sorted(bounds)}"
                )
            continue
        low, high = bounds[regime]
        group = group.sort_values("_solved", ascending=False).drop_duplicates(_PROBLEM)
        missing = int(n_problems[regime]) - len(group)
        times = np.concatenate([group["time_au"].to_numpy(float), np.full(missing, np.nan)])
        mask = np.concatenate([group["_solved"].to_numpy(bool), np.zeros(missing, bool)])
        rows.append(
            {
                "regime": regime,
                "algorithm": algorithm,
                "n_problems": int(n_problems[regime]),
                "low_au": float(low),
                "high_au": float(high),
                "score": score_runs(times, mask, float(low), float(high)),
            }
        )
    columns = ["regime", "algorithm", "n_problems", "low_au", "high_au", "score"]
    return pd.DataFrame(rows, columns=columns)


def profile_score(
    results: pd.DataFrame,
    bounds_au: Mapping[str, tuple[float, float]] | None = None,
    strict: bool = True,
) -> pd.DataFrame:
    """The score of every ``(regime, algorithm)``.

    Args:
        results: the benchmark's results frame (needs ``time_au``).
        bounds_au: ``{regime: (low_au, high_au)}``; default
            :data:`DEFAULT_SCORE_BOUNDS_AU`.

    Returns:
        Frame with columns ``regime, algorithm, n_problems, low_au, high_au, score``.

        strict: False leaves out the regimes without bounds instead of raising.

    Raises:
        ValueError: a bound with ``low <= 0`` or ``high <= low``, or (``strict``) a
            regime of ``results`` without bounds.
    """
    _check_columns(results, ("time_au",))
    return _score_frame(results, _resolve_bounds(bounds_au), strict)


# ----------------------------------------------------------------------------- summary


def _summarise_group(group: pd.DataFrame) -> dict[str, float]:
    bad = errored(group)
    ok = group[~bad]
    success = solved(group)
    time_au = ok["time_au"].astype(float)
    time_s = ok["time_s"].astype(float)
    low, high = success_interval(success, clusters=clusters_of(group))
    return {
        "n_runs": len(group),
        "n_errors": int(bad.sum()),
        "mean_steps": float(ok["steps"].astype(float).mean()),
        "mean_time_au": float(time_au.mean()),
        "mean_time_s": float(time_s.mean()),
        "median_time_au": float(time_au.median()),
        "median_time_s": float(time_s.median()),
        "mean_accuracy_pct": 100.0 * float(ok["accuracy"].astype(float).mean()),
        "success_pct": 100.0 * float(success.mean()),
        "success_low_pct": 100.0 * low,
        "success_high_pct": 100.0 * high,
    }


def summary_table(
    results: pd.DataFrame,
    bounds_au: Mapping[str, tuple[float, float]] | None = None,
) -> pd.DataFrame:
    """One row per ``(algorithm, regime)``: the paper's Tables 2-5 figures and the score.

    Means and medians are over the runs without an error; the success rate counts
    every run (an errored run is a failure), its interval is exact with the scan as
    the cluster (:func:`tuner.eval.intervals.success_interval`). ``score`` is NaN for
    a regime without bounds. With a ``window_class`` column, only the lit windows' runs
    count (:func:`lit_runs`; dark windows are scored by their verdict in
    :mod:`tuner.eval.cost`).

    Args:
        results: the benchmark's results frame.
        bounds_au: score bounds per regime in a.u.; default
            :data:`DEFAULT_SCORE_BOUNDS_AU`.

    Returns:
        Frame with columns ``algorithm, regime, n_runs, n_errors, mean_steps,
        mean_time_au, mean_time_s, median_time_au, median_time_s,
        mean_accuracy_pct, success_pct, success_low_pct, success_high_pct, score``,
        algorithms in the paper's order, then regimes in table order.
    """
    _check_columns(results, ("steps", "time_s", "time_au", "accuracy"))
    results = lit_runs(results)
    rows = [
        {"algorithm": algorithm, "regime": regime, **_summarise_group(group)}
        for (algorithm, regime), group in results.groupby(["algorithm", "regime"])
    ]
    summary = pd.DataFrame(rows)
    scores = profile_score(results, bounds_au, strict=False)
    summary = summary.merge(
        scores[["algorithm", "regime", "score"]], on=["algorithm", "regime"], how="left"
    )
    rank_a = {n: i for i, n in enumerate(order_algorithms(summary["algorithm"]))}
    rank_r = {n: i for i, n in enumerate(order_regimes(summary["regime"]))}
    summary = summary.sort_values(
        ["algorithm", "regime"],
        key=lambda col: col.map(rank_a if col.name == "algorithm" else rank_r),
    )
    return summary.reset_index(drop=True)
