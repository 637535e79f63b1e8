"""``aligntune benchmark``: aligners x scenarios x seeds under every regime, tables and figures."""

from __future__ import annotations

import argparse
import contextlib
from datetime import datetime
from pathlib import Path
from typing import Any

from tuner.cli.args import comma_list, non_negative_float, positive_int
from tuner.errors import CliError


def _resolve_algorithms(names: list[str] | None) -> list[str]:
    from algorithms import REGISTRY

    names = names or REGISTRY.of_kind("single")
    for name in names:
        REGISTRY[name]  # raises ConfigError naming the value and the choices
    return names


def _resolve_regimes(names: list[str] | None) -> list[str]:
    from tuner.eval.regimes import PAPER_REGIMES, get_regime

    names = names or list(PAPER_REGIMES)
    for name in names:
        get_regime(name)
    return names


def read_config_file(path: Path | None, algorithms: list[str]) -> dict[str, dict[str, Any]]:
    """Parameter overrides from a YAML file: ``{aligner: {param: value}}``.

    An exported config (``algorithm`` + ``params``) is accepted too.

    Raises:
        CliError: an unreadable file, invalid YAML or the wrong shape.
        ConfigError: an unknown aligner or a bad parameter value.
    """
    configs: dict[str, dict[str, Any]] = {name: {} for name in algorithms}
    if path is None:
        return configs
    import yaml

    from algorithms.config import yaml_problem

    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise CliError(
            f"cannot read --config {str(path)!r}: {exc.strerror}; expected a YAML file"
        ) from None
    except yaml.YAMLError as exc:
        raise CliError(f"--config {str(path)!r} is not valid YAML{yaml_problem(exc)}") from None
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
    """Run the benchmark, print its summary and log it to MLflow (unless ``--no-tracking``)."""
    from tuner.eval.evaluate import EvaluationSettings, default_jobs
    from tuner.report.benchmark import run_benchmark
    from tuner.sim.physics import load_physics
    from tuner.sim.scenarios import build_suite

    algorithms = _resolve_algorithms(args.algorithms)
    regimes = _resolve_regimes(args.regimes)
    configs = read_config_file(args.config, algorithms)
    physics = load_physics(args.physics)  # PhysicsConfigError: one line, exit 2
    out_dir = args.out or Path("runs/benchmarks") / datetime.now().strftime("%Y%m%d-%H%M%S")
    if out_dir.exists() and not out_dir.is_dir():
        raise CliError(f"--out {str(out_dir)!r} is a file; expected a folder (new or existing)")
    tracking_uri = None
    if not args.no_tracking:
        from tuner.tracking.uris import check_tracking_uri, resolve_tracking_uri

        tracking_uri = resolve_tracking_uri(args.tracking_uri)
        check_tracking_uri(tracking_uri)  # before the run: an unreachable store fails fast
    scenarios = build_suite(args.scans)
    settings = EvaluationSettings(
        regimes=tuple(regimes),
        compute=args.compute,
        compute_s_per_move=args.compute_s_per_move,
        physics=None if physics.is_ideal else physics,
    )
    run = contextlib.nullcontext(None)
    if tracking_uri is not None:
        from tuner.tracking import tags as T
        from tuner.tracking.benchmark_run import BenchmarkRun

        run = BenchmarkRun(  # started before the work, ended after it
            tracking_uri, out_dir.name, tags={T.OUT_DIR: str(out_dir.resolve())},
            params={"algorithms": ",".join(algorithms), "regimes": ",".join(regimes),
                    "seeds_per_scenario": args.seeds, "compute": args.compute,
                    "scans": str(args.scans) if args.scans else "bundled",
                    "scenarios": len(scenarios), "jobs": args.jobs or default_jobs(),
                    "physics": physics.name},
        )
    with run as tracked:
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
        if tracked is not None:
            tracked.log_outputs(out_dir, output.summary, output.evaluation.results)
    if tracked is not None:
        from tuner.tracking.uris import mask_uri

        print(f"MLflow run {tracked.run_id} in experiment 'benchmark' at {mask_uri(tracking_uri)}")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``benchmark``."""
    p = sub.add_parser("benchmark", help="run aligners x scenarios x seeds, write tables")
    p.add_argument("--scans", type=Path, help="folder of scan CSVs (default: bundled)")
    p.add_argument("--algorithms", type=comma_list, help="comma-separated (default: all)")
    p.add_argument("--regimes", type=comma_list, help="comma-separated (default: all)")
    p.add_argument("--seeds", type=positive_int, default=1, help="seeds per scenario")
    p.add_argument("--config", type=Path, help="YAML parameter overrides per aligner")
    p.add_argument("--jobs", type=positive_int, help="worker processes (default: all cores)")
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
        type=non_negative_float,
        default=0.0,
        help="seconds charged per move with --compute fixed",
    )
    p.add_argument("--tracking-uri", help="MLflow tracking URI (default sqlite:///runs/mlflow.db)")
    p.add_argument("--no-tracking", action="store_true", help="do not log the run to MLflow")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--physics", default="ideal",
                   help="piezo physics of the card: ideal (default), realistic or FILE.yaml")
    p.set_defaults(func=cmd_benchmark)
