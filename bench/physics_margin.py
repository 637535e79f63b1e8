"""Final position error vs approach margin under the realistic piezo model.

Part 1 (open loop, replayed): each aligner's commanded moves on the bundled
suite (ideal card, seed 0) are replayed through :class:`tuner.sim.physics.PiezoCard`
under each hysteresis strategy: reset (paper H), approach at several margins,
compensated (paper NH). Prints the RMS position error (actual - commanded) over
the final moves and over all moves, and the HS time of each strategy relative
to HS-NH on the same traces; writes ``docs/physics_margin.png``. Run twice per
strategy: the realistic model (hysteresis + 1 % model error + creep) and
hysteresis + model error alone (creep off), so the plot separates the two.

Part 2 (closed loop, ``--aligners``): the aligners themselves on the ideal and
the realistic card in HS-NH, HS-H and HS-A (``--speed LS``: the LS regimes;
margins from ``--margins-closed``): success, accuracy, RMS final position
error, time ratio to NH.

Run: ``.venv/bin/python bench/physics_margin.py [--scenarios N] [--aligners ...]``
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from algorithms import make_aligner
from algorithms.motion import MotionModel
from tuner.eval.regimes import REGIMES
from tuner.sim.physics import REALISTIC, PhysicsConfig, PiezoCard
from tuner.sim.probe_card import SimulatedStage
from tuner.sim.scenarios import build_suite

MARGINS_V = (0.0, 2.0, 4.0, 8.0, 12.0, 16.0, 24.0, 32.0, 48.0, 64.0, 90.0, 111.0)
HS = REGIMES["HS-NH"]


def replay(config: PhysicsConfig, motion: MotionModel, moves: list[tuple[float, float]],
           seed: int) -> np.ndarray:
    """Actual positions of a replayed commanded sequence, ``(n, 2)`` V."""
    card = PiezoCard(config, motion, seed=seed)
    return np.array([card.move(x, y) for x, y in moves])


def strategies() -> list[tuple[str, float, MotionModel]]:
    base = {"slew_v_per_s": HS.slew_v_per_s, "settle_s": HS.settle_s}
    out = [("reset", 0.0, MotionModel(**base, hysteresis="reset")),
           ("compensated", 0.0, MotionModel(**base, hysteresis="compensated"))]
    out += [("approach", m, MotionModel(**base, hysteresis="approach", margin_v=m))
            for m in MARGINS_V]
    return out


def part1(scenarios, aligners: list[str], out_png: Path) -> None:
    traces = {name: [make_aligner(name).run(SimulatedStage(s), seed=0).moves_v
                     for s in scenarios] for name in aligners}
    models = {"realistic": REALISTIC,
              "no creep": REALISTIC.model_copy(update={"creep_gamma": 0.0})}
    table: dict[tuple[str, str, str, float], tuple[float, float, float]] = {}
    nh = HS.motion
    for model_name, config in models.items():
        for label, margin, motion in strategies():
            for name, runs in traces.items():
                final_err, all_err, time_s, nh_s = [], [], 0.0, 0.0
                for index, moves in enumerate(runs):
                    actual = replay(config, motion, moves, seed=index)
                    errors = np.hypot(*(actual - np.array(moves)).T)
                    final_err.append(errors[-1])
                    all_err.extend(errors)
                    time_s += motion.move_times_s(np.array(moves)).sum()
                    nh_s += nh.move_times_s(np.array(moves)).sum()
                rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
                table[(model_name, name, label, margin)] = (rms(final_err), rms(all_err),
                                                            time_s / nh_s)
    print("RMS position error (V) of the final move / of every move, and HS time / HS-NH time")
    for (model_name, name, label, margin), (final, every, ratio) in table.items():
        tag = f"{label}{'' if label != 'approach' else f' m={margin:g}'}"
        print(f"  {model_name:10} {name:9} {tag:16} final {final:7.3f}  all {every:7.3f}"
              f"  time x{ratio:5.2f}")
    plot(table, aligners, out_png)


def plot(table, aligners: list[str], out_png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, model_name in zip(axes, ("realistic", "no creep")):
        for index, name in enumerate(aligners):
            colour = f"C{index}"
            margins = [m for m in MARGINS_V]
            errors = [table[(model_name, name, "approach", m)][0] for m in margins]
            ax.plot([max(m, 0.5) for m in margins], errors, "o-", color=colour,
                    label=f"{name}: approach")
            ax.axhline(table[(model_name, name, "reset", 0.0)][0], color=colour, ls="--",
                       label=f"{name}: reset")
            ax.axhline(table[(model_name, name, "compensated", 0.0)][0], color=colour, ls=":",
                       label=f"{name}: compensated")
        ax.axhline(0.2, color="k", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("approach margin (V; 0 V drawn at 0.5)")
        ax.set_title(f"{model_name} P-I model, HS settle")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("RMS final position error (V)")
    axes[1].legend(fontsize=7, ncol=1, loc="upper right")
    fig.suptitle("Final position error vs approach margin (bundled suite, 72 scenarios)")
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    print(f"wrote {out_png}")


def part2(scenarios, aligners: list[str], margins: list[float], speed: str = "HS") -> None:
    from tuner.eval.evaluate import EvaluationSettings, run_one

    regimes = [REGIMES[f"{speed}-NH"], REGIMES[f"{speed}-H"]]
    regimes += [replace(REGIMES[f"{speed}-A"], name=f"{speed}-A{m:g}", margin_v=m)
                for m in margins]
    print("closed loop, compute excluded (motion time only), seed 0")
    print(f"  {'aligner':9} {'physics':9} {'regime':9} {'success':>8} {'accuracy':>9}"
          f" {'pos_err_rms':>12} {'time_s':>8} {'x NH':>6}")
    for name, physics in ((a, p) for a in aligners for p in (None, REALISTIC)):
        settings = EvaluationSettings(regimes=(), compute="excluded", physics=physics)
        aligner = make_aligner(name)
        rows = []
        for scenario in scenarios:
            rows += run_one(aligner, scenario, 0, settings, regimes).rows
        label = "ideal" if physics is None else physics.name
        nh_time = np.mean([r["time_s"] for r in rows if r["regime"] == f"{speed}-NH"])
        for regime in regimes:
            mine = [r for r in rows if r["regime"] == regime.name]
            success = np.mean([r["success"] for r in mine])
            accuracy = np.mean([r["accuracy"] for r in mine])
            err = float(np.sqrt(np.mean([r["position_error_v"] ** 2 for r in mine])))
            t = np.mean([r["time_s"] for r in mine])
            print(f"  {name:9} {label:9} {regime.name:9} {100 * success:7.1f}%"
                  f" {100 * accuracy:8.2f}%"
                  f" {err:12.3f} {t:8.4f} {t / nh_time:6.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=72, help="first N of the suite")
    parser.add_argument("--replay", nargs="*", default=["fix_grad", "var_grad", "cross"])
    parser.add_argument("--aligners", nargs="*", default=[])
    parser.add_argument("--margins-closed", nargs="*", type=float, default=[12.0, 48.0])
    parser.add_argument("--speed", choices=("HS", "LS"), default="HS", help="closed-loop regimes")
    parser.add_argument("--out", type=Path, default=Path("docs/physics_margin.png"))
    args = parser.parse_args()
    scenarios = build_suite()[: args.scenarios]
    started = time.perf_counter()
    if args.replay:
        part1(scenarios, args.replay, args.out)
    if args.aligners:
        part2(scenarios, args.aligners, args.margins_closed, args.speed)
    print(f"wall {time.perf_counter() - started:.1f} s (shared machine)")


if __name__ == "__main__":
    main()
