"""``aligntune export`` (tuned trial -> config file) and ``aligntune align`` (config -> run).

:func:`add_parser` registers both subcommands; bad values raise
:class:`~tuner.errors.CliError` (and the other ``AligntuneError`` subclasses),
which :func:`tuner.cli.main.main` prints as one line with exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from algorithms.config import plain
from tuner.cli import bench
from tuner.cli.args import DEFAULT_STORAGE, noise_pair, non_negative_int, number_pair
from tuner.errors import CliError

DEFAULT_REGIME = "HS-H"
#: Window offsets (V) used with ``--scan`` when ``--window`` is not given: the centre.
CENTRE_WINDOW_V = (60, 60)


def _window(text: str) -> tuple[int, int]:
    return number_pair(text, int, "two integer offsets in volts, X,Y (e.g. 60,60)")




def cmd_export(args: argparse.Namespace) -> int:
    """``aligntune export``: one study (best or ``--trial``) or ``--all``; registry options
    (``--register``, ``--from-registry``) in :mod:`tuner.cli.registry`."""
    from tuner.cli import registry
    from tuner.export import DEFAULT_EXPORT_DIR, export_all, export_trial
    from tuner.tracking.uris import check_tracking_uri

    registry.check_options(args)
    if args.tracking_uri is not None:  # asked for by name: unreachable is an error, not a note
        check_tracking_uri(args.tracking_uri)
    if args.from_registry is not None:
        return registry.fetch(args)
    if args.all:
        if args.study_name or args.trial is not None:
            raise CliError(
                "--all exports every study's best trial; expected no --study-name or --trial"
            )
        if args.against is not None:
            raise CliError("--against gates one study; expected it with --study-name, not --all")
        if args.out is not None and args.out.exists() and not args.out.is_dir():
            raise CliError(f"--out {str(args.out)!r} is a file; --all writes a folder of "
                           "configs (expected a folder, new or existing)")
        index = export_all(args.storage, args.out or DEFAULT_EXPORT_DIR, args.force,
                           args.tracking_uri, args.allow_regression, args.require)
        print(index.summary())
        return 0
    if not args.study_name:
        raise CliError("expected --study-name NAME (or --all)")
    if args.out is not None and args.out.is_dir():
        raise CliError(f"--out {str(args.out)!r} is a folder; expected the config file to "
                       "write (e.g. runs/exports/NAME.yaml)")
    from tuner.errors import GateError

    try:
        result = export_trial(args.storage, args.study_name, args.trial, args.out, args.force,
                              args.tracking_uri, args.against, args.allow_regression,
                              args.require)
    except GateError as exc:  # the table on stdout, then the one-line refusal (exit 2)
        print(getattr(exc, "table", ""))
        if args.register:
            raise registry.refused(exc) from None
        raise
    print(result.summary())
    if args.register:
        print(registry.register(result, args.tracking_uri))
    if result.gate is not None and result.gate.verdict == "no_evidence":
        print("aligntune: warning: gate verdict no_evidence: exported without evidence that "
              "the tuned config beats the paper default (--require better refuses this)",
              file=sys.stderr)
    return 0




def _scan_scenario(scan_path: Path, window: tuple[int, int] | None) -> Any:
    from tuner.sim.scans import read_scan
    from tuner.sim.scenarios import make_scenario, reading_floor_w, window_offsets_v
    from tuner.sim.surfaces import cached_surface

    offset_x, offset_y = window or CENTRE_WINDOW_V
    scan = read_scan(scan_path)
    surface = cached_surface(scan)
    try:
        return make_scenario(surface, offset_x, offset_y,
                             scan_floor_w=reading_floor_w(scan.power_w))
    except ValueError as exc:
        raise CliError(
            f"--window {offset_x},{offset_y}: {exc}; expected offsets such as "
            f"{', '.join(f'{v},{v}' for v in window_offsets_v())}"
        ) from None


def load_stage_scenario(args: argparse.Namespace) -> Any:
    """The scenario named by ``--scenario`` or cut from ``--scan``."""
    if args.scan is not None:
        if args.scans is not None:
            raise CliError(
                "--scans picks the suite for --scenario; expected it without --scan"
            )
        return _scan_scenario(args.scan, args.window)
    if args.window is not None:
        raise CliError("--window cuts a window of --scan; expected it with --scan CSV")
    from tuner.sim.scenarios import get_scenario

    return get_scenario(args.scenario, args.scans)


def align_summary(config_path: Path, row: dict[str, Any], regime: str) -> dict[str, Any]:
    """The JSON summary of one run (units in the key names), its verdict and window class."""
    from tuner.eval.runs import VERDICT_COLUMNS

    keys = (
        "algorithm", "scenario_id", "dataset", "offset_x", "offset_y", "seed", "final_x",
        "final_y", "measured_power_w", "final_power_w", "max_power_w", "accuracy", "success",
        "steps", "time_s", "time_au", "motion_s", "compute_s", "error",
        "actual_final_x", "actual_final_y", "position_error_v", *VERDICT_COLUMNS,
    )
    summary = {"config": str(config_path), "regime": regime}
    summary.update({key: plain(row[key], finite=True) for key in keys if key in row})
    summary["error"] = summary["error"] or None
    return summary


def physics_mismatch(recorded: Any, physics: Any) -> str | None:
    """Why the run's physics differs from the config's recorded one (None: the same).

    A config without a recorded physics was tuned on the ideal card (every study
    before ``--physics`` existed, and every ``--physics ideal`` study).
    """
    from tuner.sim.physics import IDEAL

    recorded = IDEAL.model_dump(mode="json") if recorded is None else recorded
    current = physics.model_dump(mode="json")
    if not isinstance(recorded, dict):
        return f"the config records physics {recorded!r}, not a physics mapping"
    if {k: v for k, v in recorded.items() if k != "name"} == {
            k: v for k, v in current.items() if k != "name"}:
        return None
    differs = sorted(k for k in current if k != "name" and recorded.get(k) != current[k])
    return (f"the config was tuned under physics {recorded.get('name', '?')!r}, this run uses "
            f"{physics.name!r} (differs in {', '.join(differs) or 'fields'})")


def _align_regime(args: argparse.Namespace, config: Any) -> Any:
    """The run's regime (``--regime`` name or file, else the config's); warn when its
    constants differ from the ones the config was tuned under."""
    from tuner.eval.regimes import config_regime, get_regime, regime_mismatch

    if args.regime:
        regime = get_regime(args.regime)
    else:
        regime = config_regime(config.regime or DEFAULT_REGIME, config.provenance)
    why = regime_mismatch(config.provenance.get("regime_constants"), regime)
    if why is not None:
        print(f"aligntune: warning: {why}; results may not match the tuned ones",
              file=sys.stderr)
    return regime


def _align_physics(args: argparse.Namespace, config: Any) -> Any:
    """The run's physics (``--physics``); warn on stderr when the config's differs."""
    from tuner.sim.physics import load_physics

    physics = load_physics(args.physics)  # PhysicsConfigError: one line, exit 2
    why = physics_mismatch(config.provenance.get("physics"), physics)
    if why is not None:
        print(f"aligntune: warning: {why}; results may not match the tuned ones",
              file=sys.stderr)
    return physics


def cmd_align(args: argparse.Namespace) -> int:
    """``aligntune align``: run an exported config on a scenario, print JSON."""
    from algorithms.config import read_config
    from tuner.eval.evaluate import EvaluationSettings, run_one
    from tuner.sim.probe_card import MeterNoise

    if args.plot is not None and args.plot.suffix.lower() != ".png":
        raise CliError(f"--plot {str(args.plot)!r}: expected a .png file name")
    config = read_config(args.config)
    run_regime = _align_regime(args, config)
    regime = run_regime.name
    physics = _align_physics(args, config)
    aligner = config.make_aligner()
    scenario = load_stage_scenario(args)
    noise = MeterNoise(*args.noise) if any(v > 0.0 for v in args.noise) else None
    settings = EvaluationSettings(regimes=(regime,), noise=noise,
                                  physics=None if physics.is_ideal else physics)
    outcome = run_one(aligner, scenario, args.seed, settings, [run_regime])
    summary = align_summary(args.config, outcome.rows[0], regime)
    summary["physics"] = physics.name
    if args.plot is not None:
        from tuner.report.plots import plot_search_paths

        moves = [tuple(m) for m in outcome.path["moves"]]
        plot_search_paths(
            scenario.grid_w, {aligner.name: moves}, args.plot,
            title=f"{aligner.name} on {scenario.scenario_id} (seed {args.seed})",
        )
        summary["plot"] = str(args.plot)
    json.dump(summary, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0




def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a tuned trial as an aligner config file")
    p.add_argument("--study-name", help="the study (default name <algorithm>-<regime>)")
    p.add_argument("--all", action="store_true", help="export every study, plus index.yaml")
    p.add_argument("--storage", default=DEFAULT_STORAGE,
                   help=f"Optuna storage URL or journal:PATH (default {DEFAULT_STORAGE})")
    p.add_argument("--trial", type=non_negative_int, help="trial number (default: best)")
    p.add_argument("--out", type=Path,
                   help="file (default runs/exports/<study>.yaml); folder with --all")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.add_argument("--tracking-uri", help="MLflow tracking URI (default: the study's)")
    p.add_argument("--against", type=Path,
                   help="gate on these scans (default: the study's held-out scans and families)")
    p.add_argument("--allow-regression", action="store_true",
                   help="export whatever the gate's verdict (even 'worse')")
    p.add_argument("--require", choices=("no_evidence", "better"), default="no_evidence",
                   help="weakest gate verdict exported: no_evidence (default: refuse only "
                        "'worse', warn on 'no_evidence') or better")
    from tuner.cli import registry

    registry.add_options(p)
    p.set_defaults(func=cmd_export)


def _add_align(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("align", help="run an exported config on a simulated scenario or a bench")
    p.add_argument("--config", type=Path, required=True, help="exported config YAML")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--scan", type=Path, help="scan CSV (window: --window, default centre)")
    where.add_argument("--scenario", help="scenario id of the suite, e.g. scan_01_x060_y060")
    p.add_argument("--scans", type=Path, help="scan CSV folder for --scenario (default bundled)")
    p.add_argument("--window", type=_window, help="window offsets X,Y in volts for --scan")
    p.add_argument("--regime", help=f"timing regime: a name or a regime FILE.yaml (default: "
                   f"the config's, else {DEFAULT_REGIME})")
    p.add_argument("--seed", type=non_negative_int, default=0, help="run seed (default 0)")
    p.add_argument("--noise", type=noise_pair, default=(0.0, 0.0),
                   help="simulated meter noise REL,ABS_W, seeded by --seed (default 0,0)")
    p.add_argument("--plot", type=Path, help="write the search path over the window to PNG")
    p.add_argument("--physics", default="ideal",
                   help="piezo physics of the simulated card: ideal (default), realistic or "
                        "FILE.yaml; warns when the config was tuned under other physics")
    bench.add_align_options(p, where)
    p.set_defaults(func=bench.align_dispatch(cmd_align))


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``export`` and ``align`` on the main parser's subparsers."""
    _add_export(sub)
    _add_align(sub)
