"""Peak-Fit beside Fix-Grad and Var-Grad: default suite, meter noise, narrow modes.

Prints, per scenario set x aligner x regime, the mean steps, success rate (%),
accuracy (%) and time (a.u.). Sets:

- ``default``: the bundled 72 scenarios (noiseless meter, as ``aligntune benchmark``);
- ``noise-0.3%`` / ``noise-1%`` / ``noise-3%``: the same with proportional meter
  noise (:class:`tuner.sim.probe_card.MeterNoise`), ``--seeds`` noise seeds each;
- ``narrow``: generated edge-coupler scans (mode-field diameter 2.5-5 um =
  20-40 V, random peak positions, 2 V raster), all nine windows of each;
  ``narrow-in`` the windows whose maximum holds at least half the surface's
  peak, ``narrow-lit`` at least 1 % (the others hold only the dark floor);
- ``elliptic`` (opt-in, ``--sets ...,elliptic``): generated grating-coupler scans
  off the bundled eight (ellipticity 1.5-4, skew, ripple), all nine windows;
  ``elliptic-lit`` the windows holding at least 1 % of the surface's peak.

Usage::

    PYTHONPATH=. python bench/bench_peak_fit.py [--narrow-scans 6] [--seeds 2]
        [--algorithms peak_fit,fix_grad,var_grad] [--params '{"mode_diameter_v": 30}']
    PYTHONPATH=. python bench/bench_peak_fit.py --write-narrow /tmp/narrow  # then
    aligntune benchmark --scans /tmp/narrow --algorithms peak_fit,fix_grad,var_grad

The narrow ScanSpecs are built with ``model_construct``: the generator's
validated range starts at 5 um (grating couplers); the physics is the same.
Compute time is measured, so a.u. figures vary a little on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from tuner.eval.evaluate import EvaluationSettings, evaluate
from tuner.sim.probe_card import MeterNoise
from tuner.sim.scans import write_scan
from tuner.sim.scenarios import build_suite
from tuner.sim.synthetic import ScanSpec, generate_scan

REGIMES = ("HS-H", "HS-NH", "LS-H", "LS-NH")


def narrow_specs(count: int, seed: int) -> list[ScanSpec]:
    """Edge-coupler-like specs: MFD 2.5-5 um, random peak, mild ellipticity and ripple."""
    rng = np.random.default_rng(seed)
    specs = []
    for i in range(count):
        knobs = ScanSpec(name=f"narrow_{i:02d}").model_dump()
        knobs.update(
            name=f"narrow_{i:02d}",
            mfd_um=float(rng.uniform(2.5, 5.0)),
            ellipticity=float(rng.uniform(1.0, 1.3)),
            rotation_deg=float(rng.uniform(-90.0, 90.0)),
            peak_x_v=float(rng.uniform(15.0, 105.0)),
            peak_y_v=float(rng.uniform(15.0, 105.0)),
            peak_power_w=float(rng.uniform(1e-5, 6e-5)),
            ripple_depth=float(rng.uniform(0.0, 0.05)),
            ripple_period_v=float(rng.uniform(8.0, 20.0)),
            io_offset_v=(float(rng.uniform(-1.0, 1.0)), float(rng.uniform(-1.0, 1.0))),
        )
        specs.append(ScanSpec.model_construct(**knobs))
    return specs


def elliptic_specs(count: int, seed: int) -> list[ScanSpec]:
    """Grating-coupler specs off the bundled eight: MFD 8-16 um, ellipticity 1.5-4, skew, ripple."""
    rng = np.random.default_rng(seed)
    return [
        ScanSpec(
            name=f"elliptic_{i:02d}",
            mfd_um=float(rng.uniform(8.0, 16.0)),
            ellipticity=float(rng.uniform(1.5, 4.0)),
            rotation_deg=float(rng.uniform(-90.0, 90.0)),
            peak_x_v=float(rng.uniform(25.0, 95.0)),
            peak_y_v=float(rng.uniform(25.0, 95.0)),
            peak_power_w=float(rng.uniform(1e-5, 6e-5)),
            asymmetry=float(rng.uniform(0.0, 0.3)),
            ripple_depth=float(rng.uniform(0.0, 0.08)),
            ripple_period_v=float(rng.uniform(14.0, 30.0)),
            ripple_angle_deg=float(rng.uniform(-90.0, 90.0)),
            io_offset_v=(float(rng.uniform(-5.0, 5.0)), float(rng.uniform(-5.0, 5.0))),
        )
        for i in range(count)
    ]


def summarise(results: pd.DataFrame, label: str) -> pd.DataFrame:
    table = results.groupby(["algorithm", "regime"], sort=False).agg(
        steps=("steps", "mean"), success=("success", "mean"),
        accuracy=("accuracy", "mean"), time_au=("time_au", "mean"), runs=("steps", "size"),
    )
    table["success"] *= 100.0
    table["accuracy"] *= 100.0
    table.insert(0, "set", label)
    return table.reset_index()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithms", default="peak_fit,fix_grad,var_grad")
    parser.add_argument("--params", default="{}", help="JSON overrides for peak_fit")
    parser.add_argument("--seeds", type=int, default=2, help="noise seeds per scenario")
    parser.add_argument("--narrow-scans", type=int, default=6)
    parser.add_argument("--narrow-seed", type=int, default=11)
    parser.add_argument("--sets", default="default,noise,narrow")
    parser.add_argument("--regimes", default=",".join(REGIMES))
    parser.add_argument(
        "--write-narrow", type=Path,
        help="only write the narrow scan CSVs into this folder (for benchmark --scans)",
    )
    args = parser.parse_args()
    if args.write_narrow is not None:
        args.write_narrow.mkdir(parents=True, exist_ok=True)
        for spec in narrow_specs(args.narrow_scans, args.narrow_seed):
            scan = generate_scan(spec, seed=args.narrow_seed, step_v=2.0)
            write_scan(scan, args.write_narrow / f"{spec.name}.csv")
        print(f"wrote {args.narrow_scans} narrow scans to {args.write_narrow}")
        return
    names = args.algorithms.split(",")
    configs = {n: (json.loads(args.params) if n == "peak_fit" else {}) for n in names}
    regimes = tuple(args.regimes.split(","))
    sets = args.sets.split(",")
    tables = []
    suite = build_suite()
    if "default" in sets:
        ev = evaluate(configs, suite, EvaluationSettings(regimes=regimes))
        tables.append(summarise(ev.results, "default"))
    if "noise" in sets:
        for relative in (0.003, 0.01, 0.03):
            # Deterministic aligners run one seed per evaluate call: vary the stage seed.
            frames = []
            for seed in range(args.seeds):
                settings = EvaluationSettings(regimes=regimes, noise=MeterNoise(relative=relative))
                frames.append(evaluate(configs, suite, settings, seeds=(seed,)).results)
            tables.append(summarise(pd.concat(frames), f"noise-{relative * 100:g}%"))
    if "narrow" in sets:
        with tempfile.TemporaryDirectory() as folder:
            for spec in narrow_specs(args.narrow_scans, args.narrow_seed):
                scan = generate_scan(spec, seed=args.narrow_seed, step_v=2.0)
                write_scan(scan, Path(folder) / f"{spec.name}.csv")
            narrow = build_suite(folder)
        ev = evaluate(configs, narrow, EvaluationSettings(regimes=regimes))
        tables.append(summarise(ev.results, "narrow"))
        peaks = {}
        for s in narrow:
            peaks[s.dataset] = max(peaks.get(s.dataset, 0.0), s.max_power_w)
        inside = {s.scenario_id for s in narrow if s.max_power_w >= 0.5 * peaks[s.dataset]}
        lit = {s.scenario_id for s in narrow if s.max_power_w >= 0.01 * peaks[s.dataset]}
        tables.append(
            summarise(ev.results[ev.results.scenario_id.isin(inside)], "narrow-in")
        )
        tables.append(summarise(ev.results[ev.results.scenario_id.isin(lit)], "narrow-lit"))
        failed = ev.results[
            ev.results.scenario_id.isin(lit) & ~ev.results.success
            & (ev.results.algorithm == names[0])
            & (ev.results.regime == regimes[0])
        ]
        if len(failed):
            print(f"narrow-lit failures of {names[0]}:")
            print(failed[["algorithm", "scenario_id", "steps", "accuracy", "final_x",
                          "final_y"]].to_string(index=False))
    if "elliptic" in sets:
        with tempfile.TemporaryDirectory() as folder:
            for spec in elliptic_specs(args.narrow_scans, args.narrow_seed):
                write_scan(
                    generate_scan(spec, seed=args.narrow_seed), Path(folder) / f"{spec.name}.csv"
                )
            elliptic = build_suite(folder)
        ev = evaluate(configs, elliptic, EvaluationSettings(regimes=regimes))
        tables.append(summarise(ev.results, "elliptic"))
        peaks = {}
        for s in elliptic:
            peaks[s.dataset] = max(peaks.get(s.dataset, 0.0), s.max_power_w)
        lit = {s.scenario_id for s in elliptic if s.max_power_w >= 0.01 * peaks[s.dataset]}
        tables.append(summarise(ev.results[ev.results.scenario_id.isin(lit)], "elliptic-lit"))
    with pd.option_context("display.width", 160, "display.max_rows", 500):
        print(pd.concat(tables).round(3).to_string(index=False))


if __name__ == "__main__":
    main()
