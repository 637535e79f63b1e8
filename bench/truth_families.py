"""Success per family on a generated world, and Ref-Coarse+Fine on its lit windows, per truth.

Reads the ``results.csv`` of ``aligntune benchmark --scans WORLD --truth T`` runs (one
folder per truth), joins them with the world's ``manifest.yaml`` on ``dataset`` and
classes each window from that truth (``tuner.eval.windows``: lit when its truth maximum
is >= 10 % of the scan's brightest reading). Prints, per truth, the per-family success
table (% of all windows) and the success on lit windows with every lit failure listed.

Example::

    aligntune scans generate --n 45 --seed 7 --out /tmp/w45
    aligntune benchmark --scans /tmp/w45 --truth generator --regimes HS-H,HS-NH --jobs 1 \
        --no-tracking --out /tmp/gen
    aligntune benchmark --scans /tmp/w45 --truth scan ... --out /tmp/scan
    python bench/truth_families.py --scans /tmp/w45 generator=/tmp/gen scan=/tmp/scan
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tuner.eval.windows import scan_floor_w, window_class  # noqa: E402
from tuner.sim.scans import read_scan  # noqa: E402
from tuner.sim.scenarios import build_suite  # noqa: E402
from tuner.sim.world_files import read_manifest  # noqa: E402

NAMES = {"ref_coarse": "Ref-Coarse", "ref_coarse_fine": "Ref-Coarse+Fine", "cross": "Cross Scan",
         "local_bo": "Local BO", "global_bo": "Global BO", "var_grad": "Var-Grad",
         "fix_grad": "Fix-Grad", "cost_aware_bo": "Cost-aware BO †", "peak_fit": "Peak-Fit †"}


def window_classes(scans: Path, truth: str) -> pd.Series:
    """Each scenario's class (lit / dark / ambiguous) under ``truth``."""
    stats = {}
    for row in read_manifest(scans):
        power_w = read_scan(scans / row["file"]).power_w
        stats[row["dataset"]] = (float(np.max(power_w)), scan_floor_w(power_w))
    return pd.Series({s.scenario_id: window_class(s.max_power_w, *stats[s.dataset])
                      for s in build_suite(scans, truth=truth)}, name="window_class")


def family_table(results: pd.DataFrame, regime: str) -> str:
    frame = results[results["regime"] == regime]
    pivot = frame.pivot_table(index="algorithm", columns="family", values="success",
                              aggfunc="mean") * 100
    pivot["all"] = frame.groupby("algorithm")["success"].mean() * 100
    pivot["time (a.u.)"] = frame.groupby("algorithm")["time_au"].mean()
    pivot["steps"] = frame.groupby("algorithm")["steps"].mean()
    order = [a for a in NAMES if a in pivot.index]
    header = "| Algorithm | " + " | ".join(pivot.columns) + " |"
    lines = [header, "|" + "---|" * (len(pivot.columns) + 1)]
    for algorithm in order:
        cells = [f"{v:.2f}" if c == "time (a.u.)" else f"{v:.1f}"
                 for c, v in pivot.loc[algorithm].items()]
        lines.append(f"| {NAMES[algorithm]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=Path, required=True, help="the world (with manifest)")
    parser.add_argument("--aligner", default="ref_coarse_fine", help="aligner of the lit count")
    parser.add_argument("runs", nargs="+", help="TRUTH=BENCHMARK_DIR, e.g. generator=/tmp/gen")
    args = parser.parse_args()
    family = {r["dataset"]: r["family"] for r in read_manifest(args.scans)}
    for item in args.runs:
        truth, _, folder = item.partition("=")
        results = pd.read_csv(Path(folder) / "results.csv")
        results["family"] = results["dataset"].map(family)
        results = results.join(window_classes(args.scans, truth), on="scenario_id")
        windows = results["scenario_id"].nunique()
        print(f"\n## truth = {truth}: {windows} windows of {len(family)} scans")
        lit_only = results[results["window_class"] == "lit"]
        per_family = lit_only.drop_duplicates("scenario_id")["family"].value_counts()
        for regime in sorted(results["regime"].unique()):
            print(f"\n### {regime}: success (%) per family, mean time (a.u.) and steps, "
                  "all windows\n")
            print(family_table(results, regime))
            print(f"\n### {regime}: the same on lit windows only "
                  f"({', '.join(f'{f} {n}' for f, n in sorted(per_family.items()))})\n")
            print(family_table(lit_only, regime))
        mine = results[(results["algorithm"] == args.aligner)
                       & (results["regime"] == results["regime"].iloc[0])]
        counts = mine["window_class"].value_counts().to_dict()
        lit = mine[mine["window_class"] == "lit"]
        print(f"\nwindow classes: {counts}")
        print(f"{args.aligner} on lit windows: {int(lit['success'].sum())}/{len(lit)} = "
              f"{100 * lit['success'].mean():.2f} %")
        for _, r in lit[~lit["success"].astype(bool)].iterrows():
            print(f"  failed: {r['scenario_id']} ({r['family']}): accuracy {r['accuracy']:.3f}, "
                  f"final ({r['final_x']:g}, {r['final_y']:g}) V, max {r['max_power_w']:.3g} W")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
