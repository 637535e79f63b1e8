"""Wall time of the full default benchmark, with a per-aligner breakdown.

The default benchmark is 7 aligners x 72 scenarios x 1 seed, each trace timed
under all 4 regimes. This script runs it twice in the same process:

1. in-process, one aligner at a time (the baseline: one core, and it gives the
   per-aligner breakdown of wall time per run);
2. through the process pool with ``--jobs`` workers (default: all cores), as
   ``aligntune benchmark`` does.

It prints both and their ratio. Run: ``.venv/bin/python bench/bench_benchmark.py``.
"""

from __future__ import annotations

import argparse
import time

import torch

from algorithms import REGISTRY
from tuner.eval.evaluate import EvaluationSettings, default_jobs, evaluate
from tuner.sim.scenarios import build_suite


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=default_jobs())
    args = parser.parse_args()
    torch.set_num_threads(1)
    suite = build_suite()
    settings = EvaluationSettings()
    print(f"suite: {len(suite)} scenarios; regimes: {', '.join(settings.regimes)}")
    print(f"{'aligner':16} {'runs':>5} {'wall s':>8} {'ms/run':>8} {'compute ms/run':>15}")
    serial_s = 0.0
    for name in REGISTRY:
        started = time.perf_counter()
        results = evaluate({name: {}}, suite, settings).results
        wall_s = time.perf_counter() - started
        serial_s += wall_s
        runs = results[results["regime"] == settings.regimes[0]]
        print(
            f"{name:16} {len(runs):5d} {wall_s:8.2f} {1e3 * wall_s / len(runs):8.2f} "
            f"{1e3 * runs['compute_s'].mean():15.2f}"
        )
    print(f"{'in-process total':16} {'':5} {serial_s:8.2f}")
    started = time.perf_counter()
    evaluation = evaluate({name: {} for name in REGISTRY}, suite, settings, jobs=args.jobs)
    pool_s = time.perf_counter() - started
    rows = len(evaluation.results)
    print(f"pool, {args.jobs} workers: {pool_s:.2f} s wall for {rows} rows "
          f"(spawn and imports included)")
    print(f"speed-up over in-process: {serial_s / pool_s:.2f}x  (target: full run <= 120 s)")


if __name__ == "__main__":
    main()
