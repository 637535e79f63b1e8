"""``aligntune emulate`` (the card on a TCP port) and ``aligntune align --bench``
(real instruments).

:func:`add_parsers` registers ``emulate`` and adds ``--bench``, ``--dry-run`` and
``--plan-moves`` to the existing ``align`` command (``--bench`` joins the
``--scan``/``--scenario`` choice). Bad values raise
:class:`~algorithms.errors.AligntuneError` subclasses, which the main entry point
prints as one line with exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from algorithms.errors import AligntuneError
from tuner.cli.args import int_at_least, non_negative_float, number_pair, port_number
from tuner.errors import CliError

#: Moves ``--dry-run`` and the pre-flight check plan: the seed cross-scan's first sweep
#: (7 points with the paper's grid), which no measurement can change.
DEFAULT_PLAN_MOVES = 7


# --- emulate ---------------------------------------------------------------------


def cmd_emulate(args: argparse.Namespace) -> int:
    """``aligntune emulate``: serve the card until Ctrl-C (or ``--duration-s``)."""
    from tuner.sim.emulator import CardEmulator, Fault
    from tuner.sim.probe_card import MeterNoise
    from tuner.sim.scenarios import get_scenario

    try:
        faults = tuple(Fault.parse(text) for text in args.fault or ())
    except ValueError as exc:
        raise CliError(f"--fault: {exc}") from None
    gcs_faults = _gcs_faults(args)
    scenario = get_scenario(args.scenario, args.scans)
    noise = MeterNoise(relative=args.noise_relative) if args.noise_relative else None
    physics, motion = _emulate_physics(args)
    latency = _motion_latency(args, motion)
    emulator = CardEmulator(scenario, host=args.host, port=args.port, faults=faults,
                            controller_max_v=args.controller_max_v, noise=noise, seed=args.seed,
                            physics=physics, motion=motion, motion_latency=latency,
                            piezo=args.piezo, gcs_faults=gcs_faults,
                            gcs_servo_on=args.gcs_servo_on)
    try:
        emulator.start()
    except OSError as exc:
        raise CliError(
            f"cannot listen on {args.host}:{args.port}: {exc.strerror or exc}; "
            "expected a free local port (--port)"
        ) from None
    try:  # the banner inside: a Ctrl-C right after a client read it still stops cleanly
        print(f"emulating {scenario.scenario_id} at {emulator.resource} "
              f"({args.piezo} piezo controller and "
              f"power meter on one port); faults: {', '.join(args.fault or []) or 'none'}; "
              f"physics: {physics.name} ({args.regime}); motion: "
              f"{_latency_text(latency)}; Ctrl-C stops", flush=True)
        deadline = None if args.duration_s is None else time.monotonic() + args.duration_s
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        emulator.stop()
    x_v, y_v = emulator.position_v
    print(f"stopped after {len(emulator.log)} commands; stage at x={x_v:.3f} V, y={y_v:.3f} V",
          flush=True)
    return 0


def _emulate_physics(args: argparse.Namespace) -> tuple[Any, Any]:
    """``--physics`` and the emulated controller's strategy (``--regime``)."""
    from tuner.eval.regimes import get_regime
    from tuner.sim.physics import load_physics

    physics = load_physics(args.physics)  # PhysicsConfigError: one line, exit 2
    return physics, get_regime(args.regime).motion


def _positive_volts(text: str) -> float:
    """An argparse type: a finite voltage > 0 (an output limit)."""
    value = non_negative_float(text)
    if not (0.0 < value < math.inf):
        raise argparse.ArgumentTypeError(f"got {value:g}; expected a finite number of volts > 0")
    return value


def _gcs_faults(args: argparse.Namespace) -> Any:
    """``--gcs-fault`` (with ``--piezo gcs`` only)."""
    from tuner.sim.gcs_dialogue import GcsFaults

    if args.gcs_fault and args.piezo != "gcs":
        raise CliError(f"--gcs-fault {args.gcs_fault[0]}: expected it with --piezo gcs")
    if args.gcs_servo_on and args.piezo != "gcs":
        raise CliError("--gcs-servo-on: expected it with --piezo gcs (the ascii dialogue has "
                       "no servo)")
    try:
        return GcsFaults.parse(tuple(args.gcs_fault or ()))
    except ValueError as exc:
        raise CliError(f"--gcs-fault: {exc}") from None


def latency_pair(text: str) -> tuple[float, float]:
    """An argparse type: ``SLEW_V_PER_S,SETTLE_S`` (``800,0.02``), slew > 0, settle >= 0."""
    expected = "SLEW_V_PER_S,SETTLE_S, e.g. 800,0.02 (800 V/s, 20 ms)"
    slew_v_per_s, settle_s = number_pair(text, float, expected)
    if not (0.0 < slew_v_per_s < math.inf and 0.0 <= settle_s <= 10.0):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected {expected}; slew > 0 V/s and settle in 0-10 s")
    return slew_v_per_s, settle_s


def _motion_latency(args: argparse.Namespace, motion: Any) -> Any:
    """``--motion-latency``: the motion model each move sleeps by (the regime's strategy)."""
    if args.motion_latency is None:
        return None
    from algorithms.motion import MotionModel

    slew_v_per_s, settle_s = args.motion_latency
    return MotionModel(slew_v_per_s, settle_s, motion.hysteresis, motion.margin_v)


def _latency_text(latency: Any) -> str:
    if latency is None:
        return "instant"
    return (f"{latency.slew_v_per_s:g} V/s, settle {latency.settle_s * 1e3:g} ms, "
            f"{latency.hysteresis}")


# --- align --bench ---------------------------------------------------------------


def _latency_stats(values_s: list[float]) -> dict[str, Any]:
    if not values_s:
        return {"n": 0}
    ordered = sorted(values_s)
    p95 = ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]
    return {
        "n": len(values_s),
        "mean_s": statistics.fmean(values_s),
        "median_s": statistics.median(values_s),
        "p95_s": p95,
        "max_s": ordered[-1],
        "total_s": math.fsum(values_s),
    }


def _check_bench_args(args: argparse.Namespace) -> None:
    physics = getattr(args, "physics", "ideal")
    for flag, value in (("--plot", args.plot), ("--window", args.window),
                        ("--scans", args.scans),
                        ("--physics", None if physics == "ideal" else physics)):
        if value is not None:
            raise CliError(
                f"{flag} needs a simulated scenario; expected it without --bench"
            )


def cmd_align_bench(args: argparse.Namespace) -> int:
    """``aligntune align --bench``: run an exported config on the bench, print JSON."""
    from algorithms.config import read_config
    from algorithms.hardware import (
        check_plan,
        open_bench_stage,
        plan_first_moves,
        read_bench,
        run_on_bench,
    )
    from algorithms.verdict import Verdict
    from tuner.eval.regimes import SECONDS_PER_AU
    from tuner.eval.runs import verdict_columns

    _check_bench_args(args)
    config = read_config(args.config)
    aligner = config.make_aligner()
    bench = read_bench(args.bench)
    plan = plan_first_moves(aligner, args.plan_moves, seed=args.seed)
    if args.dry_run:
        json.dump({
            "config": str(args.config), "bench": str(args.bench), "algorithm": aligner.name,
            "dry_run": True, "bounds_v": list(bench.bounds_v), "limits": bench.limits_text(),
            "planned_first_moves_v": [list(m) for m in plan],
            "within_limits": _within(bench, plan),
            "piezo": bench.piezo.resource, "meter": bench.meter.resource,
        }, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    check_plan(bench, plan)  # refuses before anything is opened or moved
    start_s = time.perf_counter()
    with open_bench_stage(bench) as stage:
        trace = run_on_bench(aligner, stage, seed=args.seed)
        if args.trace_out is not None:
            from tuner.cli.calibrate import write_trace

            write_trace(args.trace_out, trace)
        final_power_w = stage.measure()  # one reading at the answer; not a step
        stage.measure_latencies_s.pop()
        wall_s = time.perf_counter() - start_s
        summary = {
            "config": str(args.config), "regime": config.regime, "algorithm": aligner.name,
            "bench": str(args.bench), "instruments": dict(stage.identities),
            "scenario_id": None, "dataset": None, "offset_x": None, "offset_y": None,
            "seed": args.seed, "final_x": trace.final_v[0], "final_y": trace.final_v[1],
            "measured_power_w": max(trace.powers_w, default=None),
            "final_power_w": final_power_w, "max_power_w": None, "accuracy": None,
            "success": None, "steps": trace.steps, "time_s": wall_s,
            "time_au": wall_s / SECONDS_PER_AU, "motion_s": math.fsum(trace.move_latency_s),
            "compute_s": trace.total_compute_s, "error": None,
            "latency": {"move": _latency_stats(trace.move_latency_s),
                        "measure": _latency_stats(trace.measure_latency_s)},
            "readback_max_error_v": stage.max_readback_error_v,
            "retried_queries": len(stage.retried),
            **verdict_columns(trace.verdict or Verdict()),  # what the operator sees
        }
    json.dump(summary, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


def _within(bench: Any, plan: list[tuple[float, float]]) -> bool:
    from algorithms.hardware import check_plan

    try:
        check_plan(bench, plan)
    except AligntuneError:
        return False
    return True


# --- parsers ---------------------------------------------------------------------


def _add_emulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="serve the simulated card as VISA instruments over TCP")
    p.add_argument("--scenario", required=True, help="scenario id, e.g. scan_01_x060_y060")
    p.add_argument("--scans", type=Path, help="scan CSV folder (default bundled)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=port_number, default=5025,
                   help="TCP port (default 5025; 0 picks a free one)")
    p.add_argument("--fault", action="append", metavar="KIND:VALUE[:PREFIX]",
                   help="inject delay:S, drop:N, garble:N or close:N (repeatable)")
    p.add_argument("--controller-max-v", type=_positive_volts, default=150.0,
                   help="the emulated controller's output limit (default 150 V)")
    p.add_argument("--noise-relative", type=non_negative_float, default=0.0,
                   help="relative meter noise (default 0: exact readings)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="noise seed")
    p.add_argument("--duration-s", type=non_negative_float,
                   help="stop after this many seconds (default: at Ctrl-C)")
    p.add_argument("--physics", default="ideal",
                   help="piezo physics of the emulated card: ideal (default), realistic or "
                        "FILE.yaml")
    p.add_argument("--regime", default="HS-NH",
                   help="with --physics: the emulated controller's hysteresis strategy and "
                        "clock, HS-NH (default, inverse-P-I feedforward), HS-H, HS-A[@M], LS-*, "
                        "or a regime FILE.yaml")
    p.add_argument("--piezo", choices=("ascii", "gcs"), default="ascii",
                   help="piezo dialogue: ascii (MDT693-style, default) or gcs (a PI GCS 2 "
                        "subset for PIPython: *IDN?, SVO, SVO?, MOV, MOV?, POS?, ONT?, ERR?, VOL?)")
    p.add_argument("--gcs-fault", action="append", metavar="KIND:N",
                   help="with --piezo gcs: the N-th MOV gets gcs-error:N, servo-off:N or stuck:N")
    p.add_argument("--gcs-servo-on", action="store_true",
                   help="with --piezo gcs: the servos start on (default off, as after power-up)")
    p.add_argument("--motion-latency", type=latency_pair, metavar="SLEW_V_PER_S,SETTLE_S",
                   help="make each move take its time under this slew and settle (real sleeps, "
                        "the --regime's hysteresis strategy), e.g. 800,0.02")
    p.set_defaults(func=cmd_emulate)


def add_align_options(
    align: argparse.ArgumentParser, where: argparse._MutuallyExclusiveGroup
) -> None:
    """Add ``--bench`` (to the ``--scan``/``--scenario`` choice), ``--dry-run``
    and ``--plan-moves``.
    """
    where.add_argument("--bench", type=Path,
                       help="bench YAML: run on VISA instruments (docs/benches/*.yaml)")
    align.add_argument("--dry-run", action="store_true",
                       help="with --bench: print the planned first moves and limits, move nothing")
    align.add_argument("--trace-out", type=Path,
                       help="with --bench: write each move's from, to and latency as JSON lines "
                            "(for aligntune calibrate --from-trace)")
    align.add_argument("--plan-moves", type=int_at_least(1), default=DEFAULT_PLAN_MOVES,
                       help=f"moves checked before a bench run (default {DEFAULT_PLAN_MOVES})")


def align_dispatch(
    simulated: Callable[[argparse.Namespace], int],
) -> Callable[[argparse.Namespace], int]:
    """The ``align`` handler: ``--bench`` runs on instruments, anything else on ``simulated``."""

    def dispatch(args: argparse.Namespace) -> int:
        if args.bench is not None:
            return cmd_align_bench(args)
        if args.dry_run:
            raise CliError("--dry-run plans a bench run; expected it with --bench")
        if args.trace_out is not None:
            raise CliError("--trace-out records a bench run's latencies; expected it with --bench")
        return simulated(args)

    return dispatch


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``emulate`` (``align --bench`` is added by :func:`add_align_options`)."""
    _add_emulate(sub)
