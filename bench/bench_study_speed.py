"""Trial times of studies before and after the trial-cost controls, and the best they reach.

For each aligner (default: Fix-Grad, Peak-Fit, Local BO, Global BO, Cost-aware BO)
it runs a fresh study twice with ``tune``'s production defaults (default tuning
suite, expected seconds per die, 1 % + 1 nW noise, two seeds, two families and two
scans held out, TPE seeded 0, median pruner, one worker):

- **before**: bound pruning, run caps and the held-out policy off
  (``--no-bound-pruning --no-run-caps --heldout-every-trial``), as ``tune`` was;
- **after**: ``tune``'s defaults (all three on).

The two modes run side by side in two processes (so both see the same machine
load), each over the aligners in the same order, with the same seeds. Each
study stops after ``--trials`` trials or ``--timeout-s`` seconds (Optuna's
timeout: the running trial finishes), so a loaded machine still ends the bench.
It prints, per aligner and mode: finished trials (complete / pruned), median and
p95 trial wall time (Optuna's start and complete stamps, pruned trials included),
the best expected s/die and the trials it took, and the load average at the start
and end.

Run: ``nice .venv/bin/python bench/bench_study_speed.py [--trials 30] [--timeout-s 600]
[--aligners local_bo] [--regime HS-H]``
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
from multiprocessing import get_context
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ALIGNERS = ("fix_grad", "peak_fit", "local_bo", "global_bo", "cost_aware_bo")
MODES = {"before": ["--no-bound-pruning", "--no-run-caps", "--heldout-every-trial"],
         "after": []}


def _p95(values: list[float]) -> float:
    """Nearest-rank 95th percentile."""
    ordered = sorted(values)
    return ordered[max(0, math.ceil(0.95 * len(ordered)) - 1)]


def study_figures(algorithm: str, regime: str, mode: str, trials: int, timeout_s: float,
                  folder: Path) -> dict[str, Any]:
    """Run one study; its trial times and best value."""
    import optuna

    from tuner.cli.main import build_parser
    from tuner.cli.tune import _config
    from tuner.optimize.run import run_study

    argv = ["tune", "--algorithm", algorithm, "--regime", regime, "--trials", str(trials),
            "--storage", f"sqlite:///{folder / f'{algorithm}-{mode}.db'}", "--no-tracking",
            "--quiet", *MODES[mode]]
    config = _config(build_parser().parse_args(argv), algorithm, regime, None)
    started = time.perf_counter()
    outcome = run_study(config, trials, 1, tracking=False, timeout_s=timeout_s)
    wall_s = time.perf_counter() - started
    states = optuna.trial.TrialState
    finished = [t for t in outcome.study.trials if t.state in (states.COMPLETE, states.PRUNED)]
    seconds = [(t.datetime_complete - t.datetime_start).total_seconds() for t in finished]
    complete = [t for t in finished if t.state == states.COMPLETE]
    best = min(complete, key=lambda t: t.value) if complete else None
    return {"algorithm": algorithm, "mode": mode, "n": len(finished), "complete": len(complete),
            "pruned": len(finished) - len(complete),
            "median_s": statistics.median(seconds) if seconds else float("nan"),
            "p95_s": _p95(seconds) if seconds else float("nan"),
            "best": best.value if best else float("nan"),
            "best_trial": best.number if best else -1,
            "default": complete[0].value if complete and complete[0].number == 0 else float("nan"),
            "wall_s": wall_s}


def run_mode(mode: str, aligners: list[str], regime: str, trials: int, timeout_s: float,
             folder: str, queue: Any) -> None:
    """One mode over every aligner (a process of its own)."""
    import optuna
    import torch

    torch.set_num_threads(1)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    for algorithm in aligners:
        figures = study_figures(algorithm, regime, mode, trials, timeout_s, Path(folder))
        print(f"[{mode}] {algorithm}: {figures}", flush=True)
        queue.put(figures)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--aligners", default=",".join(ALIGNERS))
    parser.add_argument("--regime", default="HS-H")
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--timeout-s", type=float, default=600.0,
                        help="per study (the running trial finishes)")
    args = parser.parse_args()
    aligners = args.aligners.split(",")
    print(f"load average at start: {os.getloadavg()}; {os.cpu_count()} cores", flush=True)
    context = get_context("spawn")
    queue = context.Queue()
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        procs = [context.Process(target=run_mode, args=(mode, aligners, args.regime, args.trials,
                                                         args.timeout_s, folder, queue))
                 for mode in MODES]
        for proc in procs:
            proc.start()
        rows = [queue.get() for _ in range(len(MODES) * len(aligners))]
        for proc in procs:
            proc.join()
    wall_s = time.perf_counter() - started
    print(f"load average at end: {os.getloadavg()}; bench wall {wall_s:.0f} s")
    print(f"regime {args.regime}, up to {args.trials} trials or {args.timeout_s:.0f} s per study")
    print("| aligner | mode | trials (complete / pruned) | median trial s | p95 trial s "
          "| paper default s/die | best s/die (trial) | study wall s |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    order = {(a, m): i for i, (a, m) in enumerate((a, m) for a in aligners for m in MODES)}
    for r in sorted(rows, key=lambda r: order[(r["algorithm"], r["mode"])]):
        print(f"| {r['algorithm']} | {r['mode']} | {r['n']} ({r['complete']} / {r['pruned']}) "
              f"| {r['median_s']:.1f} | {r['p95_s']:.1f} | {r['default']:.2f} "
              f"| {r['best']:.2f} ({r['best_trial']}) | {r['wall_s']:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
