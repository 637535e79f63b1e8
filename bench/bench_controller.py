"""Benchmark: what it costs a controller to load and run an exported config.

For each aligner, a fresh interpreter (the *child*) imports :mod:`algorithms`,
loads an exported config of that aligner (paper defaults) with
:func:`algorithms.load_config` and runs it once on a stub stage (a smooth
Gaussian peak, exact positions). The child is started by a small *meter*
process of its own, which then reads ``resource.getrusage(RUSAGE_CHILDREN)``:
the CPU seconds (user + system) and the peak resident memory of that one
child, interpreter start-up included. A meter per child keeps the peak of one
case from showing up in the next. The child also says whether torch got
imported. Figures depend on the machine and its load: repeat and compare.

Run: ``python bench/bench_controller.py [--aligners fix_grad,peak_fit,global_bo] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, math, sys

import algorithms


class GaussianStage:
    bounds_v = (0.0, 120.0)

    def __init__(self):
        self.position_v = (0.0, 0.0)

    def move_to(self, x_v, y_v):
        self.position_v = (x_v, y_v)

    def measure(self):
        x_v, y_v = self.position_v
        return 4e-5 * math.exp(-2.0 * ((x_v - 70.0) ** 2 + (y_v - 50.0) ** 2) / 45.0 ** 2)


aligner = algorithms.load_config(sys.argv[1])
trace = aligner.run(GaussianStage(), seed=0)
print(json.dumps({"steps": trace.steps, "torch_loaded": "torch" in sys.modules}))
"""

METER = r"""
import json, resource, subprocess, sys

done = subprocess.run(sys.argv[1:], capture_output=True, text=True)
usage = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({
    "returncode": done.returncode,
    "stdout": done.stdout,
    "stderr": done.stderr[-2000:],
    "cpu_s": usage.ru_utime + usage.ru_stime,
    "peak_rss_mb": usage.ru_maxrss / 1024,
}))
"""


def measure_once(config_path: Path) -> dict:
    """CPU seconds, peak RSS (MB), steps and torch presence of one child run."""
    child = [sys.executable, "-c", CHILD, str(config_path)]
    meter = subprocess.run(
        [sys.executable, "-c", METER, *child], capture_output=True, text=True, cwd=ROOT, check=True
    )
    usage = json.loads(meter.stdout)
    if usage["returncode"] != 0:
        raise SystemExit(f"child failed for {config_path.name}: {usage['stderr']}")
    report = json.loads(usage["stdout"].strip().splitlines()[-1])
    return {**report, "cpu_s": usage["cpu_s"], "peak_rss_mb": usage["peak_rss_mb"]}


def write_configs(names: list[str], folder: Path) -> dict[str, Path]:
    """An exported config (paper defaults, regime HS-H) per aligner name."""
    from algorithms.config import write_config

    return {
        name: write_config(folder / f"{name}-HS-H.yaml", name, {}, "HS-H", {"bench": "controller"})
        for name in names
    }


def main(argv: list[str] | None = None) -> None:
    """Print one row per aligner: median CPU s, median peak RSS MB, steps, torch loaded."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--aligners", default="fix_grad,peak_fit,global_bo")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    names = [name for name in args.aligners.split(",") if name]
    with tempfile.TemporaryDirectory() as folder:
        configs = write_configs(names, Path(folder))
        print(f"{'aligner':<14} {'cpu_s':>7} {'peak_rss_mb':>12} {'steps':>6} torch_loaded")
        for name in names:
            runs = [measure_once(configs[name]) for _ in range(args.repeats)]
            cpu_s = statistics.median(run["cpu_s"] for run in runs)
            rss_mb = statistics.median(run["peak_rss_mb"] for run in runs)
            print(
                f"{name:<14} {cpu_s:7.2f} {rss_mb:12.1f} {runs[0]['steps']:6d} "
                f"{runs[0]['torch_loaded']}"
            )


if __name__ == "__main__":
    main()
