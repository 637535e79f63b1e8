"""Verdicts against the truth: success on lit windows, undetected failures, dark windows.

For each aligner x regime, on the bundled suite or a folder of scans (a generated
world), every window is classed from its scan's ground truth
(:func:`tuner.eval.windows.window_class`: lit / dark / ambiguous, never shown to
the aligner), the aligner runs once (meter noiseless, compute time measured) and
the run is judged against the truth (success: >= 95 % of the window's maximum).
Prints, per aligner x regime:

- per family (the scan name before ``_s<seed>``; ``bundled`` for the paper's eight):
  lit windows, success on them (%), undetected failures (failed and verdict ``ok``,
  % of lit), dark windows and the share reported ``no_light`` (%), the same for
  ambiguous windows, mean time (a.u.) over every window and over lit windows;
- the verdict confusion matrix on lit windows (success x verdict), the
  suspect reasons and how many runs each recovery rung ended;
- then per aligner x regime the expected seconds per die
  (:func:`tuner.eval.cost.expected_cost`: 60 s a detected failure, 600 s an
  undetected one).

Usage::

    PYTHONPATH=. python bench/bench_verdicts.py [--scans DIR] [--regimes HS-H,HS-NH]
        [--algorithms robust_fit,peak_fit,fix_grad] [--params '{"peak_fit": {...}}']
        [--rows OUT.csv] [--compute measured|excluded] [--from-rows OUT.csv]

Compute time is measured, so a.u. figures vary a little on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

import pandas as pd

from algorithms.base import make_aligner
from tuner.eval.cost import expected_cost
from tuner.eval.evaluate import SUCCESS_RATIO
from tuner.eval.regimes import SECONDS_PER_AU, get_regime, time_trace
from tuner.eval.windows import scan_floor_w, window_class
from tuner.sim.probe_card import SimulatedStage
from tuner.sim.scans import bundled_scans_dir, list_scan_files, read_scan
from tuner.sim.scenarios import build_suite


def family_of(dataset: str) -> str:
    """A generated scan's family (``dim_s4141_008`` -> ``dim``); bundled scans: ``bundled``."""
    match = re.match(r"(.+)_s\d+_\d+$", dataset)
    return match.group(1) if match else "bundled"


def scan_classes(scans_dir: Path) -> dict[str, tuple[float, float]]:
    """Each scan's brightest reading and floor (W), by scan name."""
    out = {}
    for path in list_scan_files(scans_dir):
        scan = read_scan(path)
        out[scan.name] = (float(scan.power_w.max()), scan_floor_w(scan.power_w))
    return out


def run_rows(
    scans_dir: Path, algorithms: list[str], regimes: list[str], params: dict[str, Any],
    compute: str = "measured",
) -> pd.DataFrame:
    """One row per aligner x regime x window: truth class, success, verdict, time."""
    suite = build_suite(scans_dir)
    peaks = scan_classes(scans_dir)
    rows = []
    for name in algorithms:
        for regime_name in regimes:
            regime = get_regime(regime_name)
            aligner = make_aligner(name, params.get(name, {}), motion=regime.motion)
            for scenario in suite:
                peak_w, floor_w = peaks[scenario.dataset]
                stage = SimulatedStage(scenario, seed=0)
                trace = aligner.run(stage, seed=0)
                final_w = stage.true_power_w(*trace.final_v)
                accuracy = final_w / scenario.max_power_w if scenario.max_power_w > 0 else 0.0
                verdict = trace.verdict
                rows.append({
                    "algorithm": name, "regime": regime_name,
                    "scenario_id": scenario.scenario_id,
                    "family": family_of(scenario.dataset),
                    "window_class": window_class(scenario.max_power_w, peak_w, floor_w),
                    "steps": trace.steps, "accuracy": accuracy,
                    "success": accuracy >= SUCCESS_RATIO,
                    "verdict": verdict.verdict, "verdict_reason": verdict.reason,
                    "rung": verdict.rung, "at_stroke_edge": verdict.at_stroke_edge,
                    "time_au": time_trace(trace, regime, compute).time_au,
                })
    return pd.DataFrame(rows)


def family_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per family (and ``all``): lit, success %, undetected %, dark / ambiguous, no_light %, a.u."""
    out = []
    for family, group in [("all", rows), *rows.groupby("family")]:
        lit = group[group.window_class == "lit"]
        dark = group[group.window_class == "dark"]
        ambiguous = group[group.window_class == "ambiguous"]
        undetected = lit[~lit.success & (lit.verdict == "ok")]
        out.append({
            "family": family, "windows": len(group), "lit": len(lit),
            "success_lit_pct": 100.0 * lit.success.mean() if len(lit) else float("nan"),
            "undetected_pct_lit": 100.0 * len(undetected) / len(lit) if len(lit) else float("nan"),
            "dark": len(dark),
            "no_light_pct_dark": 100.0 * (dark.verdict == "no_light").mean()
            if len(dark) else float("nan"),
            "ambiguous": len(ambiguous),
            "no_light_pct_amb": 100.0 * (ambiguous.verdict == "no_light").mean()
            if len(ambiguous) else float("nan"),
            "mean_au": group.time_au.mean(), "mean_au_lit": lit.time_au.mean(),
        })
    return pd.DataFrame(out)


def confusion(rows: pd.DataFrame) -> pd.DataFrame:
    """Lit windows: success x verdict counts."""
    lit = rows[rows.window_class == "lit"]
    table = pd.crosstab(lit.success.map({True: "success", False: "failure"}), lit.verdict)
    return table.reindex(columns=["ok", "suspect", "no_light"], fill_value=0)


def cost_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per aligner x regime: lit success, failures (undetected), dark ``no_light``, expected s/die.

    Expected seconds per die is :func:`tuner.eval.cost.expected_cost` at its
    defaults (60 s per detected failure, 600 s per undetected one).
    """
    out = []
    for (name, regime), group in rows.groupby(["algorithm", "regime"], sort=False):
        priced = group.assign(time_s=group.time_au * SECONDS_PER_AU)
        cost = expected_cost(priced)
        lit = group[group.window_class == "lit"]
        dark = group[group.window_class == "dark"]
        out.append({
            "algorithm": name, "regime": regime,
            "success_lit_pct": 100.0 * lit.success.mean(),
            "failures": int((~lit.success).sum()),
            "undetected": int((~lit.success & (lit.verdict == "ok")).sum()),
            "dark_no_light": f"{int((dark.verdict == 'no_light').sum())} / {len(dark)}",
            "mean_steps": group.steps.mean(), "mean_au": group.time_au.mean(),
            "expected_s_per_die": cost["expected_s_per_die"],
        })
    return pd.DataFrame(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=Path, default=None, help="scan folder (default: bundled)")
    parser.add_argument("--algorithms", default="robust_fit,peak_fit,fix_grad")
    parser.add_argument("--regimes", default="HS-H,HS-NH")
    parser.add_argument("--params", default="{}", help="JSON {aligner: {param: value}}")
    parser.add_argument("--rows", type=Path, default=None, help="write every row to this CSV")
    parser.add_argument("--compute", choices=("measured", "excluded"), default="measured",
                        help="charge the measured compute time, or none (motion only)")
    parser.add_argument("--from-rows", type=Path, default=None,
                        help="print the tables of a --rows CSV instead of running")
    args = parser.parse_args(argv)
    scans_dir = args.scans or bundled_scans_dir()
    if args.from_rows is not None:
        rows = pd.read_csv(args.from_rows, keep_default_na=False)
        rows["success"] = rows.success.astype(str) == "True"
        for column in ("steps", "accuracy", "time_au"):
            rows[column] = pd.to_numeric(rows[column])
    else:
        rows = run_rows(scans_dir, args.algorithms.split(","), args.regimes.split(","),
                        json.loads(args.params), args.compute)
    if args.rows is not None and args.from_rows is None:
        rows.to_csv(args.rows, index=False)
    pd.set_option("display.width", 200)
    for (name, regime), group in rows.groupby(["algorithm", "regime"], sort=False):
        print(f"\n## {name} {regime} ({scans_dir})")
        print(family_table(group).to_string(index=False, float_format=lambda v: f"{v:.2f}"))
        print("confusion (lit windows):")
        print(confusion(group).to_string())
        reasons = group[group.verdict == "suspect"].verdict_reason.value_counts()
        print("suspect reasons:", {k: int(v) for k, v in reasons.items()})
        rungs = group[group.rung.fillna("") != ""].rung.value_counts()
        print(f"rungs (of {len(group)} runs):", {k: int(v) for k, v in rungs.items()})
        lit_fail = group[(group.window_class == "lit") & ~group.success]
        if len(lit_fail):
            print("lit failures:", ", ".join(
                f"{r.scenario_id}({r.accuracy:.2f},{r.verdict})" for r in lit_fail.itertuples()))
    print("\n## expected cost (lit and dark windows)")
    print(cost_table(rows).to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
