"""Benchmark: the controller footprint of ``algorithms``: import time, peak memory, one BO run.

Each figure comes from a fresh interpreter (a child process), so nothing is
imported or cached beforehand: the time to ``import algorithms`` (wall and
CPU), then one run of a BO aligner on an analytic Gaussian stage (paper
defaults, torch on one thread) with its median / p90 decision time (CPU time
of each GP fit + acquisition), and the peak resident memory of the process after the run
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``), beside the peak after the
import alone. The controller imports nothing from ``tuner``. Times depend on the
machine and its load: on a shared machine repeat and compare.

Run: ``.venv/bin/python bench/bench_footprint.py [--aligners local_bo,global_bo,cost_aware_bo]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, math, resource, sys, time
wall, cpu = time.perf_counter(), time.process_time()
import algorithms
from algorithms import make_aligner
import_wall_s, import_cpu_s = time.perf_counter() - wall, time.process_time() - cpu
import_rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
import numpy as np
import torch
torch.set_num_threads(1)

class Gaussian:
    bounds_v = (0.0, 120.0)
    def __init__(self):
        self.position_v = (0.0, 0.0)
    def move_to(self, x_v, y_v):
        self.position_v = (x_v, y_v)
    def measure(self):
        x, y = self.position_v
        return 5e-5 * math.exp(-((x - 47.5) ** 2 + (y - 66.2) ** 2) / (2 * 12.0 ** 2))

from algorithms import bayesian, cost_aware_bo
decisions_s = []
def timing(method):
    def timed(*args, **kwargs):
        start = time.process_time()
        result = method(*args, **kwargs)
        decisions_s.append(time.process_time() - start)
        return result
    return timed
bayesian.Surrogate.suggest = timing(bayesian.Surrogate.suggest)
cost_aware_bo.CostAwareBO.choose = timing(cost_aware_bo.CostAwareBO.choose)
wall = time.perf_counter()
trace = make_aligner(sys.argv[1]).run(Gaussian(), seed=0)
run_wall_s = time.perf_counter() - wall
decisions_s = np.asarray(decisions_s)
print(json.dumps({
    "import_wall_s": import_wall_s, "import_cpu_s": import_cpu_s,
    "import_peak_rss_mb": import_rss_kb / 1024,
    "run_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    "run_wall_s": run_wall_s, "steps": trace.steps,
    "decision_median_ms": float(np.median(decisions_s)) * 1e3,
    "decision_p90_ms": float(np.percentile(decisions_s, 90)) * 1e3,
    "tuner_imported": any(m == "tuner" or m.startswith("tuner.") for m in sys.modules),
}))
"""


def measure(aligner: str) -> dict:
    """Run the child for ``aligner`` and return its figures."""
    out = subprocess.run([sys.executable, "-c", CHILD, aligner], capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--aligners", default="local_bo,global_bo,cost_aware_bo")
    args = parser.parse_args()
    print(f"{'aligner':14} {'import s':>9} {'import cpu':>10} {'RSS import MB':>13} "
          f"{'RSS run MB':>10} {'run s':>6} {'steps':>5} {'median ms':>9} {'p90 ms':>7} tuner?")
    for aligner in args.aligners.split(","):
        r = measure(aligner)
        print(f"{aligner:14} {r['import_wall_s']:9.2f} {r['import_cpu_s']:10.2f} "
              f"{r['import_peak_rss_mb']:13.0f} {r['run_peak_rss_mb']:10.0f} "
              f"{r['run_wall_s']:6.2f} {r['steps']:5d} {r['decision_median_ms']:9.2f} "
              f"{r['decision_p90_ms']:7.2f} {r['tuner_imported']}")


if __name__ == "__main__":
    main()
