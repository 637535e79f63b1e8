"""``aligntune benchmark``: aligners x scenarios x seeds under every regime, tables and figures."""

from __future__ import annotations

import argparse
import contextlib
from datetime import datetime
from pathlib import Path
from typing import Any

from tuner.cli.args import (
    add_compute_option,
    add_escape_cost_option,
    add_tracking_options,
    add_truth_option,
    comma_list,
    finite_non_negative_float,
    noise_pair,
    non_negative_float,
    positive_int,
)
from tuner.errors import CliError


def _resolve_algorithms(names: list[str] | None, channels: int | None = None) -> list[str]:
    from algorithms import REGISTRY
    from tuner.optimize.problems import check_stage_kinds

    names = names or REGISTRY.of_kind("single" if channels is None else "array")
    for name in names:
        REGISTRY[name]  # raises ConfigError naming the value and the choices
    check_stage_kinds(names, channels)
    return names


def array_card(args: argparse.Namespace) -> Any:
    """The :class:`~tuner.optimize.problems.ArrayCard` of ``--channels``,
    ``--die-rotation-mrad`` and ``--loopback``."""
    from tuner.optimize.problems import ArrayCard

    return ArrayCard(channels=args.channels, die_rotation_mrad=args.die_rotation_mrad,
                     loopback=args.loopback)


def die_seeds(text: str) -> list[int]:
    """argparse type of ``--dies``: a count K (dies 0..K-1) or a range A-B."""
    from tuner.eval.arrays import parse_die_seeds

    try:
        return parse_die_seeds(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_array_options(p: argparse.ArgumentParser, dies_default: str, dies_help: str) -> None:
    """``--channels``, ``--die-rotation-mrad``, ``--dies``, ``--loopback``."""
    p.add_argument("--channels", type=positive_int,
                   help="fiber array of N channels on the simulated array card (array aligners)")
    p.add_argument("--die-rotation-mrad", type=non_negative_float, default=5.0,
                   help="die rotation drawn uniformly in +-R mrad (with --channels; default 5)")
    p.add_argument("--dies", type=die_seeds, default=die_seeds(dies_default), help=dies_help)
    p.add_argument("--loopback", choices=["per_channel", "pairs"], default="per_channel",
                   help="one reading per fibre, or per loopback pair (with --channels)")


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
    from algorithms.config import check_overrides
    from algorithms.yaml_files import parse_yaml, read_text

    source = f"--config {str(path)!r}"
    text = read_text(path, "--config", CliError)
    data = parse_yaml(text, source, CliError, invalid="{source} is not valid YAML{problem}")
    if isinstance(data, dict) and "algorithm" in data and "params" in data:
        data = {data["algorithm"]: data["params"]}
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        bad = next((f"{k}: {type(v).__name__}" for k, v in data.items()
                    if not isinstance(v, dict)), "") if isinstance(data, dict) else ""
        raise CliError(
            f"--config {str(path)!r} must map aligner names to parameter mappings, "
            f"got {bad or type(data).__name__}"
        )
    from algorithms import make_aligner

    for name, params in data.items():
        make_aligner(name, params)  # validates: ConfigError names field and value
        check_overrides(name, params, f"--config {str(path)!r}: {name}")  # strictly, as exports
        if name in configs:
            configs[name] = dict(params)
    return configs


def _meter_noise(noise: tuple[float, float]) -> Any:
    """``REL,ABS_W`` -> :class:`MeterNoise` (None for ``0,0``: the paper's noiseless card)."""
    from tuner.sim.probe_card import MeterNoise

    return MeterNoise(*noise) if any(v > 0.0 for v in noise) else None


def cmd_benchmark(args: argparse.Namespace) -> int:
    """Run the benchmark, print its summary and log it to MLflow (unless ``--no-tracking``)."""
    from tuner.eval.evaluate import EvaluationSettings, default_jobs
    from tuner.eval.executors import open_executor
    from tuner.report.benchmark import run_benchmark
    from tuner.sim.physics import load_physics
    from tuner.sim.scenarios import build_suite

    algorithms = _resolve_algorithms(args.algorithms, args.channels)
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
    if args.channels is not None:
        from tuner.eval.arrays import array_problems

        if args.scans is not None:
            raise CliError(f"--scans {str(args.scans)!r} does not apply with --channels; "
                           "the array card's dies are seeded (--dies)")
        card = array_card(args)
        card.check_card(algorithms, args.physics)  # the same checks as an array study's
        scenarios = array_problems(args.dies, card.spec())
    else:
        scenarios = build_suite(args.scans, truth=args.truth)
    executor = open_executor(args.jobs or default_jobs(), args.scheduler)  # fails fast
    settings = EvaluationSettings(
        regimes=tuple(regimes),
        compute=args.compute,
        compute_s_per_move=args.compute_s_per_move,
        physics=None if physics.is_ideal else physics,
        noise=_meter_noise(args.noise),
    )
    run = contextlib.nullcontext(None)
    if tracking_uri is not None:
        from tuner.eval.regimes import regime_params
        from tuner.tracking import tags as T
        from tuner.tracking.benchmark_run import BenchmarkRun

        run = BenchmarkRun(  # started before the work, ended after it
            tracking_uri, out_dir.name, tags={T.OUT_DIR: str(out_dir.resolve())},
            params={"algorithms": ",".join(algorithms), "regimes": ",".join(regimes),
                    "seeds_per_scenario": args.seeds, "compute": args.compute,
                    "scans": str(args.scans) if args.scans else "bundled",
                    "scenarios": len(scenarios), "jobs": args.jobs or default_jobs(),
                    "scheduler": args.scheduler or "local", "physics": physics.name,
                    "channels": args.channels or 0,
                    "noise": ",".join(f"{v:g}" for v in args.noise),
                    "failure_cost_s": args.failure_cost_s,
                    "escape_cost_s": args.escape_cost_s, **regime_params(regimes)},
        )
    from tuner.report.folders import staged_folder

    with run as tracked:
        try:
            with staged_folder(out_dir) as stage:  # out_dir gets all the files or none
                output = run_benchmark(
                    configs,
                    scenarios,
                    stage,
                    settings,
                    seeds=list(range(args.seeds)),
                    save_paths=args.save_paths,
                    progress=not args.quiet,
                    executor=executor,
                    failure_cost_s=args.failure_cost_s,
                    escape_cost_s=args.escape_cost_s,
                )
        finally:
            executor.close()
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
    add_truth_option(p)
    p.add_argument("--algorithms", type=comma_list, help="comma-separated (default: all)")
    p.add_argument("--regimes", type=comma_list, help="comma-separated (default: all)")
    p.add_argument("--seeds", type=positive_int, default=1, help="seeds per scenario")
    p.add_argument("--config", type=Path, help="YAML parameter overrides per aligner")
    p.add_argument("--jobs", type=positive_int, help="worker processes (default: all cores)")
    p.add_argument("--scheduler", metavar="tcp://HOST:8786",
                   help="run on this Dask scheduler's workers instead (ignores --jobs)")
    p.add_argument("--out", type=Path, help="output folder (default runs/benchmarks/<time>)")
    p.add_argument("--save-paths", action="store_true", help="also write paths.jsonl")
    add_compute_option(p)
    p.add_argument(
        "--compute-s-per-move",
        type=non_negative_float,
        default=0.0,
        help="seconds charged per move with --compute fixed",
    )
    p.add_argument("--noise", type=noise_pair, default=(0.0, 0.0),
                   help="meter noise REL,ABS_W on measurements (default 0,0: the paper's card; "
                        "under noise every aligner runs every seed)")
    p.add_argument("--failure-cost-s", type=finite_non_negative_float, default=60.0,
                   help="seconds per detected failed die in the expected-seconds table "
                        "(default 60)")
    add_escape_cost_option(p)
    add_tracking_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--physics", default="ideal",
                   help="piezo physics of the card: ideal (default), realistic or FILE.yaml")
    add_array_options(p, "36", "with --channels: dies, a count K (seeds 0..K-1, default 36) "
                      "or a seed range A-B")
    p.set_defaults(func=cmd_benchmark)
