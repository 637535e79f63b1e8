"""``aligntune tune`` and ``aligntune tune-all``: Optuna studies per aligner and regime."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from tuner.cli.args import (
    DEFAULT_STORAGE,
    add_compute_option,
    add_escape_cost_option,
    add_tracking_options,
    add_truth_option,
    comma_list,
    finite_non_negative_float,
    noise_pair,
    non_negative_float,
    non_negative_int,
    positive_int,
)
from tuner.errors import StudyError
from tuner.optimize.defaults import (
    DEFAULT_HOLDOUT_FAMILIES,
    DEFAULT_TUNE_NOISE,
    DEFAULT_TUNE_OBJECTIVE,
    DEFAULT_TUNE_SEEDS,
)
from tuner.optimize.trial_record import TrialRecord


def _fraction(text: str) -> float:
    value = non_negative_float(text)
    if value > 1.0:
        raise argparse.ArgumentTypeError(f"got {value}; expected a fraction in [0, 1]")
    return value


def _holdout(text: str) -> int | tuple[str, ...]:
    if text.strip().lstrip("-").isdigit():
        return int(text)
    return tuple(name.strip() for name in text.split(",") if name.strip())


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=positive_int, required=True,
                   help="new trials to run in this invocation (over all workers)")
    p.add_argument("--storage", default=DEFAULT_STORAGE,
                   help=f"Optuna storage URL or journal:PATH (default {DEFAULT_STORAGE})")
    p.add_argument("--sampler", default="tpe", help="tpe, gp, cmaes, random or nsga2")
    p.add_argument("--pruner", default="median", help="median, halving or none")
    p.add_argument("--seed", type=non_negative_int, default=0, help="sampler and hold-out seed")
    p.add_argument("--scans", type=Path,
                   help="folder of scan CSVs (default: the tuning suite, the bundled eight "
                        "plus 36 generated scans, written once under $ALIGNTUNE_CACHE_DIR)")
    add_truth_option(p)
    p.add_argument("--holdout", type=_holdout, default=2,
                   help="number of whole scans to hold out, or their names (default 2)")
    p.add_argument("--seeds", type=positive_int, default=DEFAULT_TUNE_SEEDS,
                   help="runs per scenario (every aligner under noise, else stochastic ones; "
                        f"default {DEFAULT_TUNE_SEEDS})")
    p.add_argument("--n-workers", type=positive_int, default=1,
                   help="worker processes on the same storage")
    p.add_argument("--objective", choices=["expected_s", "score"], default=DEFAULT_TUNE_OBJECTIVE,
                   help="expected_s (default: minimise expected seconds per die) or score "
                        "(the paper's data-profile score)")
    p.add_argument("--objectives", type=comma_list, default=None,
                   help="'success,time' for a Pareto front (overrides --objective)")
    p.add_argument("--failure-cost-s", type=finite_non_negative_float, default=60.0,
                   help="seconds charged per detected failed alignment (default 60: one "
                        "operator rescue)")
    add_escape_cost_option(p)
    p.add_argument("--min-success", type=_fraction, default=None,
                   help="configs whose 95 %% success lower bound is below P are infeasible "
                        "(samplers tpe, nsga2, gp)")
    p.add_argument("--noise", type=noise_pair, default=DEFAULT_TUNE_NOISE,
                   help="meter noise REL,ABS_W on measurements (default 0.01,1e-9; 0,0: none)")
    p.add_argument("--holdout-families", type=_holdout, default=DEFAULT_HOLDOUT_FAMILIES,
                   help="generated families held out whole, a count or names (default "
                        f"{DEFAULT_HOLDOUT_FAMILIES}; needs a suite with manifest.yaml)")
    add_compute_option(p)
    p.add_argument("--heartbeat-s", type=positive_int, default=None,
                   help="database heartbeat (s): a trial silent for twice this is failed on "
                        "the next run (default $ALIGNTUNE_HEARTBEAT_S or 30)")
    add_tracking_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--physics", default="ideal",
                   help="piezo physics of the simulated card: ideal (default), realistic "
                        "or FILE.yaml; recorded in the study and its export")
    p.add_argument("--margin-v", type=non_negative_float, default=None,
                   help="approach margin in V for HS-A/LS-A (default the regime's, 111); "
                        "the study's regime becomes e.g. HS-A@24")
    from tuner.cli.benchmark import add_array_options, die_seeds

    add_array_options(p, "0-35", "with --channels: training dies, a seed range A-B "
                      "(default 0-35) or a count K")
    p.add_argument("--heldout-dies", type=die_seeds, default=die_seeds("1000-1035"),
                   help="with --channels: held-out dies, a seed range A-B (default 1000-1035)")


def _add_wafer_options(p: argparse.ArgumentParser) -> None:
    """``tune --wafer`` and its options (checked by ``StudyConfig.validate``: one line, exit 2)."""
    p.add_argument("--wafer", action="store_true",
                   help="tune for wafer runs: minimise expected seconds per wafer (with "
                        "--failure-cost-s) over simulated wafers seeded with --seed")
    p.add_argument("--wafer-dies", type=int, default=50,
                   help="with --wafer: dies per wafer, the first of the probe order (default 50)")
    p.add_argument("--wafers", type=int, default=2,
                   help="with --wafer: training wafers 0..K-1 (default 2)")
    p.add_argument("--heldout-wafers", type=int, default=1,
                   help="with --wafer: held-out wafers 1000..1000+M-1, recorded, never "
                        "optimised (default 1)")
    p.add_argument("--prior", default="affine",
                   help="with --wafer: spatial prior none, affine (default) or gp")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tune`` and ``tune-all``."""
    p = sub.add_parser("tune", help="tune one aligner for one regime with Optuna")
    p.add_argument("--algorithm", required=True, help="aligner name, e.g. fix_grad")
    p.add_argument("--regime", required=True,
                   help="HS-H, HS-NH, LS-H, LS-NH, HS-A or LS-A (HS-A@M: margin M V)")
    p.add_argument("--study-name", help="default <algorithm>-<regime>; an existing study resumes")
    _add_common(p)
    _add_wafer_options(p)
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("tune-all", help="tune every aligner x regime")
    p.add_argument("--algorithms", type=comma_list, help="comma-separated (default: all)")
    p.add_argument("--regimes", type=comma_list, help="comma-separated (default: the paper's four)")
    _add_common(p)
    p.set_defaults(func=cmd_tune_all)


def study_config(args: argparse.Namespace, algorithm: str, regime: str,
                 name: str | None) -> Any:
    """The checked :class:`~tuner.optimize.config.StudyConfig` of ``tune``'s flags.

    Maps flags to fields (the CLI's defaults: the default tuning suite; a wafer
    study's own objective unless ``--objective``/``--objectives`` is given) and
    calls :func:`tuner.optimize.config.build_study_config`, which checks them all.
    """
    from tuner.optimize.config import build_study_config

    scans = args.scans
    if scans is None:
        from tuner.sim.world_files import default_suite_dir

        scans = default_suite_dir()  # written on first use (load_scenarios), after the checks
    objectives = tuple(args.objectives) if args.objectives else (args.objective,)
    if (getattr(args, "wafer", False) and not args.objectives
            and args.objective == DEFAULT_TUNE_OBJECTIVE):
        objectives = None  # the wafer study's objective (expected s per wafer)
    return build_study_config(
        algorithm, regime, args.storage, margin_v=args.margin_v, study_name=name,
        physics=args.physics, sampler=args.sampler, seed=args.seed, seeds=args.seeds,
        pruner=args.pruner, objectives=objectives, compute=args.compute,
        failure_cost_s=args.failure_cost_s, escape_cost_s=args.escape_cost_s,
        min_success=args.min_success, noise=tuple(args.noise),
        **({"heartbeat_s": args.heartbeat_s} if args.heartbeat_s is not None else {}),
        # the problem set (tuner.optimize.problems.problem_set picks the fields of its kind)
        wafer=getattr(args, "wafer", False), scans_dir=scans, holdout=args.holdout,
        holdout_families=args.holdout_families, truth=args.truth,
        channels=args.channels, die_rotation_mrad=args.die_rotation_mrad,
        loopback=args.loopback, train_dies=(args.dies[0], args.dies[-1]),
        heldout_dies=(args.heldout_dies[0], args.heldout_dies[-1]),
        wafer_dies=getattr(args, "wafer_dies", 50), train_wafers=getattr(args, "wafers", 2),
        heldout_wafers=getattr(args, "heldout_wafers", 1),
        prior=getattr(args, "prior", "affine"),
    )


#: The former name of :func:`study_config`.
_config = study_config


def preflight(config: Any, tracking_uri: str | None, tracking: bool) -> None:
    """Check every value :func:`tuner.optimize.run.run_study` will use, writing nothing.

    The study's values first (:meth:`StudyConfig.validate`), then the tracking and
    storage URIs (unreachable servers fail in seconds), then the scans and the
    hold-out. ``run_study`` checks again; this lets the CLI fail before its
    progress bar is drawn and before any study, run or database file exists.

    Raises:
        AligntuneError: the first bad value, named in one line.
    """
    from tuner.optimize.config import load_scenarios
    from tuner.optimize.storage import check_storage
    from tuner.tracking.uris import check_tracking_uri, resolve_tracking_uri

    config.validate()
    if tracking:
        check_tracking_uri(resolve_tracking_uri(tracking_uri))
    check_storage(config.storage)
    config.fresh_split(load_scenarios(config))


def _run(args: argparse.Namespace, config: Any) -> None:
    import optuna
    from tqdm import tqdm

    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the bar and the report say it all

    from tuner.optimize.run import drop_interrupt_tracebacks, run_study

    drop_interrupt_tracebacks()

    preflight(config, args.tracking_uri, not args.no_tracking)
    # disable=None: the bar is drawn only when stderr is a terminal
    with tqdm(total=args.trials, desc=config.name, unit="trial",
              disable=True if args.quiet else None, file=sys.stderr) as bar:
        def progress(done: int, asked: int) -> None:
            bar.update(done - bar.n)

        try:
            outcome = run_study(config, args.trials, args.n_workers, args.tracking_uri,
                                tracking=not args.no_tracking, progress=progress)
        except KeyboardInterrupt:
            bar.close()
            raise KeyboardInterrupt(f"interrupted; completed trials of {config.name!r} are "
                                    "kept, rerun the same command to resume") from None
    print(report(outcome))


def cmd_tune(args: argparse.Namespace) -> int:
    """``aligntune tune``: one study; bad input fails before anything is written."""
    if args.margin_v is not None:
        from tuner.eval.regimes import APPROACH_REGIMES, base_regime_name

        if base_regime_name(args.regime) not in APPROACH_REGIMES:
            raise StudyError(
                f"--margin-v {args.margin_v:g} is for an approach regime; got --regime "
                f"{args.regime!r}, expected one of {', '.join(APPROACH_REGIMES)}"
            )
    _run(args, study_config(args, args.algorithm, args.regime, args.study_name))
    return 0


def cmd_tune_all(args: argparse.Namespace) -> int:
    from algorithms import REGISTRY
    from tuner.eval.regimes import PAPER_REGIMES, get_regime

    kind = "single" if args.channels is None else "array"
    algorithms = args.algorithms or REGISTRY.of_kind(kind)
    regimes = args.regimes or list(PAPER_REGIMES)
    for name in algorithms:
        REGISTRY[name]
    for regime in regimes:
        get_regime(regime)
    if args.margin_v is not None and not any(
            get_regime(r).hysteresis == "approach" for r in regimes):
        raise StudyError(
            f"--margin-v {args.margin_v:g} is for the approach regimes; --regimes "
            f"{','.join(regimes)} has none (add HS-A or LS-A)"
        )
    configs = [_config(args, name, regime, None) for name in algorithms for regime in regimes]
    for config in configs:  # every study's values, before the first one starts
        preflight(config, args.tracking_uri, not args.no_tracking)
    for config in configs:
        _run(args, config)
    return 0


def _fmt(value: Any, spec: str) -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
        return format(value, spec)
    return "-"


#: Under the tune table: which of the chosen trial's figures to believe.
WINNERS_CURSE = ("the tuned row won on the training scans, so its train figures are "
                 "optimistic (winner's curse); believe its held-out figures")


def _with_ci(attrs: dict[str, Any], name: str, spec: str, ci_name: str | None = None) -> str:
    """``value [low, high]`` of a trial attr and its ``<name>_ci95_low/high`` (``-`` if missing)."""
    from tuner.tracking.names import read_metric

    stem = ci_name or name
    return (f"{_fmt(attrs.get(name), spec)} "
            f"[{_fmt(read_metric(attrs, f'{stem}_ci95_low'), spec)}, "
            f"{_fmt(read_metric(attrs, f'{stem}_ci95_high'), spec)}]")


def _held_out(attrs: dict[str, Any]) -> str:
    """The study's held-out scans, or its held-out wafers (a wafer study)."""
    if attrs.get("wafer"):
        count = attrs["wafer"]["heldout_wafers"]
        return f"wafers 1000-{999 + count}" if count else "none"
    return ", ".join(attrs.get("holdout_datasets") or []) or "none"


def _wafer_report(attrs: dict[str, Any], rows: list[tuple[str, Any]],
                  parent_run_id: str | None) -> list[str]:
    """The paper-default vs tuned table of a wafer study (expected s per wafer)."""
    w = attrs["wafer"]
    lines = [f"wafer study: {w['train_wafers']} training wafers x {w['dies']} dies, "
             f"{w['heldout_wafers']} held out (wafers 1000+), prior {w['prior']}, campaign seed "
             f"{w['campaign_seed']}; objective expected s/wafer, failure cost "
             f"{_fmt(attrs.get('failure_cost_s'), 'g')} s",
             "| | trial | expected s/wafer | held-out s/wafer | failures/wafer | "
             "held-out failures/wafer | align s/wafer | steps/die |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for label, trial in rows:
        if trial is None:
            lines.append(f"| {label} | - | - | - | - | - | - | - |")
            continue
        a = TrialRecord.from_trial(trial).metrics
        lines.append(
            f"| {label} | {trial.number} | {_fmt(a.get('expected_s_per_wafer'), '.2f')} | "
            f"{_fmt(a.get('heldout_expected_s_per_wafer'), '.2f')} | "
            f"{_fmt(a.get('failures_per_wafer'), '.2f')} | "
            f"{_fmt(a.get('heldout_failures_per_wafer'), '.2f')} | "
            f"{_fmt(a.get('time_s_per_wafer'), '.2f')} | {_fmt(a.get('mean_steps'), '.1f')} |")
    if parent_run_id:
        lines.append(f"MLflow parent run: {parent_run_id}")
    return lines


def report(outcome: Any) -> str:
    """Trial counts and the paper-default vs tuned table of a study."""
    import optuna

    from tuner.optimize.study import best_trial, paper_default_trial

    study = outcome.study
    states = optuna.trial.TrialState
    counts = {s.name.lower(): len(outcome.trials(s)) for s in (states.COMPLETE, states.PRUNED,
                                                                 states.FAIL)}
    lines = [
        f"study {study.study_name}: {outcome.n_new_trials} new trials in {outcome.wall_s:.1f} s "
        f"({counts['complete']} complete, {counts['pruned']} pruned, {counts['fail']} failed "
        f"in total); held out: {_held_out(study.user_attrs)}"
    ]
    if len(study.directions) > 1:
        lines.append("Pareto front (success rate, median time s):")
        for trial in study.best_trials:
            lines.append(f"  trial {trial.number}: {trial.values[0]:.3f}, {trial.values[1]:.3f}")
        best = best_trial(study)
        if best is not None:
            lines.append(f"best (highest success rate, then shortest time; what export "
                         f"picks): trial {best.number}")
        return "\n".join(lines)
    rows = [("paper default", paper_default_trial(study)), ("tuned (best)", best_trial(study))]
    attrs = study.user_attrs
    if attrs.get("wafer"):
        return "\n".join(lines + _wafer_report(attrs, rows, outcome.parent_run_id))
    families = ", ".join(attrs.get("holdout_families") or []) or "none"
    noise = attrs.get("noise") or [0.0, 0.0]
    lines.append(f"held-out families: {families}; objective {','.join(attrs.get('objectives', []))}"
                 f"; failure cost {_fmt(attrs.get('failure_cost_s'), 'g')} s; noise "
                 f"{noise[0]:g} rel + {noise[1]:g} W; seeds {attrs.get('seeds', '-')}")
    lines.append("| | trial | train s/die [95 % CI] | held-out s/die [95 % CI] | train success "
                 "[95 % CI] | held-out success [95 % CI] | train score | held-out score | "
                 "median time (s) | steps |")
    lines.append("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for label, trial in rows:
        if trial is None:
            lines.append(f"| {label} | - | - | - | - | - | - | - | - | - |")
            continue
        a = TrialRecord.from_trial(trial).metrics
        lines.append(
            f"| {label} | {trial.number} | {_with_ci(a, 'expected_s_per_die', '.2f')} | "
            f"{_with_ci(a, 'heldout_expected_s_per_die', '.2f')} | "
            f"{_with_ci(a, 'success_rate', '.1%', 'success')} | "
            f"{_with_ci(a, 'heldout_success_rate', '.1%', 'heldout_success')} | "
            f"{_fmt(a.get('train_score'), '.4f')} | {_fmt(a.get('heldout_score'), '.4f')} | "
            f"{_fmt(a.get('median_time_s'), '.3f')} | {_fmt(a.get('mean_steps'), '.1f')} |"
        )
    lines.append(WINNERS_CURSE)
    if outcome.parent_run_id:
        lines.append(f"MLflow parent run: {outcome.parent_run_id}")
    return "\n".join(lines)
