"""What one Fix-Grad trial costs on tuning suites of 8 + n scans (``tune``'s defaults).

Sizes the default tuning suite (``DEFAULT_SUITE_SIZE`` in
:mod:`tuner.sim.world_files`, ``docs/scan_world.md``). For each suite (the bundled
eight plus ``n`` generated scans, seed 2026) it runs unpruned Fix-Grad trials, HS-H,
with ``tune``'s production defaults (expected seconds per die, 1 % + 1 nW noise,
two seeds, two families and two scans held out; held-out scenarios scored every
trial, as ``tune`` does) and prints the median trial wall time from Optuna's
start/complete stamps.

The baseline, measured in the same run on the 8 + 18 suite, is the objective as it
was before this script: every intermediate value the pruner reads computed with a
bootstrap interval (``cost_metrics``), which was most of a trial's time.

Run: ``.venv/bin/python bench/bench_tuning_trial.py [--sizes 18,27,36,54] [--trials 5]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

import optuna

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tuner.optimize import objective as objective_module  # noqa: E402
from tuner.optimize.config import build_study_config  # noqa: E402
from tuner.optimize.run import run_study  # noqa: E402
from tuner.sim.world_files import write_tuning_suite  # noqa: E402


def _bootstrap_partial_value(self, partial):  # the objective before the point estimate
    return objective_module.cost_metrics(partial, self.config.failure_cost_s)["expected_s_per_die"]


def trial_seconds(suite: Path, storage_dir: Path, trials: int) -> tuple[float, int, int]:
    """Median wall time of ``trials`` unpruned Fix-Grad trials, after one warm-up trial.

    Returns:
        (median seconds, training scenarios, held-out scenarios).
    """
    config = build_study_config("fix_grad", "HS-H", f"sqlite:///{storage_dir / 'optuna.db'}",
                                production=True, pruner="none", scans_dir=suite)
    run_study(config, 1, tracking=False)  # warm-up: surfaces reconstructed and cached
    outcome = run_study(config, trials, tracking=False)
    done = outcome.study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))[-trials:]
    seconds = [(t.datetime_complete - t.datetime_start).total_seconds() for t in done]
    attrs = outcome.study.user_attrs
    n_train = 9 * len(attrs["train_datasets"])
    n_heldout = 9 * len(attrs["holdout_datasets"])
    return statistics.median(seconds), n_train, n_heldout


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="18,27,36,54", help="generated scans per suite")
    parser.add_argument("--trials", type=int, default=5, help="timed trials per suite")
    args = parser.parse_args()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sizes = [int(v) for v in args.sizes.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        suites = {}
        for n in sorted({18, *sizes}):
            suites[n] = root / f"suite-{n}"
            write_tuning_suite(suites[n], n=n)
        original = objective_module.Objective._partial_value
        objective_module.Objective._partial_value = _bootstrap_partial_value
        try:
            (root / "baseline").mkdir()
            base_s, n_train, n_held = trial_seconds(suites[18], root / "baseline", args.trials)
        finally:
            objective_module.Objective._partial_value = original
        rows.append(("8 + 18, bootstrap per report (baseline)", n_train, n_held, base_s))
        for n in sizes:
            (root / f"run-{n}").mkdir()
            seconds, n_train, n_held = trial_seconds(suites[n], root / f"run-{n}", args.trials)
            rows.append((f"8 + {n}", n_train, n_held, seconds))
    print(
        "| suite | training scenarios | held-out scenarios | median trial s | ratio to baseline |"
    )
    print("|---|---:|---:|---:|---:|")
    for label, n_train, n_held, seconds in rows:
        print(f"| {label} | {n_train} | {n_held} | {seconds:.3f} | {seconds / base_s:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
