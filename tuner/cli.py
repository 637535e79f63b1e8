"""The ``aligntune`` command line.

Every error the user can cause prints one line on stderr naming the bad value
and what was expected, and exits with status 2 (no traceback).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import Any, NoReturn

from algorithms.errors import AligntuneError

EXIT_USAGE = 2


class CliError(AligntuneError):
    """A bad command-line value."""


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors on one line."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"aligntune: error: {one_line(message)} (see '{self.prog} --help')\n")


def int_at_least(minimum: int):
    """An argparse type: an integer >= ``minimum``, or one clear line."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"got {value}; expected an integer >= {minimum}")
        return value

    return parse


_positive_int = int_at_least(1)


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"got {value}; expected a number >= 0")
    return value


def _comma_list(text: str) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()]


# --- scenarios ----------------------------------------------------------------


def _load_suite(scans: Path | None) -> list[Any]:
    from tuner.surfaces import build_suite

    return build_suite(scans)


def cmd_scenarios(args: argparse.Namespace) -> int:
    import pandas as pd

    scenarios = _load_suite(args.scans)
    table = pd.DataFrame(
        [
            {
                "scenario_id": s.scenario_id,
                "dataset": s.dataset,
                "offset_x": s.offset_x,
                "offset_y": s.offset_y,
                "max_power_w": s.max_power_w,
                "peak_x": s.peak_x,
                "peak_y": s.peak_y,
            }
            for s in scenarios
        ]
    )
    if args.format == "csv":
        sys.stdout.write(table.to_csv(index=False))
    else:
        sys.stdout.write(table.to_string(index=False, float_format=lambda v: f"{v:.4g}") + "\n")
    return 0


# --- regimes ------------------------------------------------------------------


def cmd_regimes(args: argparse.Namespace) -> int:
    from tuner.regimes import REGIMES, SECONDS_PER_AU, regimes_json

    if args.format == "json":
        print(regimes_json())
        return 0
    print(f"{'regime':8} {'slew_v_per_s':>13} {'settle_s':>10} {'hysteresis':>11} {'margin_v':>9}")
    for regime in REGIMES.values():
        margin = f"{regime.margin_v:9.3g}" if regime.hysteresis == "approach" else f"{'-':>9}"
        print(
            f"{regime.name:8} {regime.slew_v_per_s:13.6g} {regime.settle_s:10.6g} "
            f"{regime.hysteresis:>11} {margin}"
        )
    print(f"1 a.u. = {SECONDS_PER_AU:g} s")
    return 0


# --- benchmark ----------------------------------------------------------------


def _resolve_algorithms(names: list[str] | None) -> list[str]:
    from algorithms import REGISTRY

    names = names or list(REGISTRY)
    for name in names:
        REGISTRY[name]  # raises ConfigError naming the value and the choices
    return names


def _resolve_regimes(names: list[str] | None) -> list[str]:
    from tuner.regimes import PAPER_REGIMES, get_regime

    names = names or list(PAPER_REGIMES)
    for name in names:
        get_regime(name)
    return names


def _read_config_file(path: Path | None, algorithms: list[str]) -> dict[str, dict[str, Any]]:
    """Parameter overrides from a YAML file: ``{aligner: {param: value}}``.

    An exported config (``algorithm`` + ``params``) is accepted too.
    """
    configs: dict[str, dict[str, Any]] = {name: {} for name in algorithms}
    if path is None:
        return configs
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise CliError(
            f"cannot read --config {str(path)!r}: {exc.strerror}; expected a YAML file"
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or one_line(str(exc))
        raise CliError(f"--config {str(path)!r} is not valid YAML{where}: {problem}") from None
    if isinstance(data, dict) and "algorithm" in data and "params" in data:
        data = {data["algorithm"]: data["params"]}
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise CliError(
            f"--config {str(path)!r} must map aligner names to parameter mappings, "
            f"got {type(data).__name__}"
        )
    from algorithms import make_aligner

    for name, params in data.items():
        make_aligner(name, params)  # validates: ConfigError names field and value
        if name in configs:
            configs[name] = dict(params)
    return configs


def cmd_benchmark(args: argparse.Namespace) -> int:
    from tuner.benchmark import run_benchmark
    from tuner.evaluate import EvaluationSettings, default_jobs

    algorithms = _resolve_algorithms(args.algorithms)
    regimes = _resolve_regimes(args.regimes)
    configs = _read_config_file(args.config, algorithms)
    out_dir = args.out or Path("runs/benchmarks") / datetime.now().strftime("%Y%m%d-%H%M%S")
    if out_dir.exists() and not out_dir.is_dir():
        raise CliError(f"--out {str(out_dir)!r} is a file; expected a folder (new or existing)")
    tracking_uri = None
    if not args.no_tracking:
        from tuner.uris import check_tracking_uri, resolve_tracking_uri

        tracking_uri = resolve_tracking_uri(args.tracking_uri)
        check_tracking_uri(tracking_uri)  # before the run: an unreachable store fails fast
    scenarios = _load_suite(args.scans)
    settings = EvaluationSettings(
        regimes=tuple(regimes),
        compute=args.compute,
        compute_s_per_move=args.compute_s_per_move,
    )
    output = run_benchmark(
        configs,
        scenarios,
        out_dir,
        settings,
        seeds=list(range(args.seeds)),
        jobs=args.jobs or default_jobs(),
        save_paths=args.save_paths,
        progress=not args.quiet,
    )
    print((out_dir / "summary.md").read_text())
    n_runs = len(output.evaluation.paths)
    print(f"{n_runs} runs, {len(output.evaluation.results)} rows in {output.wall_s:.1f} s wall")
    print(f"wrote {out_dir}/: " + ", ".join(f.name for f in output.files))
    if tracking_uri is not None:
        from tuner.tracking import log_benchmark_run
        from tuner.uris import mask_uri

        run_id = log_benchmark_run(
            tracking_uri, out_dir, output.summary,
            tags={"aligntune.out_dir": str(out_dir)},
            params={"algorithms": ",".join(algorithms), "regimes": ",".join(regimes),
                    "seeds": args.seeds, "compute": args.compute,
                    "scans": str(args.scans) if args.scans else "bundled",
                    "scenarios": len(scenarios)},
        )
        print(f"MLflow run {run_id} in experiment 'benchmark' at {mask_uri(tracking_uri)}")
    return 0


# --- parser -------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="aligntune", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("scenarios", help="list the scenario suite built from scans")
    p.add_argument("--scans", type=Path, help="folder of scan CSVs (default: bundled)")
    p.add_argument("--format", choices=["table", "csv"], default="table")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("regimes", help="print the hardware timing constants")
    p.add_argument("--format", choices=["table", "json"], default="table")
    p.set_defaults(func=cmd_regimes)

    p = sub.add_parser("benchmark", help="run aligners x scenarios x seeds, write tables")
    p.add_argument("--scans", type=Path, help="folder of scan CSVs (default: bundled)")
    p.add_argument("--algorithms", type=_comma_list, help="comma-separated (default: all)")
    p.add_argument("--regimes", type=_comma_list,
                   help="comma-separated (default: the paper's HS-H,HS-NH,LS-H,LS-NH)")
    p.add_argument("--seeds", type=_positive_int, default=1, help="seeds per scenario")
    p.add_argument("--config", type=Path, help="YAML parameter overrides per aligner")
    p.add_argument("--jobs", type=_positive_int, help="worker processes (default: all cores)")
    p.add_argument("--out", type=Path, help="output folder (default runs/benchmarks/<time>)")
    p.add_argument("--save-paths", action="store_true", help="also write paths.jsonl")
    p.add_argument(
        "--compute",
        choices=["measured", "excluded", "fixed"],
        default="measured",
        help="how aligner compute time enters the alignment time",
    )
    p.add_argument(
        "--compute-s-per-move",
        type=_non_negative_float,
        default=0.0,
        help="seconds charged per move with --compute fixed",
    )
    p.add_argument("--tracking-uri", help="MLflow tracking URI (default sqlite:///runs/mlflow.db)")
    p.add_argument("--no-tracking", action="store_true", help="do not log the run to MLflow")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_benchmark)

    from tuner import cli_tune

    cli_tune.add_parser(sub, _positive_int, _comma_list)
    from tuner import cli_compare

    cli_compare.add_parser(sub)
    from tuner import cli_export

    cli_export.add_parser(sub)
    return parser


def _quiet_libraries() -> None:
    """Keep MLflow's and Alembic's INFO chatter (database migrations) off the terminal."""
    import logging
    import os

    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")  # read when mlflow is imported
    for name in ("mlflow", "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)


def one_line(text: str) -> str:
    """``text`` on one line (line breaks become ``"; "``), passwords masked.

    The last guard of the CLI contract: whatever an error message holds (a
    library's multi-line text, a URL with a password), the user sees one line
    without secrets.
    """
    from tuner.tracking import mask_uri

    lines = [line.strip() for line in str(text).splitlines() if line.strip()]
    return mask_uri("; ".join(lines))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``aligntune`` console script."""
    args = build_parser().parse_args(argv)
    _quiet_libraries()
    try:
        return args.func(args)
    except AligntuneError as exc:
        print(f"aligntune: error: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("aligntune: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
