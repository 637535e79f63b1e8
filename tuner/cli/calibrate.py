"""``aligntune calibrate``: measure a bench's timing constants and write them as a regime file.

``--bench BENCH.yaml`` runs the designed motion pattern
(:func:`tuner.eval.motion_fit.calibration_pattern`) on the instruments, timing each
move to its settled readback; ``--from-trace TRACE.jsonl`` reads the latencies an
``align --bench --trace-out`` run recorded. Either way the moves are fitted
(:func:`tuner.eval.motion_fit.fit_motion`), the fit is printed, optionally plotted
(``--plot PNG``), and written as a regime file (``--out``, atomically) that every
``--regime`` / ``--regimes`` option accepts.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from tuner.cli.args import int_at_least, non_negative_float
from tuner.errors import CliError

#: Strategies ``--hysteresis`` may force (default: detect compensated vs reset).
HYSTERESIS_CHOICES = ("compensated", "reset", "approach")


def cmd_calibrate(args: argparse.Namespace) -> int:
    """``aligntune calibrate``: time moves, fit Eq. 2-3, print, plot, write the regime."""
    from tuner.eval.motion_fit import fit_motion
    from tuner.eval.regime_files import parse_regime_file, write_regime_file

    _check_args(args)
    started_s = time.perf_counter()
    io_s = None
    if args.bench is not None:
        samples, where, io_s = _measure_bench(args)
    else:
        samples, where = read_trace_samples(args.from_trace), f"trace {args.from_trace}"
    measured_s = time.perf_counter() - started_s
    fit = fit_motion(samples, args.hysteresis, args.margin_v or 0.0)
    regime = parse_regime_file({
        "name": args.name, "slew_v_per_s": round(fit.slew_v_per_s, 6),
        "settle_s": round(max(fit.settle_s, 0.0), 9), "hysteresis": fit.hysteresis,
        "margin_v": fit.margin_v, "seconds_per_au": args.seconds_per_au,
        "source": f"aligntune calibrate from {where} at {_utc_now()}",
        "calibration": {**fit.record(), "measured_s": round(measured_s, 3),
                        "readback_io_s": io_s,
                        "readback_io_in_settle": bool(args.include_io or io_s is None)},
    }, "the fitted regime")
    write_regime_file(args.out, regime)
    print(f"calibrated {where}: {fit.n_moves} moves in {measured_s:.2f} s")
    print(fit.table())
    if args.plot is not None:
        from tuner.report.calibration_plot import plot_motion_fit

        plot_motion_fit(samples, fit, args.plot, title=f"{args.name}: {where}")
        print(f"wrote {args.plot}")
    print(f"wrote {args.out} (regime {args.name!r}: --regime {args.out})")
    return 0


def _check_args(args: argparse.Namespace) -> None:
    if args.plot is not None and args.plot.suffix.lower() != ".png":
        raise CliError(f"--plot {str(args.plot)!r}: expected a .png file name")
    if args.out.suffix.lower() not in (".yaml", ".yml"):
        raise CliError(f"--out {str(args.out)!r}: expected a .yaml file name (a regime file)")
    if args.out.is_dir():
        raise CliError(f"--out {str(args.out)!r} is a folder; expected the regime file to write")
    if not args.out.absolute().parent.is_dir():
        raise CliError(f"--out {str(args.out)!r} points into missing folder "
                       f"{str(args.out.absolute().parent)!r}; expected an existing folder")
    if args.margin_v is not None and args.hysteresis != "approach":
        raise CliError(f"--margin-v {args.margin_v:g} is for --hysteresis approach; "
                       f"got --hysteresis {args.hysteresis}")
    if args.hysteresis == "approach" and args.margin_v is None:
        raise CliError("--hysteresis approach needs --margin-v M (the approach margin in V)")
    from tuner.eval.regime_files import parse_regime_file
    from tuner.eval.regimes import refuse_builtin_name

    # The name and conversion before any move: a bad one must not cost a calibration run.
    source = "calibrate --name/--seconds-per-au"
    refuse_builtin_name(parse_regime_file(
        {"name": args.name, "slew_v_per_s": 1.0, "settle_s": 0.0, "hysteresis": "compensated",
         "seconds_per_au": args.seconds_per_au}, source), source)


def _measure_bench(args: argparse.Namespace) -> tuple[list[Any], str, float]:
    """Run the designed pattern on the bench; the timed moves, a label, the readback I/O (s)."""
    from algorithms.hardware import check_plan, open_bench_stage, read_bench
    from tuner.eval.motion_fit import calibration_pattern

    bench = read_bench(args.bench)
    axes = bench.axes
    with open_bench_stage(bench) as stage:
        start_v = stage.position_v
        pattern = calibration_pattern((axes.x.min_v, axes.x.max_v), (axes.y.min_v, axes.y.max_v),
                                      start_v, args.lengths, args.repeats, args.seed)
        check_plan(bench, pattern)  # inside the limits before the first move
        samples, io_s = time_moves(stage, pattern, args.include_io)
    print(f"readback I/O {io_s * 1e3:.3g} ms per move (median), "
          + ("kept in the latencies (--include-io)" if args.include_io
             else "taken off the latencies"))
    return samples, f"bench {args.bench}", io_s


def time_moves(
    stage: Any, targets_v: list[tuple[float, float]], include_io: bool = False
) -> tuple[list[Any], float]:
    """Move ``stage`` through ``targets_v``, timing each move to its verified readback.

    After every move the readback alone is timed once more (no move pending); unless
    ``include_io``, the median of those I/O times is taken off every latency, so the
    settle fitted is the controller's and not the link's.

    Returns:
        Each move's verified start, end and latency; the median readback I/O (s).
    """
    from tuner.eval.motion_fit import MoveSample

    raw, io_s = [], []
    for x_v, y_v in targets_v:
        before_v = stage.position_v
        stage.move_to(x_v, y_v)
        raw.append((before_v, stage.position_v, stage.move_latencies_s[-1]))
        io_s.append(stage.time_readback_s())
    overhead_s = statistics.median(io_s) if io_s else 0.0
    taken_s = 0.0 if include_io else overhead_s
    return [MoveSample(a, b, latency_s - taken_s) for a, b, latency_s in raw], overhead_s


def write_trace(path: Path, trace: Any) -> None:
    """``align --bench --trace-out``: one JSON line per move (from, to, latency), atomically."""
    from algorithms.files import atomic_write_text

    lines, before = [], list(trace.start_v)
    for move, latency_s in zip(trace.moves_v, trace.move_latency_s):
        lines.append(json.dumps({"from_v": before, "to_v": list(move), "latency_s": latency_s}))
        before = list(move)
    atomic_write_text(path, "".join(line + "\n" for line in lines))


def read_trace_samples(path: Path) -> list[Any]:
    """The timed moves of a ``--trace-out`` file.

    Raises:
        CliError: unreadable file, or a line that is not a timed move (named by number).
    """
    from tuner.eval.motion_fit import MoveSample

    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CliError(f"--from-trace {str(path)!r}: cannot read: {exc}") from None
    samples = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            sample = MoveSample(_pair(record["from_v"]), _pair(record["to_v"]),
                                float(record["latency_s"]))
        except (ValueError, KeyError, TypeError, RecursionError):  # deep nesting: not a move
            raise CliError(
                f"--from-trace {str(path)!r} line {number}: {line[:80]!r}; expected "
                '{"from_v": [x, y], "to_v": [x, y], "latency_s": s} (align --bench --trace-out)'
            ) from None
        samples.append(sample)
    return samples


def _pair(value: Any) -> tuple[float, float]:
    x_v, y_v = (float(v) for v in value)
    if not (math.isfinite(x_v) and math.isfinite(y_v)):
        raise ValueError("not finite")
    return (x_v, y_v)


def _utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``calibrate``."""
    p = sub.add_parser("calibrate", help="fit a bench's slew and settle; write a regime file")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--bench", type=Path, help="bench YAML: run the designed motion pattern")
    where.add_argument("--from-trace", type=Path,
                       help="TRACE.jsonl from align --bench --trace-out: fit its latencies")
    p.add_argument("--out", type=Path, required=True, help="the regime file to write (.yaml)")
    p.add_argument("--name", default="bench", help="the regime's name (default bench)")
    p.add_argument("--hysteresis", choices=HYSTERESIS_CHOICES,
                   help="the strategy to fit (default: compensated or reset, whichever fits)")
    p.add_argument("--margin-v", type=non_negative_float,
                   help="the approach margin in V (with --hysteresis approach)")
    p.add_argument("--seconds-per-au", type=non_negative_float,
                   help="the a.u. conversion to record (default the paper's)")
    p.add_argument("--plot", type=Path, help="write the fit and its residuals to this PNG")
    p.add_argument("--lengths", type=int_at_least(2), default=8,
                   help="move lengths per axis of the pattern (default 8)")
    p.add_argument("--repeats", type=int_at_least(1), default=2,
                   help="times each up-and-down pair is made (default 2)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="order of the pattern's pairs")
    p.add_argument("--include-io", action="store_true",
                   help="with --bench: keep the readback I/O in the settle (what a move costs "
                        "through this link) instead of taking its median off")
    p.set_defaults(func=cmd_calibrate)
