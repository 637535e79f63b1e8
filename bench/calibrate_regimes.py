"""Fit the HS and LS hardware constants to the paper's Table 3.

Ref-Coarse, Ref-Coarse+Fine and Cross spend essentially no compute time, so
their alignment time is motion and settling only. Under Eq. 2-3 a trace's time
is linear in two unknowns per speed:

    time_au = D / (v * s_au) + N * t_settle / s_au

with D the volts travelled (resets included in H) and N the settles. For each
speed (HS, LS) a weighted least-squares fit over 3 aligners x {H, NH} gives
``a = 1 / (v s_au)`` and ``b = t_settle / s_au``; the paper's 100 V/s LS slew
(section 3.3.3) then fixes ``s_au``, and with it every other constant.

Run: ``.venv/bin/python bench/calibrate_regimes.py`` (prints the constants,
the fit and its residuals per cell; ``--markdown`` for docs/calibration.md).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from algorithms import make_aligner
from tuner.eval.regimes import Regime, move_times_s
from tuner.report.benchmark import paper_tables
from tuner.sim.probe_card import SimulatedStage
from tuner.sim.scenarios import build_suite

ALIGNERS = ("ref_coarse", "ref_coarse_fine", "cross")
LS_SLEW_V_PER_S = 100.0  # paper section 3.3.3


def features(moves, start, hysteresis: bool) -> tuple[float, float]:
    """(volts travelled, number of settles) of one trace under Eq. 2-3."""
    distance = Regime("unit-distance", 1.0, 0.0, "reset" if hysteresis else "compensated")
    settles = Regime("unit-settle", 1e300, 1.0, "reset" if hysteresis else "compensated")
    return (
        float(move_times_s(moves, start, distance).sum()),
        float(move_times_s(moves, start, settles).sum()),
    )


def mean_features() -> dict[tuple[str, bool], tuple[float, float]]:
    """Mean (D, N) over the bundled suite per aligner and hysteresis mode."""
    suite = build_suite()
    out = {}
    for name in ALIGNERS:
        aligner = make_aligner(name)
        traces = [aligner.run(SimulatedStage(s), seed=0) for s in suite]
        for hysteresis in (True, False):
            f = np.array([features(t.moves_v, t.start_v, hysteresis) for t in traces])
            out[(name, hysteresis)] = tuple(f.mean(axis=0))
    return out


def fit(feats, paper) -> dict:
    regimes = paper["regimes"]
    table = paper["table3_time_au"]
    result = {"cells": []}
    for speed in ("HS", "LS"):
        rows, targets = [], []
        for name in ALIGNERS:
            for hysteresis in (True, False):
                regime = f"{speed}-{'H' if hysteresis else 'NH'}"
                rows.append(feats[(name, hysteresis)])
                targets.append(table[name][regimes.index(regime)])
        design, target = np.array(rows), np.array(targets)
        weights = 1.0 / target  # relative residuals
        (a, b), *_ = np.linalg.lstsq(design * weights[:, None], target * weights, rcond=None)
        result[speed] = {"a": a, "b": b}
        fitted = design @ np.array([a, b])
        i = 0
        for name in ALIGNERS:
            for hysteresis in (True, False):
                regime = f"{speed}-{'H' if hysteresis else 'NH'}"
                result["cells"].append((name, regime, target[i], fitted[i]))
                i += 1
    seconds_per_au = 1.0 / (LS_SLEW_V_PER_S * result["LS"]["a"])
    result["constants"] = {
        "seconds_per_au": seconds_per_au,
        "LS": {
            "slew_v_per_s": LS_SLEW_V_PER_S,
            "settle_s": result["LS"]["b"] * seconds_per_au,
        },
        "HS": {
            "slew_v_per_s": 1.0 / (result["HS"]["a"] * seconds_per_au),
            "settle_s": result["HS"]["b"] * seconds_per_au,
        },
    }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", action="store_true")
    parser.parse_args()  # --help, and refuses unknown arguments
    feats = mean_features()
    result = fit(feats, paper_tables())
    print(json.dumps(result["constants"], indent=2))
    print()
    print("| aligner | regime | paper (a.u.) | fitted (a.u.) | residual |")
    print("| --- | --- | ---: | ---: | ---: |")
    worst = 0.0
    for name, regime, paper_au, fitted_au in result["cells"]:
        residual = fitted_au / paper_au - 1.0
        worst = max(worst, abs(residual))
        print(f"| {name} | {regime} | {paper_au:.2f} | {fitted_au:.2f} | {residual:+.1%} |")
    print(f"\nworst cell: {worst:.1%} (target: within 5 %)")
    print("\nmean features per trace (volts travelled, settles):")
    for (name, hysteresis), (d, n) in feats.items():
        print(f"  {name:16} {'H ' if hysteresis else 'NH'} D = {d:9.1f} V  N = {n:7.1f}")


if __name__ == "__main__":
    main()
