"""Benchmark: per-decision BO compute of aligntune's BO aligners vs a plain BoTorch loop.

One decision = GP fit + acquisition (the work between two measurements). Three
loops run on the same problems, initial designs, stop rules and final moves:

* ``fast``: the shipped defaults (``gp_backend="closed_form"``: BoTorch's fit
  objective and posterior in closed form, :mod:`algorithms.gp`);
* ``previous``: the previous defaults (``gp_backend="botorch"``: warm-started
  ``fit_gpytorch_mll`` every decision), so steps and success sit beside them;
* ``plain``: the textbook loop: a fresh ``SingleTaskGP`` + default
  ``fit_gpytorch_mll`` + ``optimize_acqf`` (10 restarts, 512 raw samples) every
  decision; for ``cost_aware_bo`` BoTorch's ``ExpectedImprovement`` on the same
  grid (divided by the move costs), since the cost is scored per candidate.

The problems: three noiseless Gaussian peaks and a subset of the default suite
(every 9th scenario, 8 of them; ``--quick``: 2); success = final true power
>= 95 % of the scenario's maximum. ``cost_aware_bo`` is regime-aware: it runs
once per regime with ``motion=REGIMES[name].motion`` and its alignment time is
``tuner.eval.regimes.time_trace`` (a.u.), beside Local BO's under the same regime.
Torch runs on ONE thread. Times are CPU seconds (``time.process_time``), as in
the trace; on a shared machine compare the ratios of one run, not absolute times.

Run: ``.venv/bin/python bench/bench_bo.py [--quick]``
"""

from __future__ import annotations

import argparse
import math
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager

import numpy as np
import torch
from botorch.acquisition.analytic import ExpectedImprovement
from botorch.exceptions.warnings import NumericsWarning
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from botorch.optim import optimize_acqf
from gpytorch.mlls import ExactMarginalLogLikelihood

import algorithms.bayesian as bayesian
import algorithms.cost_aware_bo as cost_aware_bo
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


class PlainSurrogate(bayesian.Surrogate):
    """The baseline: what a plain BoTorch loop does each decision."""

    def fit(self, observations: list[Observation]) -> torch.Tensor:
        train_x, train_y = self._training_data(observations)
        self._data = (train_x, train_y)
        self._model = SingleTaskGP(torch.from_numpy(train_x),
                                   torch.from_numpy(train_y).unsqueeze(-1),
                                   outcome_transform=Standardize(m=1))
        fit_gpytorch_mll(ExactMarginalLogLikelihood(self._model.likelihood, self._model))
        return torch.tensor(train_y.max(), dtype=torch.float64)

    def grid_acquisition(self, best_f: torch.Tensor) -> torch.Tensor:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumericsWarning)
            acqf = ExpectedImprovement(self._model, best_f=best_f)
        with torch.no_grad():
            return acqf(self.grid.unsqueeze(-2))

    def suggest(self, observations: list[Observation]) -> tuple[float, float]:
        best_f = self.fit(observations)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumericsWarning)
            acqf = ExpectedImprovement(self._model, best_f=best_f)
        bounds = torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=torch.float64)
        candidate, _ = optimize_acqf(acqf, bounds, q=1, num_restarts=10, raw_samples=512)
        return self.to_volts(candidate.detach().squeeze(0).numpy())


@contextmanager
def timed(surrogate: type, times_s: list[float]) -> Iterator[None]:
    """Use ``surrogate`` as the BO surrogate; record each decision's CPU time."""

    class Timed(surrogate):  # type: ignore[misc, valid-type]
        def suggest(self, observations: list[Observation]) -> tuple[float, float]:
            start = time.process_time()
            point = super().suggest(observations)
            times_s.append(time.process_time() - start)
            return point

    real_choose = cost_aware_bo.CostAwareBO.choose

    def choose(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        start = time.process_time()
        point = real_choose(self, *args, **kwargs)
        times_s.append(time.process_time() - start)
        return point

    with ExitStack() as stack:
        for module in (bayesian, cost_aware_bo):
            original = module.Surrogate
            module.Surrogate = Timed
            stack.callback(setattr, module, "Surrogate", original)
        cost_aware_bo.CostAwareBO.choose = choose
        stack.callback(setattr, cost_aware_bo.CostAwareBO, "choose", real_choose)
        yield


def problems(quick: bool) -> list[tuple[str, Callable[[], object]]]:
    """(name, stage factory) pairs: Gaussian peaks, then default-suite scenarios."""
    peaks_v = [(60.0, 60.0), (33.3, 81.7), (97.1, 18.4)]
    out: list[tuple[str, Callable[[], object]]] = [
        (f"gauss_{x:g}_{y:g}", lambda x=x, y=y: GaussianSurface(x, y)) for x, y in peaks_v
    ]
    try:
        from tuner.sim.probe_card import SimulatedStage
        from tuner.sim.scenarios import build_suite

        suite = build_suite()
    except Exception as error:  # noqa: BLE001 - the suite is optional here
        print(f"(no real scenarios: {error})")
        return out
    for scenario in suite[:: 18 if quick else 9][: 2 if quick else 8]:
        out.append((scenario.scenario_id, lambda s=scenario: SimulatedStage(s)))
    return out


def _max_power_w(stage: object) -> float:
    max_w = getattr(stage, "max_power_w", None)
    return max_w if isinstance(max_w, float) else stage.scenario.max_power_w


def run(name: str, surrogate: type, cases: list, seeds: list[int], params: dict,
        regime: object | None = None) -> dict[str, float]:
    """Run aligner ``name`` with ``surrogate`` over cases x seeds; summarise."""
    from tuner.eval.regimes import time_trace

    times_s: list[float] = []
    steps, successes, accuracy, time_au = [], [], [], []
    motion = regime.motion if regime is not None else None
    with timed(surrogate, times_s):
        for _, factory in cases:
            for seed in seeds:
                stage = factory()
                trace = make_aligner(name, params, motion=motion).run(stage, seed=seed)
                ratio = stage.true_power_w(*trace.final_v) / _max_power_w(stage)
                steps.append(trace.steps)
                accuracy.append(ratio)
                successes.append(ratio >= 0.95)
                if regime is not None:
                    time_au.append(time_trace(trace, regime).time_au)
    ms = np.asarray(times_s) * 1e3
    return {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
            "decisions": len(ms), "steps": float(np.mean(steps)),
            "success": float(np.mean(successes)), "accuracy": float(np.mean(accuracy)),
            "time_au": float(np.mean(time_au)) if time_au else math.nan, "runs": len(steps)}


def _row(name: str, label: str, r: dict[str, float]) -> str:
    return (f"{name:20} {label:9} {r['median_ms']:9.2f} {r['p90_ms']:8.2f} {r['decisions']:6d} "
            f"{r['steps']:6.1f} {r['success']:8.1%} {r['accuracy']:9.2%} {r['time_au']:8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer problems and seeds")
    args = parser.parse_args()
    cases = problems(args.quick)
    seeds = [0, 1] if args.quick else [0, 1, 2]
    print(f"torch threads: {torch.get_num_threads()}; problems: {[c[0] for c in cases]}; "
          f"seeds: {seeds}")
    print(f"{'aligner':20} {'loop':9} {'median ms':>9} {'p90 ms':>8} {'decis.':>6} "
          f"{'steps':>6} {'success':>8} {'accuracy':>9} {'a.u.':>8}")
    for name in ("local_bo", "global_bo"):
        fast = run(name, bayesian.Surrogate, cases, seeds, {})
        previous = run(name, bayesian.Surrogate, cases, seeds, {"gp_backend": "botorch"})
        plain = run(name, PlainSurrogate, cases, seeds[:1], {})
        for label, r in (("fast", fast), ("previous", previous), ("plain", plain)):
            print(_row(name, label, r))
        print(f"{name:20} ratio plain/fast median {plain['median_ms'] / fast['median_ms']:.1f}x "
              f"p90 {plain['p90_ms'] / fast['p90_ms']:.1f}x; previous/fast median "
              f"{previous['median_ms'] / fast['median_ms']:.1f}x")
    from tuner.eval.regimes import REGIMES

    name = "cost_aware_bo"
    for regime_name in ("HS-H", "HS-NH") if args.quick else tuple(REGIMES):
        regime = REGIMES[regime_name]
        fast = run(name, bayesian.Surrogate, cases, seeds, {}, regime)
        local = run("local_bo", bayesian.Surrogate, cases, seeds, {}, regime)
        plain = run(name, PlainSurrogate, cases, seeds[:1], {}, regime)
        label = f"{name}@{regime_name}"
        for loop, r in (("fast", fast), ("plain", plain)):
            print(_row(label, loop, r))
        print(_row(f"local@{regime_name}", "fast", local))
        print(f"{label:20} ratio plain/fast median {plain['median_ms'] / fast['median_ms']:.1f}x "
              f"p90 {plain['p90_ms'] / fast['p90_ms']:.1f}x")


if __name__ == "__main__":
    main()
