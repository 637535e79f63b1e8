"""Robust-Fit's local phase side by side: the hand-written log-quadratic fit vs scipy's COBYQA.

Both start from the same first light (Peak-Fit's cross seed or grid); the ladder
is off and the local phase's end is not confirmed, so the figures compare the
local phases alone. Prints, per local phase x regime, lit windows, success on
them (%), mean steps and mean time (a.u.), on the bundled suite or a folder of
scans (``--scans``, classed by :func:`tuner.eval.windows.window_class`).

Usage::

    PYTHONPATH=. python bench/bench_local_phase.py [--scans DIR] [--regimes HS-H,HS-NH]

Compute time is measured, so a.u. figures vary a little on a shared machine.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from bench_verdicts import run_rows

from tuner.sim.scans import bundled_scans_dir

#: The local phase alone: no ladder, no confirmation of its end.
LOCAL_ONLY = {"confirm_first": False, "rung_solver_steps": 0, "rung_wide_steps": 0,
              "rung_raster_steps": 0}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=Path, default=None, help="scan folder (default: bundled)")
    parser.add_argument("--regimes", default="HS-H,HS-NH")
    args = parser.parse_args(argv)
    scans_dir = args.scans or bundled_scans_dir()
    out = []
    for phase in ("fit", "cobyqa"):
        params = {"robust_fit": {**LOCAL_ONLY, "local_phase": phase}}
        rows = run_rows(scans_dir, ["robust_fit"], args.regimes.split(","), params)
        for regime, group in rows.groupby("regime", sort=False):
            lit = group[group.window_class == "lit"]
            out.append({"local_phase": phase, "regime": regime, "lit": len(lit),
                        "success_lit_pct": 100.0 * lit.success.mean(),
                        "mean_steps": lit.steps.mean(), "mean_au": lit.time_au.mean()})
    print(f"local phase side by side ({scans_dir})")
    print(pd.DataFrame(out).to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
