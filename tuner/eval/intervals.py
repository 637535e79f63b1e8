"""Intervals that mean what they say: success rates right at 0 % and 100 %, costs resampling scans.

Runs are not independent: the nine windows of one scan share one die (its
landscape, its ripple, its dark floor) and the seeds of one window share the
window. A *cluster* is therefore a scan (``dataset``); :func:`clusters_of`
falls back to the window (``scenario_id``) when the runs come from one scan
only, and to the single run when neither column exists.

Success rate: exact Clopper-Pearson, computed on an effective sample size.
Exact rather than Wilson because its coverage is never below the nominal level
(Wilson's dips below it near 0 % and 100 %, where a production gate reads it),
and at ``k = n`` its lower bound is the closed form ``(alpha / 2) ** (1 / n)``
(about 95 % at 72/72), never the ``[100, 100]`` of a percentile bootstrap.
Clustering enters through Kish's design effect ``deff = v_cluster / v_binomial``:
``v_cluster`` is the cluster-robust (ratio-estimator) variance of the rate,
``G / (G - 1) * sum_g (k_g - p m_g)^2 / n^2`` over the ``G`` clusters of ``m_g``
runs with ``k_g`` successes, and ``v_binomial = p (1 - p) / n``. The effective
sample size ``n / deff`` is clipped to ``[G, n]``: never more evidence than
runs, never less than one run per scan. At 0 % and 100 % both variances are
zero and the design effect cannot be estimated from the data; there ``n`` is
used (the exact bound already widens with ``1 / n``). The counts ``p n_eff``
and ``n_eff`` enter the Beta quantiles of the exact interval (``scipy.stats.beta``),
which equal ``scipy.stats.binomtest(k, n).proportion_ci(method="exact")`` at
whole counts.

Means (mean time, expected seconds per die, a paired difference): a seeded
percentile bootstrap of the mean that resamples whole clusters with their runs
(``scipy.stats.bootstrap`` over the clusters' sums and run counts, ``paired``,
statistic ``sum of sums / sum of counts``). With one cluster per run it is
the ordinary bootstrap of the mean.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats

#: Columns that name a run's cluster, coarsest first (:func:`clusters_of`).
CLUSTER_COLUMNS = ("dataset", "scenario_id")
#: Bootstrap resamples of :func:`mean_interval` (scipy's default).
N_RESAMPLES = 9999


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence={confidence!r}; expected a value in (0, 1)")


def cluster_column(results: pd.DataFrame) -> str | None:
    """The column :func:`clusters_of` groups by: the coarsest with two or more values.

    Args:
        results: runs with optional ``dataset`` and ``scenario_id`` columns.

    Returns:
        ``"dataset"``, ``"scenario_id"``, or None (every run its own cluster).
    """
    for column in CLUSTER_COLUMNS:
        if column in results.columns and results[column].nunique(dropna=False) >= 2:
            return column
    return None


def clusters_of(results: pd.DataFrame) -> np.ndarray:
    """Each run's cluster label: its scan, else its window, else the run itself.

    Args:
        results: runs (one row each).

    Returns:
        ``(n,)`` labels as strings; equal labels share a cluster.
    """
    column = cluster_column(results)
    if column is None:
        return np.arange(len(results)).astype(str)
    return results[column].astype(str).to_numpy()


def _labels(clusters: np.ndarray | None, size: int) -> np.ndarray:
    if clusters is None:
        return np.arange(size)
    labels = np.asarray(clusters).ravel()
    if labels.size != size:
        raise ValueError(f"clusters has {labels.size} labels for {size} runs; expected one per run")
    return labels


def _cluster_sums(values: np.ndarray, clusters: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Per-cluster sums of ``values`` and run counts, clusters in sorted label order."""
    _, index = np.unique(_labels(clusters, values.size), return_inverse=True)
    sums = np.bincount(index, weights=values)
    counts = np.bincount(index).astype(float)
    return sums, counts


def effective_sample_size(success: np.ndarray, clusters: np.ndarray | None = None) -> float:
    """Runs divided by Kish's design effect, clipped to ``[clusters, runs]``.

    Args:
        success: ``(n,)`` booleans, one per run.
        clusters: ``(n,)`` cluster labels (None: every run its own cluster).

    Returns:
        The effective number of independent runs (``n`` at 0 % and 100 %).
    """
    outcome = np.asarray(success, dtype=float).ravel()
    n = outcome.size
    if n == 0:
        raise ValueError("effective_sample_size needs at least one run, got an empty array")
    k_g, m_g = _cluster_sums(outcome, clusters)
    n_clusters = k_g.size
    rate = float(outcome.mean())
    if n_clusters in (1, n) or rate in (0.0, 1.0):
        return float(n)
    v_cluster = n_clusters / (n_clusters - 1) * float(np.sum((k_g - rate * m_g) ** 2)) / n**2
    v_binomial = rate * (1.0 - rate) / n
    return float(np.clip(n * v_binomial / v_cluster, n_clusters, n)) if v_cluster > 0 else float(n)


def exact_interval(successes: float, runs: float, confidence: float = 0.95) -> tuple[float, float]:
    """Clopper-Pearson interval of ``successes`` out of ``runs`` (counts may be fractional).

    Args:
        successes: successes, ``0 <= successes <= runs``.
        runs: trials, ``> 0``.
        confidence: level in ``(0, 1)``.

    Returns:
        ``(low, high)`` as fractions in ``[0, 1]``.
    """
    _check_confidence(confidence)
    if not (runs > 0 and 0.0 <= successes <= runs):
        raise ValueError(f"got {successes=} of {runs=}; expected 0 <= successes <= runs, runs > 0")
    alpha = 1.0 - confidence
    low = 0.0 if successes == 0 else float(stats.beta.ppf(alpha / 2, successes,
                                                          runs - successes + 1))
    high = 1.0 if successes == runs else float(stats.beta.ppf(1 - alpha / 2, successes + 1,
                                                              runs - successes))
    return low, high


def success_interval(
    success: np.ndarray, confidence: float = 0.95, clusters: np.ndarray | None = None
) -> tuple[float, float]:
    """Exact interval of a success rate on the clusters' effective sample size.

    Args:
        success: ``(n,)`` booleans, one per run.
        confidence: level in ``(0, 1)``.
        clusters: ``(n,)`` cluster labels (:func:`clusters_of`); None: independent runs.

    Returns:
        ``(low, high)`` fractions; below 1 at 100 % and above 0 at 0 %.
    """
    outcome = np.asarray(success, dtype=bool).ravel()
    if outcome.size == 0:
        raise ValueError("success_interval needs at least one run, got an empty array")
    n_eff = effective_sample_size(outcome, clusters)
    return exact_interval(float(outcome.mean()) * n_eff, n_eff, confidence)


def _ratio_of_sums(sums: np.ndarray, counts: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.sum(sums, axis=axis) / np.sum(counts, axis=axis)


def mean_interval(
    values: np.ndarray,
    confidence: float = 0.95,
    seed: int = 0,
    clusters: np.ndarray | None = None,
) -> tuple[float, float]:
    """Seeded percentile-bootstrap interval of the mean, resampling whole clusters.

    Args:
        values: ``(n,)`` numbers, one per run (booleans count as 0/1).
        confidence: level in ``(0, 1)``.
        seed: seed of the resampling.
        clusters: ``(n,)`` cluster labels (:func:`clusters_of`); None: independent runs.

    Returns:
        ``(low, high)``; ``(mean, mean)`` when every value is equal or there is
        one cluster only (nothing to resample).
    """
    data = np.asarray(values, dtype=float).ravel()
    if data.size == 0:
        raise ValueError("mean_interval needs at least one value, got an empty array")
    _check_confidence(confidence)
    mean = float(data.mean())
    sums, counts = _cluster_sums(data, clusters)
    if np.all(data == data[0]) or sums.size < 2:
        return mean, mean
    result = stats.bootstrap(
        (sums, counts), _ratio_of_sums, paired=True, vectorized=True,
        confidence_level=confidence, n_resamples=N_RESAMPLES, method="percentile",
        rng=np.random.default_rng(seed),
    )
    low, high = float(result.confidence_interval.low), float(result.confidence_interval.high)
    if not (math.isfinite(low) and math.isfinite(high)):
        return mean, mean
    return low, high


def describe(results: pd.DataFrame) -> str:
    """How the intervals of ``results`` cluster, e.g. ``"8 scans"`` (for tables and provenance)."""
    column = cluster_column(results)
    count = len(results) if column is None else int(results[column].nunique(dropna=False))
    noun = {"dataset": "scans", "scenario_id": "windows", None: "runs"}[column]
    return f"{count} {noun}"
