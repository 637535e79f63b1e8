"""One search-path figure per failure cause (``docs/failures.md``).

For each ``cause=scenario_id`` given, the chosen aligners (default Peak-Fit,
Fix-Grad, Robust-Fit) run once on that window (HS-H motion model, meter
noiseless, seed 0, as ``bench/bench_verdicts.py``) and their paths are drawn
over the window's ground-truth power map
(:func:`tuner.report.plots.plot_search_paths`); the title gives each run's
accuracy (final power over the window's maximum) and verdict. Writes
``<out>/failure_<cause>.png``.

Usage::

    PYTHONPATH=. python bench/failure_paths.py --scans DIR --out docs/failures \\
        wrong_lobe=two_lobe_s1_003_x060_y120 ripple_trap=fringes_s1_032_x000_y000 ...
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from algorithms.base import make_aligner
from tuner.eval.regimes import get_regime
from tuner.report.plots import plot_search_paths
from tuner.sim.probe_card import SimulatedStage
from tuner.sim.scans import bundled_scans_dir
from tuner.sim.scenarios import get_scenario


def draw_case(
    cause: str, scenario_id: str, scans_dir: Path, algorithms: list[str], regime_name: str,
    out_dir: Path,
) -> Path:
    """Run ``algorithms`` on ``scenario_id`` and draw their paths; return the PNG written."""
    scenario = get_scenario(scenario_id, scans_dir)
    motion = get_regime(regime_name).motion
    paths, notes = {}, []
    for name in algorithms:
        stage = SimulatedStage(scenario, seed=0)
        trace = make_aligner(name, motion=motion).run(stage, seed=0)
        accuracy = stage.true_power_w(*trace.final_v) / scenario.max_power_w
        paths[name] = [trace.start_v, *trace.moves_v]
        verdict = trace.verdict
        label = verdict.verdict + (f" {verdict.reason}" if verdict.reason else "")
        label += f", rung {verdict.rung}" if verdict.rung else ""
        notes.append(f"{name} {accuracy:.2f} ({label}, {trace.steps} steps)")
    title = f"{cause.replace('_', ' ')}: {scenario_id} ({regime_name})\n" + "; ".join(notes)
    return plot_search_paths(scenario.grid_w, paths, out_dir / f"failure_{cause}.png",
                             title=title)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="+", help="cause=scenario_id")
    parser.add_argument("--scans", type=Path, default=None, help="scan folder (default: bundled)")
    parser.add_argument("--algorithms", default="peak_fit,fix_grad,robust_fit")
    parser.add_argument("--regime", default="HS-H")
    parser.add_argument("--out", type=Path, default=Path("docs/failures"))
    args = parser.parse_args(argv)
    for case in args.cases:
        cause, sep, scenario_id = case.partition("=")
        if not sep or not cause or not scenario_id:
            print(f"error: case {case!r}: expected cause=scenario_id", file=sys.stderr)
            return 2
        written = draw_case(cause, scenario_id, args.scans or bundled_scans_dir(),
                            args.algorithms.split(","), args.regime, args.out)
        print(written)
    return 0


if __name__ == "__main__":
    sys.exit(main())
