"""Benchmark: per-iteration BO compute of aligntune's Local / Global BO vs a plain BoTorch loop.

One BO iteration = GP fit + acquisition (the work between two measurements).
aligntune's surrogate warm-starts each fit and scores EI on a candidate grid;
the baseline is the textbook loop: a fresh ``SingleTaskGP`` + default
``fit_gpytorch_mll`` + ``optimize_acqf`` (10 restarts, 512 raw samples) every
iteration. Both run the same initial design, stop rule and final move on the
same problems, so steps and success are comparable too. Torch runs on ONE
thread. Times are CPU seconds (``time.process_time``), as in the trace.

Run: ``.venv/bin/python bench/bench_bo.py [--quick]``
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import torch
from botorch.acquisition.analytic import ExpectedImprovement
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.optim import optimize_acqf
from gpytorch.mlls import ExactMarginalLogLikelihood

import algorithms.bayesian as bayesian
from algorithms import make_aligner
from algorithms.stage import RESOLUTION_V, Observation

torch.set_num_threads(1)


class GaussianSurface:
    """A noiseless Gaussian peak on 0-120 V, quantised to the stage resolution."""

    bounds_v = (0.0, 120.0)

    def __init__(self, x0_v: float, y0_v: float, sigma_v: float = 12.0) -> None:
        self.x0_v, self.y0_v, self.sigma_v = x0_v, y0_v, sigma_v
        self.max_power_w = 5e-5
        self.position_v = (0.0, 0.0)

    def move_to(self, x_v: float, y_v: float) -> None:
        self.position_v = (round(x_v / RESOLUTION_V) * RESOLUTION_V,
                           round(y_v / RESOLUTION_V) * RESOLUTION_V)

    def true_power_w(self, x_v: float, y_v: float) -> float:
        r2 = (x_v - self.x0_v) ** 2 + (y_v - self.y0_v) ** 2
        return self.max_power_w * math.exp(-r2 / (2 * self.sigma_v**2))

    def measure(self) -> float:
        return self.true_power_w(*self.position_v)


class PlainSurrogate:
    """The baseline: what a plain BoTorch loop does each iteration."""

    def __init__(self, box: bayesian.Box, params: bayesian.BayesianLoopParams) -> None:
        self._low_v = torch.tensor([box[0][0], box[1][0]], dtype=torch.float64)
        self._span_v = torch.tensor([box[0][1] - box[0][0], box[1][1] - box[1][0]],
                                    dtype=torch.float64)

    def suggest(self, observations: list[Observation]) -> tuple[float, float]:
        data = torch.tensor(observations, dtype=torch.float64)
        train_x = (data[:, :2] - self._low_v) / self._span_v
        model = SingleTaskGP(train_x, data[:, 2:])
        fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
        acqf = ExpectedImprovement(model, best_f=data[:, 2].max())
        bounds = torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=torch.float64)
        candidate, _ = optimize_acqf(acqf, bounds, q=1, num_restarts=10, raw_samples=512)
        return tuple((self._low_v + candidate.detach().squeeze(0) * self._span_v).tolist())


@contextmanager
def timed_surrogate(cls: type, times_s: list[float]) -> Iterator[None]:
    """Use ``cls`` as the BO surrogate and record each ``suggest`` call's CPU time."""

    class Timed(cls):  # type: ignore[misc, valid-type]
        def suggest(self, observations: list[Observation]) -> tuple[float, float]:
            start = time.process_time()
            point = super().suggest(observations)
            times_s.append(time.process_time() - start)
            return point

    original = bayesian.Surrogate
    bayesian.Surrogate = Timed
    try:
        yield
    finally:
        bayesian.Surrogate = original


def problems(quick: bool) -> list[tuple[str, Callable[[], object]]]:
    """(name, stage factory) pairs: Gaussian peaks, then real scenarios if available."""
    peaks_v = [(60.0, 60.0), (33.3, 81.7), (97.1, 18.4)]
    out: list[tuple[str, Callable[[], object]]] = [
        (f"gauss_{x:g}_{y:g}", lambda x=x, y=y: GaussianSurface(x, y)) for x, y in peaks_v
    ]
    try:
        from tuner.probe_card import SimulatedStage
        from tuner.surfaces import build_suite

        suite = build_suite()
    except Exception as error:  # noqa: BLE001 - the suite is optional here
        print(f"(no real scenarios: {error})")
        return out
    for scenario in suite[:: 18 if quick else 9][: 2 if quick else 8]:
        out.append((scenario.scenario_id, lambda s=scenario: SimulatedStage(s)))
    return out


def run(name: str, surrogate: type, cases: list, seeds: list[int]) -> dict[str, float]:
    """Run aligner ``name`` with ``surrogate`` over cases x seeds; summarise."""
    times_s: list[float] = []
    steps, successes = [], []
    with timed_surrogate(surrogate, times_s):
        for _, factory in cases:
            for seed in seeds:
                stage = factory()
                trace = make_aligner(name).run(stage, seed=seed)
                power_w = stage.true_power_w(*trace.final_v)
                max_w = getattr(stage, "max_power_w", None)
                max_w = max_w if isinstance(max_w, float) else stage.scenario.max_power_w
                steps.append(trace.steps)
                successes.append(power_w >= 0.95 * max_w)
    ms = np.asarray(times_s) * 1e3
    return {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
            "iterations": len(ms), "steps": float(np.mean(steps)),
            "success": float(np.mean(successes)), "runs": len(steps)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer problems and seeds")
    args = parser.parse_args()
    cases = problems(args.quick)
    seeds = [0, 1] if args.quick else [0, 1, 2]
    print(f"torch threads: {torch.get_num_threads()}; problems: {[c[0] for c in cases]}; "
          f"seeds: {seeds}")
    header = (f"{'aligner':10} {'loop':9} {'median ms':>10} {'p90 ms':>8} {'iters':>6} "
              f"{'steps':>6} {'success':>8}")
    print(header)
    for name in ("local_bo", "global_bo"):
        ours = run(name, bayesian.Surrogate, cases, seeds)
        plain = run(name, PlainSurrogate, cases, seeds[:1])
        for label, r in (("aligntune", ours), ("plain", plain)):
            print(f"{name:10} {label:9} {r['median_ms']:10.2f} {r['p90_ms']:8.2f} "
                  f"{r['iterations']:6d} {r['steps']:6.1f} {r['success']:8.2%}")
        print(f"{name:10} ratio plain/aligntune median: {plain['median_ms'] / ours['median_ms']:.1f}x"
              f"  p90: {plain['p90_ms'] / ours['p90_ms']:.1f}x")


if __name__ == "__main__":
    main()
