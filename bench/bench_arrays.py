"""Benchmark: fiber-array alignment of 8 channels under die rotation.

Runs every array aligner (``stage_kind == "array"``) on seeded dies of the
simulated array card (:mod:`tuner.sim.array_card`: 8 channels at 127 um, die
rotation uniform in +-5 mrad, one of the bundled coupler designs per die) and
prints, per aligner and regime: success (every channel >= 95 % of its own
maximum), worst-channel accuracy, time (s and a.u.), steps and uniformity.

Baselines measured in the same run (the machine is shared, so compare ratios):

* ``fix_grad`` on the bundled 72-scenario suite (the single-channel reference
  of the issue's 2x time target);
* ``fix_grad`` on one middle channel of each die (same landscapes, tilt 0).

Time = motion (MotionModel of the regime on the (n, 3) actuator moves: Euclidean
over X, Y1, Y2, a reset whenever any actuator lowers in the H regimes) + the
aligner's measured CPU time. Motion-only figures are printed too.

Run: ``.venv/bin/python bench/bench_arrays.py [--dies 36] [--noise-rel 0] [--figure PATH]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd
import torch

from algorithms import REGISTRY, make_aligner
from algorithms.array_stage import ChannelView
from tuner.eval.evaluate import EvaluationSettings, evaluate
from tuner.eval.regimes import REGIMES, SECONDS_PER_AU
from tuner.sim.array_card import SimulatedArrayStage, make_die
from tuner.sim.probe_card import MeterNoise
from tuner.sim.scenarios import build_suite

torch.set_num_threads(1)
REGIME_NAMES = ("HS-NH", "HS-H")
ARRAY_NAMES = [n for n, cls in REGISTRY.items() if cls.stage_kind == "array"]


def run_arrays(
    dies: int, noise: MeterNoise | None, figure_die: int = 0
) -> tuple[pd.DataFrame, dict]:
    """One row per aligner x die x regime; also the traces of ``figure_die``."""
    rows, paths = [], {}
    for seed in range(dies):
        die = make_die(seed)
        truth = die.truth
        for name in ARRAY_NAMES:
            stage = SimulatedArrayStage(die, noise=noise, seed=seed)
            trace = make_aligner(name).run(stage, seed=seed)
            score = die.score(*trace.final_v)
            if seed == figure_die:
                paths[name] = trace
            for regime in REGIME_NAMES:
                motion_s = float(REGIMES[regime].motion.move_times_s(
                    trace.moves_array_v(), trace.start_v).sum())
                time_s = motion_s + trace.total_compute_s
                rows.append({
                    "algorithm": name, "regime": regime, "die": seed, "steps": trace.steps,
                    "motion_s": motion_s, "compute_s": trace.total_compute_s, "time_s": time_s,
                    "time_au": time_s / SECONDS_PER_AU, "motion_au": motion_s / SECONDS_PER_AU,
                    "min_accuracy": score["min_accuracy"],
                    "success": score["min_accuracy"] >= 0.95,
                    "uniformity_db": score["uniformity_db"],
                    "best_uniformity_db": truth.best_uniformity_db,
                    "best_min_accuracy": truth.best_min_accuracy,
                    "rotation_mrad": die.die_rotation_rad * 1e3,
                })
        # single-channel reference on the same landscapes: fix_grad on channel 3 at zero tilt
        stage = SimulatedArrayStage(die, noise=noise, seed=seed)
        trace = make_aligner("fix_grad").run(ChannelView(stage, 3), seed=seed)
        for regime in REGIME_NAMES:
            motion_s = float(REGIMES[regime].motion.move_times_s(
                np.asarray(trace.moves_v), trace.start_v).sum())
            time_s = motion_s + trace.total_compute_s
            rows.append({
                "algorithm": "fix_grad (1 ch of die)", "regime": regime, "die": seed,
                "steps": trace.steps, "motion_s": motion_s, "compute_s": trace.total_compute_s,
                "time_s": time_s, "time_au": time_s / SECONDS_PER_AU,
                "motion_au": motion_s / SECONDS_PER_AU,
                "min_accuracy": np.nan, "success": np.nan, "uniformity_db": np.nan,
                "best_uniformity_db": np.nan, "best_min_accuracy": np.nan,
                "rotation_mrad": die.die_rotation_rad * 1e3,
            })
    return pd.DataFrame(rows), paths


def single_channel_reference() -> pd.DataFrame:
    """fix_grad and var_grad on the bundled suite (72 scenarios), HS-NH and HS-H."""
    suite = build_suite()
    settings = EvaluationSettings(regimes=REGIME_NAMES)
    configs = {"fix_grad": {}, "var_grad": {}}
    return evaluate(configs, suite, settings).results


def summarise(results: pd.DataFrame) -> pd.DataFrame:
    return results.groupby(["regime", "algorithm"], sort=False).agg(
        dies=("die", "count"),
        success_pct=("success", lambda s: 100.0 * s.mean()),
        min_acc_mean=("min_accuracy", "mean"),
        min_acc_worst=("min_accuracy", "min"),
        steps=("steps", "mean"),
        time_s=("time_s", "mean"),
        time_au=("time_au", "mean"),
        motion_au=("motion_au", "mean"),
        compute_s=("compute_s", "mean"),
        uniformity_db=("uniformity_db", "mean"),
        uniformity_within_1db_pct=("uniformity_db", lambda s: 100.0 * (s <= 1.0).mean()),
        best_uniformity_db=("best_uniformity_db", "mean"),
    )


def plot_paths(paths: dict, die_seed: int, path: str) -> None:
    """Die ``die_seed``'s search paths in x, y and tilt, and the worst channel per move."""
    from tuner.report.plots import plot_array_paths

    plot_array_paths(make_die(die_seed),
                     {name: trace.moves_array_v() for name, trace in paths.items()}, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dies", type=int, default=36)
    parser.add_argument("--noise-rel", type=float, default=0.0,
                        help="relative meter noise per reading (0: exact readings)")
    parser.add_argument("--figure", default="docs/arrays_paths.png")
    parser.add_argument("--figure-die", type=int, default=0)
    args = parser.parse_args()
    noise = MeterNoise(relative=args.noise_rel) if args.noise_rel > 0 else None
    pd.set_option("display.width", 200)
    pd.set_option("display.max_columns", 20)

    start = time.perf_counter()
    reference = single_channel_reference()
    ref = reference.groupby(["regime", "algorithm"]).agg(
        success_pct=("success", lambda s: 100 * s.mean()), steps=("steps", "mean"),
        time_au=("time_au", "mean"), accuracy=("accuracy", "mean"))
    print("Single-channel reference on the bundled suite (72 scenarios):")
    print(ref.round(3).to_string(), "\n")

    results, paths = run_arrays(args.dies, noise, args.figure_die)
    summary = summarise(results)
    print(f"Array dies: {args.dies}, 8 channels, die rotation up to +-5 mrad, "
          f"noise_rel={args.noise_rel}")
    print(summary.round(3).to_string(), "\n")
    for regime in REGIME_NAMES:
        base = float(ref.loc[(regime, "fix_grad"), "time_au"])
        print(f"{regime}: time / single-channel fix_grad time (suite, {base:.3f} a.u.):")
        for name in ARRAY_NAMES:
            row = summary.loc[(regime, name)]
            print(f"  {name:16s} {row.time_au / base:5.2f}x  (motion only "
                  f"{row.motion_au / base:5.2f}x)")
    arrays = results[results.algorithm.isin(ARRAY_NAMES)]
    print("\nAttainable on these dies: best worst-channel accuracy mean "
          f"{arrays.best_min_accuracy.mean():.4f} (min {arrays.best_min_accuracy.min():.4f}); "
          f"best-pose uniformity mean {arrays.best_uniformity_db.mean():.2f} dB "
          f"(max {arrays.best_uniformity_db.max():.2f} dB)")
    failures = arrays[~arrays.success.astype(bool) & (arrays.regime == REGIME_NAMES[0])]
    if len(failures):
        print("Failures:")
        print(failures[["algorithm", "die", "min_accuracy", "rotation_mrad"]].to_string())
    if args.figure:
        plot_paths(paths, args.figure_die, args.figure)
        print(f"\nfigure: {args.figure}")
    print(f"bench wall time {time.perf_counter() - start:.0f} s (machine shared)")


if __name__ == "__main__":
    main()
