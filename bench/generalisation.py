"""Tuned vs paper default where nobody tuned: training scans, held-out families, a fresh world.

For each aligner x regime, runs a short study with ``aligntune tune``'s defaults
(expected seconds per die, 60 s failure cost, 1 % + 1 nW meter noise, two seeds,
the default tuning suite with two generated families and two scans held out),
takes its best trial, and evaluates it beside the paper default, under the
study's noise and seeds, on

(a) the training scans, (b) the held-out families' scans only, and (c) a
generated world drawn with a seed never used in tuning (default 7, 54 scans, six
per family; the tuning suite's seed is 2026).

Prints one markdown table (success %, mean time s, expected s/die) per study and,
with ``--study-seeds 0,1,...``, runs one study per seed (each seed holds out other
families) and ends with a line per aligner x regime: on how many studies the tuned
config was no worse than the paper default on each set. ``--csv`` writes every row.

Example::

    python bench/generalisation.py --algorithms fix_grad --regimes HS-H --trials 30
    python bench/generalisation.py --algorithms fix_grad --regimes HS-H --study-seeds 0,1,2,3,4,5

A long study (Local BO: minutes per trial) can be kept and grown over several
invocations with ``--storage-dir DIR``; ``--trials 0`` then evaluates what is there.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import optuna
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tuner.cli.main import build_parser  # noqa: E402
from tuner.cli.tune import study_config  # noqa: E402
from tuner.eval.cost import expected_cost  # noqa: E402
from tuner.eval.evaluate import evaluate  # noqa: E402
from tuner.optimize.gate import study_settings  # noqa: E402
from tuner.optimize.run import run_study  # noqa: E402
from tuner.optimize.study import best_trial  # noqa: E402
from tuner.sim.scenarios import build_suite  # noqa: E402
from tuner.sim.world_files import read_manifest, write_world  # noqa: E402


def _figures(algorithm: str, params: dict, scenarios: list, study) -> dict[str, float]:
    settings, seeds, failure_cost_s = study_settings(study)
    results = evaluate({algorithm: params}, scenarios, settings, seeds=seeds).results
    cost = expected_cost(results, failure_cost_s)
    return {"success_pct": 100 * (1 - cost["failure_rate"]), "mean_time_s": cost["mean_time_s"],
            "expected_s_per_die": cost["expected_s_per_die"],
            "expected_s_low": cost["expected_s_low"], "expected_s_high": cost["expected_s_high"]}


#: Trials a study counts as run (complete or pruned).
FINISHED = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)


def run_one(algorithm: str, regime: str, trials: int, seed: int, world: list, folder: Path,
            extra: list[str], truth: str = "generator") -> list[dict]:
    argv = ["tune", "--algorithm", algorithm, "--regime", regime, "--trials", str(max(trials, 1)),
            "--storage", f"sqlite:///{folder / 'optuna.db'}", "--seed", str(seed),
            "--no-tracking", "--quiet", "--truth", truth, *extra]
    args = build_parser().parse_args(argv)
    config = study_config(args, algorithm, regime, None)  # tune's flags -> build_study_config
    started = time.perf_counter()
    if trials:
        study = run_study(config, trials, tracking=False).study
    else:  # --trials 0: evaluate the study a previous invocation left in --storage-dir
        study = optuna.load_study(study_name=config.name, storage=config.storage)
    wall_s = time.perf_counter() - started
    best = best_trial(study)
    params = best.user_attrs["aligner_params"]
    suite = build_suite(config.scans_dir, truth=truth)
    families = set(study.user_attrs.get("holdout_families") or [])
    family_of = {str(r["dataset"]): str(r["family"]) for r in read_manifest(config.scans_dir)}
    train = set(study.user_attrs["train_datasets"])
    sets = {
        "(a) training scans": [s for s in suite if s.dataset in train],
        f"(b) held-out families ({', '.join(sorted(families))})":
            [s for s in suite if family_of.get(s.dataset) in families],
        "(c) fresh world": world,
    }
    rows = []
    for where, scenarios in sets.items():
        for label, config_params in (("tuned", params), ("paper default", {})):
            rows.append({"algorithm": algorithm, "regime": regime, "set": where,
                         "config": label, "trial": best.number if label == "tuned" else 0,
                         "scenarios": len(scenarios), "study_wall_s": round(wall_s, 1),
                         "study_trials": len(study.get_trials(states=FINISHED)),
                         **_figures(algorithm, config_params, scenarios, study)})
    return rows


def markdown(frame: pd.DataFrame) -> str:
    lines = ["| aligner | regime | set | config | success % | mean time (s) | "
             "expected s/die [95 % CI] |", "|---|---|---|---|---:|---:|---:|"]
    for _, r in frame.iterrows():
        lines.append(f"| {r['algorithm']} | {r['regime']} | {r['set']} | {r['config']} "
                     f"(trial {r['trial']}) | {r['success_pct']:.1f} | {r['mean_time_s']:.2f} | "
                     f"{r['expected_s_per_die']:.2f} [{r['expected_s_low']:.2f}, "
                     f"{r['expected_s_high']:.2f}] |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithms", default="fix_grad,var_grad,local_bo")
    parser.add_argument("--regimes", default="HS-H,HS-NH")
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--study-seeds", default="0",
                        help="study seeds, comma-separated (tune --seed: sampler and hold-out)")
    parser.add_argument("--world-seed", type=int, default=7, help="fresh world (not 2026)")
    parser.add_argument("--world-n", type=int, default=54, help="fresh world's scans")
    parser.add_argument("--truth", choices=("generator", "scan"), default="generator",
                        help="ground truth of the generated scans (tune --truth)")
    parser.add_argument("--csv", type=Path)
    parser.add_argument("--storage-dir", type=Path,
                        help="keep the studies here (resumed by the next invocation; "
                             "--trials 0 only evaluates them); default: a temporary folder")
    parser.add_argument("tune_args", nargs="*", help="extra 'tune' arguments after --")
    args = parser.parse_args()
    if args.world_seed == 2026:
        parser.error("--world-seed 2026 is the tuning suite's seed; pick another")
    if args.trials < 0:
        parser.error(f"--trials {args.trials}; expected 0 (evaluate only) or more")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_world(folder / "world", args.world_n, args.world_seed)
        world = build_suite(folder / "world", truth=args.truth)
        studies = args.storage_dir or folder
        for algorithm in args.algorithms.split(","):
            for regime in args.regimes.split(","):
                for seed in (int(v) for v in args.study_seeds.split(",")):
                    study_dir = studies / f"{algorithm}-{regime}-s{seed}"
                    study_dir.mkdir(parents=True, exist_ok=True)
                    new = run_one(algorithm, regime, args.trials, seed, world, study_dir,
                                  args.tune_args, args.truth)
                    rows += [{**row, "study_seed": seed} for row in new]
                    print(f"study seed {seed}:\n{markdown(pd.DataFrame(new))}", flush=True)
                    if args.csv:  # after every study: an interrupted run keeps what it measured
                        pd.DataFrame(rows).to_csv(args.csv, index=False)
    frame = pd.DataFrame(rows)
    print(tally(frame))
    walls = frame.groupby(["algorithm", "regime", "study_seed"])["study_wall_s"].first()
    print(f"study wall time (s): {walls.to_dict()}")
    return 0


def tally(frame: pd.DataFrame) -> str:
    """Per aligner x regime x set: studies where tuned <= paper default (expected s/die)."""
    lines = ["| aligner | regime | set | tuned no worse | tuned - default s/die, mean (min, max) |",
             "|---|---|---|---:|---:|"]
    frame = frame.assign(set=frame["set"].str.replace(r"^\(b\) held-out families.*",
                                                      "(b) held-out families", regex=True))
    for (algorithm, regime, where), group in frame.groupby(["algorithm", "regime", "set"],
                                                           sort=False):
        pivot = group.pivot(index="study_seed", columns="config", values="expected_s_per_die")
        gap = pivot["tuned"] - pivot["paper default"]
        lines.append(f"| {algorithm} | {regime} | {where} | {int((gap <= 0).sum())}/{len(gap)} "
                     f"| {gap.mean():+.2f} ({gap.min():+.2f}, {gap.max():+.2f}) |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
