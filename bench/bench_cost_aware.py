"""Benchmark: Cost-aware BO's options per regime on bench_bo's problems (alignment time in a.u.).

For each regime (aligner built with ``motion=REGIMES[name].motion``) and each
option set, the mean alignment time (``tuner.eval.regimes.time_trace``, compute as
measured), steps, success and accuracy over bench_bo's problems (three Gaussian
peaks and a subset of the default suite) and seeds, beside Local BO. Times are
CPU-measured compute plus modelled motion; on a shared machine compare within
one run.

Run: ``.venv/bin/python bench/bench_cost_aware.py [--quick | --suite]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from bench_bo import _max_power_w, problems  # noqa: E402

from algorithms import make_aligner  # noqa: E402

torch.set_num_threads(1)

OPTIONS: list[tuple[str, str, dict]] = [
    ("local_bo", "paper defaults", {}),
    ("cost_aware_bo", "ei_per_second", {}),
    ("cost_aware_bo", "ei/s box 20 (Local BO's)", {"box_half_width_v": 20.0}),
    ("cost_aware_bo", "ei/s + stop 0.05/s", {"min_ei_per_s_rel": 0.05}),
    ("cost_aware_bo", "proximal 0.25", {"cost_weighting": "proximal"}),
    ("cost_aware_bo", "plain EI", {"cost_weighting": "none"}),
]


def main() -> None:
    from tuner.eval.regimes import REGIMES, time_trace

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer problems, HS regimes only")
    parser.add_argument("--suite", action="store_true",
                        help="every default-suite scenario, seed 0, HS regimes (instead)")
    args = parser.parse_args()
    cases = problems(args.quick)
    seeds = [0, 1] if args.quick else [0, 1, 2]
    regimes = ("HS-H", "HS-NH") if args.quick or args.suite else tuple(REGIMES)
    if args.suite:
        from tuner.sim.probe_card import SimulatedStage
        from tuner.sim.scenarios import build_suite

        cases = [(s.scenario_id, lambda s=s: SimulatedStage(s)) for s in build_suite()]
        seeds = [0]
    print(f"problems: {len(cases)} ({cases[0][0]} ...); seeds: {seeds}")
    print(f"{'regime':6} {'aligner':14} {'option':26} {'a.u.':>7} {'steps':>6} {'success':>8} "
          f"{'accuracy':>9}")
    for regime_name in regimes:
        regime = REGIMES[regime_name]
        for name, label, params in OPTIONS:
            time_au, steps, success, accuracy = [], [], [], []
            for _, factory in cases:
                for seed in seeds:
                    stage = factory()
                    trace = make_aligner(name, params, motion=regime.motion).run(stage, seed=seed)
                    ratio = stage.true_power_w(*trace.final_v) / _max_power_w(stage)
                    time_au.append(time_trace(trace, regime).time_au)
                    steps.append(trace.steps)
                    success.append(ratio >= 0.95)
                    accuracy.append(ratio)
            print(f"{regime_name:6} {name:14} {label:26} {np.mean(time_au):7.2f} "
                  f"{np.mean(steps):6.1f} {np.mean(success):8.1%} {np.mean(accuracy):9.2%}")


if __name__ == "__main__":
    main()
