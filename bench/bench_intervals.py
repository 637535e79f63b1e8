"""Old vs new intervals on the paper benchmark: per-run bootstrap vs exact / scan-resampled.

Runs the paper's five cheap aligners (the BO pair takes tens of seconds a run)
on the 72 bundled scenarios (8 scans x 9 windows, compute time excluded, so the
runs are deterministic) and prints, per aligner x regime:

- the success rate with the interval the summary printed before (a percentile
  bootstrap of the 0/1 runs, ``scipy.stats.bootstrap``) and the one it prints now
  (:func:`tuner.eval.intervals.success_interval`: exact Clopper-Pearson on the
  scans' effective sample size, which is shown too);
- the expected seconds per die (60 s failure cost) with a per-run bootstrap and
  with the scan-resampling one (:func:`tuner.eval.intervals.mean_interval`,
  itself ``scipy.stats.bootstrap`` over the scans' sums and counts).

Example::

    python bench/bench_intervals.py > docs/intervals.md
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tuner.eval.cost import DEFAULT_FAILURE_COST_S, run_costs_s  # noqa: E402
from tuner.eval.evaluate import EvaluationSettings, evaluate  # noqa: E402
from tuner.eval.intervals import (  # noqa: E402
    clusters_of,
    effective_sample_size,
    mean_interval,
    success_interval,
)
from tuner.eval.profiles import order_algorithms, order_regimes, solved  # noqa: E402
from tuner.sim.scenarios import build_suite  # noqa: E402

CHEAP = ("ref_coarse", "ref_coarse_fine", "cross", "var_grad", "fix_grad")


def per_run_bootstrap(values: np.ndarray) -> tuple[float, float]:
    """The old interval: a seeded percentile bootstrap of the mean, runs resampled."""
    if np.all(values == values[0]):
        return float(values[0]), float(values[0])
    ci = stats.bootstrap((values,), np.mean, method="percentile",
                         rng=np.random.default_rng(0)).confidence_interval
    return float(ci.low), float(ci.high)


def main() -> None:
    start = time.perf_counter()
    results = evaluate({name: {} for name in CHEAP}, build_suite(),
                       EvaluationSettings(compute="excluded")).results
    print(f"{len(results)} runs in {time.perf_counter() - start:.1f} s "
          f"({results['dataset'].nunique()} scans, {results['scenario_id'].nunique()} windows)\n")
    print("| aligner | regime | success % | old [per-run bootstrap] | new [exact, scans] | n_eff "
          "| expected s/die | per-run bootstrap | scans resampled | width ratio |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for algorithm in order_algorithms(results["algorithm"]):
        for regime in order_regimes(results["regime"]):
            rows = results[(results["algorithm"] == algorithm) & (results["regime"] == regime)]
            ok, clusters = solved(rows), clusters_of(rows)
            old = per_run_bootstrap(ok.astype(float))
            new = success_interval(ok, clusters=clusters)
            costs = run_costs_s(rows, DEFAULT_FAILURE_COST_S)
            run_ci = per_run_bootstrap(costs)
            scan_ci = mean_interval(costs, clusters=clusters)
            run_w, scan_w = run_ci[1] - run_ci[0], scan_ci[1] - scan_ci[0]
            ratio = f"{scan_w / run_w:.2f}" if run_w > 0 else "-"
            print(f"| {algorithm} | {regime} | {100 * ok.mean():.1f} | "
                  f"[{100 * old[0]:.1f}, {100 * old[1]:.1f}] | "
                  f"[{100 * new[0]:.1f}, {100 * new[1]:.1f}] | "
                  f"{effective_sample_size(ok, clusters):.1f} | {costs.mean():.2f} | "
                  f"[{run_ci[0]:.2f}, {run_ci[1]:.2f}] | [{scan_ci[0]:.2f}, {scan_ci[1]:.2f}] | "
                  f"{ratio} |")


if __name__ == "__main__":
    main()
