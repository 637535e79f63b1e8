"""Benchmark of the simulated probe card and of the suite build.

Prints (never pass/fail):

* the cost of one ``move_to`` + ``measure`` pair of :class:`SimulatedStage`
  against a baseline stage that calls ``scipy.interpolate.RegularGridInterpolator``
  per point, both measured in this run, and their ratio;
* the time to build the bundled 72-scenario suite cold (empty cache), from the
  disk cache (fresh process memo) and from the in-process memo.

Run: ``.venv/bin/python bench/bench_stage.py``
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from tuner import surfaces
from tuner.sim.probe_card import MeterNoise, SimulatedStage
from tuner.sim.scenarios import Scenario, build_suite

PAIRS = 200_000
REPEATS = 5


class RegularGridStage(SimulatedStage):
    """The baseline: the same stage, power from RegularGridInterpolator per point."""

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        axis_v = np.arange(scenario.grid_w.shape[0], dtype=float)
        self._interpolator = RegularGridInterpolator((axis_v, axis_v), scenario.grid_w)

    def measure(self) -> float:
        self.measurements += 1
        return float(self._interpolator((self._x_v, self._y_v)))


def _targets_v(count: int) -> list[tuple[float, float]]:
    rng = np.random.default_rng(0)
    return [tuple(p) for p in rng.uniform(0.0, 120.0, size=(count, 2)).tolist()]


def _pair_cost_s(stage: SimulatedStage, targets: list[tuple[float, float]]) -> float:
    """Best-of-REPEATS seconds per move_to + measure pair."""
    best_s = float("inf")
    for _ in range(REPEATS):
        start = time.perf_counter()
        for x_v, y_v in targets:
            stage.move_to(x_v, y_v)
            stage.measure()
        best_s = min(best_s, (time.perf_counter() - start) / len(targets))
    return best_s


def bench_pairs(scenario: Scenario) -> None:
    targets = _targets_v(PAIRS)
    baseline_targets = targets[: PAIRS // 20]  # the baseline is much slower
    ours_s = _pair_cost_s(SimulatedStage(scenario), targets)
    noisy_s = _pair_cost_s(SimulatedStage(scenario, MeterNoise(0.01, 1e-9), seed=0), targets)
    base_s = _pair_cost_s(RegularGridStage(scenario), baseline_targets)
    print(f"move_to+measure, SimulatedStage (no noise): {ours_s * 1e9:8.0f} ns/pair")
    print(f"move_to+measure, SimulatedStage (noise):    {noisy_s * 1e9:8.0f} ns/pair")
    print(f"move_to+measure, RegularGridInterpolator:   {base_s * 1e9:8.0f} ns/pair (baseline)")
    print(
        f"speed-up vs baseline: {base_s / ours_s:.1f}x (noise-free), "
        f"{base_s / noisy_s:.1f}x (noisy)"
    )


def bench_suite() -> Scenario:
    with tempfile.TemporaryDirectory() as cache_dir:
        surfaces.clear_suite_memo()
        start = time.perf_counter()
        suite = build_suite(cache_dir=Path(cache_dir))
        cold_s = time.perf_counter() - start
        surfaces.clear_suite_memo()
        start = time.perf_counter()
        build_suite(cache_dir=Path(cache_dir))
        disk_s = time.perf_counter() - start
        start = time.perf_counter()
        build_suite(cache_dir=Path(cache_dir))
        memo_s = time.perf_counter() - start
    print(f"bundled suite: {len(suite)} scenarios")
    print(f"  cold (reconstruct + write cache): {cold_s * 1e3:8.1f} ms")
    print(
        f"  disk cache (new process memo):    {disk_s * 1e3:8.1f} ms  "
        f"({cold_s / disk_s:.1f}x faster)"
    )
    print(
        f"  in-process memo:                  {memo_s * 1e3:8.3f} ms  "
        f"({cold_s / memo_s:.0f}x faster)"
    )
    return suite[4]


def bench_construction(scenario: Scenario, repeats: int = 2000) -> None:
    """One stage per run: its set-up against converting the grid every time."""
    import timeit

    SimulatedStage(scenario)  # the scenario's row list is made once
    ours_s = timeit.timeit(lambda: SimulatedStage(scenario), number=repeats) / repeats
    grid_w = np.asarray(scenario.grid_w)
    base_s = timeit.timeit(grid_w.tolist, number=repeats) / repeats
    print(f"SimulatedStage(scenario), rows cached:       {ours_s * 1e6:8.1f} us/stage")
    print(f"grid_w.tolist() per stage (baseline):        {base_s * 1e6:8.1f} us/stage "
          f"({base_s / ours_s:.0f}x)")


def main() -> None:
    scenario = bench_suite()
    bench_pairs(scenario)
    bench_construction(scenario)


if __name__ == "__main__":
    main()
