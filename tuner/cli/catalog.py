"""``aligntune scenarios`` and ``aligntune regimes``: what a benchmark runs on."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tuner.cli.args import add_truth_option


def cmd_scenarios(args: argparse.Namespace) -> int:
    """Print the scenario suite built from the scans (table or CSV)."""
    import pandas as pd

    from tuner.sim.scenarios import build_suite

    scenarios = build_suite(args.scans, truth=args.truth)
    table = pd.DataFrame(
        [
            {
                "scenario_id": s.scenario_id,
                "dataset": s.dataset,
                "offset_x": s.offset_x,
                "offset_y": s.offset_y,
                "max_power_w": s.max_power_w,
                "peak_x": s.peak_x,
                "peak_y": s.peak_y,
            }
            for s in scenarios
        ]
    )
    if args.format == "csv":
        sys.stdout.write(table.to_csv(index=False))
    else:
        sys.stdout.write(table.to_string(index=False, float_format=lambda v: f"{v:.4g}") + "\n")
    return 0


def cmd_regimes(args: argparse.Namespace) -> int:
    """Print the timing constants of every regime (table or JSON)."""
    from tuner.eval.regimes import REGIMES, SECONDS_PER_AU, regimes_json

    if args.format == "json":
        print(regimes_json())
        return 0
    print(f"{'regime':8} {'slew_v_per_s':>13} {'settle_s':>10} {'hysteresis':>11} {'margin_v':>9}")
    for regime in REGIMES.values():
        margin = f"{regime.margin_v:9.3g}" if regime.hysteresis == "approach" else f"{'-':>9}"
        print(
            f"{regime.name:8} {regime.slew_v_per_s:13.6g} {regime.settle_s:10.6g} "
            f"{regime.hysteresis:>11} {margin}"
        )
    print(f"1 a.u. = {SECONDS_PER_AU:g} s")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``scenarios`` and ``regimes``."""
    p = sub.add_parser("scenarios", help="list the scenario suite built from scans")
    p.add_argument("--scans", type=Path, help="folder of scan CSVs (default: bundled)")
    p.add_argument("--format", choices=["table", "csv"], default="table")
    add_truth_option(p)
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("regimes", help="print the hardware timing constants")
    p.add_argument("--format", choices=["table", "json"], default="table")
    p.set_defaults(func=cmd_regimes)
