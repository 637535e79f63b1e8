"""Profile one tuning trial end to end: where a Local BO trial's seconds go (cProfile).

Builds the same study as ``bench/bench_workers.py`` (three bundled scans, one
held out, HS-NH, ``compute=fixed``, no pruner), but in a throwaway journal
file, and runs ONE enqueued paper-default trial in this process under
cProfile. Prints the trial's wall time and the functions with the most
cumulative time, then the time per top-level package (own time, by the
module's file path). Torch on one thread, as in the workers.

Run: ``.venv/bin/python bench/profile_trial.py [--algorithm local_bo] [--top 25] [--no-profile]``
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import shutil
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import optuna
import torch

from search_spaces import paper_default_params
from tuner.optimize.config import build_study_config, load_scenarios
from tuner.optimize.objective import Objective
from tuner.optimize.study import create_or_load
from tuner.sim.scans import bundled_scans_dir

SCANS = ("scan_01", "scan_04", "scan_07")


def _package(filename: str) -> str:
    for marker in ("site-packages/", "/work/"):
        if marker in filename:
            rest = filename.split(marker, 1)[1]
            parts = rest.split("/")
            return parts[0] if marker == "site-packages/" else "/".join(parts[2:4])
    return filename if filename.startswith("~") else "other"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", default="local_bo")
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--no-profile", action="store_true",
                        help="time three trials without cProfile (it inflates Python code)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    folder = Path(tempfile.mkdtemp())
    try:
        for name in SCANS:
            shutil.copy(bundled_scans_dir() / f"{name}.csv", folder / f"{name}.csv")
        config = build_study_config(args.algorithm, "HS-NH", f"journal:{folder / 'study.log'}",
                                    study_name="profile", scans_dir=folder, holdout=1,
                                    compute="fixed", pruner="none")
        split = config.fresh_split(load_scenarios(config))
        study = create_or_load(config, split, None)  # enqueues the paper-default trial 0
        objective = Objective(config, split)
        study.optimize(objective, n_trials=1)  # warm-up: imports, first-call caches
        if args.no_profile:
            params = paper_default_params(args.algorithm)
            times_s = []
            for _ in range(3):
                study.enqueue_trial(params, user_attrs={"paper_default": False},
                                    skip_if_exists=False)
                start = time.perf_counter()
                study.optimize(objective, n_trials=1)
                times_s.append(time.perf_counter() - start)
            print(f"{args.algorithm}: trials {', '.join(f'{t:.2f}' for t in times_s)} s wall "
                  "(no profiler)")
            return
        study.enqueue_trial(paper_default_params(args.algorithm),
                            user_attrs={"paper_default": False}, skip_if_exists=False)
        profiler = cProfile.Profile()
        start = time.perf_counter()
        profiler.enable()
        study.optimize(objective, n_trials=1)
        profiler.disable()
        wall_s = time.perf_counter() - start
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    runs = len(split.train) + len(split.heldout)
    print(f"{args.algorithm}: one trial {wall_s:.2f} s wall ({runs} scenarios, seeds=1)")
    stream = io.StringIO()
    stats = pstats.Stats(profiler, stream=stream).sort_stats("cumulative")
    stats.print_stats(args.top)
    print(stream.getvalue())
    by_package: dict[str, float] = defaultdict(float)
    for (filename, _, _), (_, _, tottime, _, _) in stats.stats.items():
        by_package[_package(filename)] += tottime
    total = sum(by_package.values())
    print("own time by package:")
    for package, seconds in sorted(by_package.items(), key=lambda kv: -kv[1])[:15]:
        print(f"  {package:40} {seconds:7.2f} s  {seconds / total:6.1%}")


if __name__ == "__main__":
    main()
