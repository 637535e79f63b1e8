"""The physics benchmark table: ideal vs realistic card, from two runs.

Reads the ``results.csv`` of two ``aligntune benchmark`` runs over the same
aligners, regimes and scenarios, one without ``--physics`` (the ideal card) and
one with ``--physics realistic``, and prints markdown tables of, per aligner and
regime, "ideal -> realistic":

* success % (final power >= 95 % of the window's maximum at the *actual* position);
* mean accuracy %;
* time relative to the same card's NH regime of the same speed (HS-NH, LS-NH);
* RMS final position error in V (actual - commanded; 0 on the ideal card);
* the failures' median position error, to tell "landed off the peak" from
  "never found it".

Run (after the two benchmarks, see docs/physics.md)::

    PYTHONPATH=. .venv/bin/python bench/physics_table.py IDEAL/results.csv REAL/results.csv
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from tuner.eval.profiles import order_regimes

LABELS = {"ref_coarse": "Ref-Coarse", "ref_coarse_fine": "Ref-Coarse+Fine", "cross": "Cross",
          "local_bo": "Local BO", "global_bo": "Global BO", "var_grad": "Var-Grad",
          "fix_grad": "Fix-Grad", "cost_aware_bo": "Cost-aware BO", "peak_fit": "peak_fit"}


def per_cell(results: pd.DataFrame) -> pd.DataFrame:
    """Success, accuracy, mean time, RMS position error per aligner x regime."""
    grouped = results.groupby(["algorithm", "regime"])
    table = pd.DataFrame({
        "success_pct": 100.0 * grouped["success"].mean(),
        "accuracy_pct": 100.0 * grouped["accuracy"].mean(),
        "time_s": grouped["time_s"].mean(),
        "pos_err_rms_v": grouped["position_error_v"].apply(
            lambda e: float(np.sqrt(np.mean(np.square(e))))),
    }).reset_index()
    nh = {(a, r.split("-")[0]): t for a, r, t in
          table[table["regime"].str.endswith("-NH")][["algorithm", "regime", "time_s"]].values}
    table["x_nh"] = [t / nh[(a, r.split("-")[0])]
                     for a, r, t in table[["algorithm", "regime", "time_s"]].values]
    return table


def markdown(ideal: pd.DataFrame, real: pd.DataFrame, column: str, fmt: str) -> str:
    regimes = order_regimes(real["regime"])
    algorithms = [a for a in LABELS if a in set(real["algorithm"])]
    lines = ["| aligner | " + " | ".join(regimes) + " |",
             "|---|" + "---|" * len(regimes)]
    for algorithm in algorithms:
        cells = []
        for regime in regimes:
            pick = lambda t: t[(t["algorithm"] == algorithm) & (t["regime"] == regime)]  # noqa
            a, b = pick(ideal)[column], pick(real)[column]
            cells.append(f"{format(a.iloc[0], fmt)} → {format(b.iloc[0], fmt)}"
                         if len(a) and len(b) else "-")
        lines.append(f"| {LABELS[algorithm]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def failures(real_results: pd.DataFrame) -> str:
    """Failed runs under realistic physics: count and median position error."""
    failed = real_results[~real_results["success"].astype(bool)]
    if failed.empty:
        return "no failures"
    summary = failed.groupby(["algorithm", "regime"]).agg(
        n=("success", "size"), median_pos_err_v=("position_error_v", "median"),
        median_accuracy=("accuracy", "median"))
    return summary.to_string()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ideal", type=Path, help="results.csv of the run without --physics")
    parser.add_argument("realistic", type=Path, help="results.csv of --physics realistic")
    args = parser.parse_args()
    ideal_results, real_results = pd.read_csv(args.ideal), pd.read_csv(args.realistic)
    ideal, real = per_cell(ideal_results), per_cell(real_results)
    for title, column, fmt in (("Success %", "success_pct", ".1f"),
                               ("Mean accuracy %", "accuracy_pct", ".2f"),
                               ("Time / NH time of the same speed and card", "x_nh", ".2f"),
                               ("Mean time s", "time_s", ".3g"),
                               ("RMS final position error V", "pos_err_rms_v", ".3f")):
        print(f"\n**{title}** (ideal → realistic)\n")
        print(markdown(ideal, real, column, fmt))
    print("\nFailures under realistic physics (n, median position error V, median accuracy):")
    print(failures(real_results))


if __name__ == "__main__":
    main()
