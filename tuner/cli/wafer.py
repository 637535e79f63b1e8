"""``aligntune wafer``: wafer campaigns, each die's search hinted by the dies before it."""

from __future__ import annotations

import argparse
from datetime import datetime
from pathlib import Path

from tuner.cli.args import add_compute_option, add_tracking_options, non_negative_int, positive_int
from tuner.errors import CliError


def _check_algorithm(name: str) -> None:
    from algorithms import REGISTRY

    cls = REGISTRY[name]  # ConfigError naming the value and the choices
    if cls.stage_kind != "single":
        raise CliError(
            f"--algorithm {name!r} drives a {cls.stage_kind!r} stage; expected one of "
            f"{', '.join(REGISTRY.of_kind('single'))}"
        )


def cmd_wafer(args: argparse.Namespace) -> int:
    """Run the campaign, write dies.csv, summary.csv and the maps, log to MLflow."""
    import pandas as pd

    from algorithms.files import atomic_write_text
    from tuner.cli.benchmark import read_config_file
    from tuner.eval.executors import open_executor
    from tuner.eval.regimes import get_regime
    from tuner.report.wafer import write_wafer_maps
    from tuner.sim.physics import load_physics
    from tuner.sim.wafer import WaferParams, die_map
    from tuner.wafer.campaign import DIE_COLUMNS, WaferRun, run_campaign, summarise

    _check_algorithm(args.algorithm)
    get_regime(args.regime)
    load_physics(args.physics)  # PhysicsConfigError: one line, exit 2
    available = len(die_map(WaferParams()))
    if args.dies > available:
        raise CliError(f"--dies {args.dies} exceeds the wafer's {available} dies; "
                       f"expected 1-{available}")
    params = read_config_file(args.config, [args.algorithm])[args.algorithm]
    out_dir = args.out or Path("runs/wafers") / datetime.now().strftime("%Y%m%d-%H%M%S")
    if out_dir.exists() and not out_dir.is_dir():
        raise CliError(f"--out {str(out_dir)!r} is a file; expected a folder (new or existing)")
    tracking_uri = None
    if not args.no_tracking:
        from tuner.tracking.uris import check_tracking_uri, resolve_tracking_uri

        tracking_uri = resolve_tracking_uri(args.tracking_uri)
        check_tracking_uri(tracking_uri)
    specs = [
        WaferRun(args.algorithm, params, args.regime, wafer, args.seed, args.prior,
                 args.dies, compute=args.compute, physics=args.physics)
        for wafer in range(args.wafers)
    ]

    def progress(done: int, total: int) -> None:
        if not args.quiet:
            print(f"wafer {done}/{total} done", flush=True)

    with open_executor(args.jobs or 1, args.scheduler) as executor:
        rows = run_campaign(specs, progress, executor if args.wafers > 1 else None)
    dies = pd.DataFrame(rows, columns=list(DIE_COLUMNS))
    summary = summarise(dies)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "dies.csv", dies.to_csv(index=False))
    atomic_write_text(out_dir / "summary.csv", summary.to_csv(index=False))
    maps = write_wafer_maps(dies, out_dir)
    shown = ["wafer", "dies", "total_time_s", "total_time_au", "failures", "mean_steps",
             "p50_time_au", "p90_time_au", "median_pred_error_v"]
    print(summary[shown].to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    print(f"wrote {out_dir}/: dies.csv, summary.csv, " + ", ".join(p.name for p in maps))
    if tracking_uri is not None:
        from tuner.tracking import tags as T
        from tuner.tracking.benchmark_run import BenchmarkRun, table_metrics
        from tuner.tracking.uris import mask_uri

        numeric = summary.drop(columns=["prior", "wafer"]).groupby(
            ["algorithm", "regime"], as_index=False).mean(numeric_only=True)
        with BenchmarkRun(
            tracking_uri, out_dir.name,
            tags={T.OUT_DIR: str(out_dir.resolve()), "aligntune.wafer": "true"},
            params={"algorithm": args.algorithm, "regime": args.regime, "prior": args.prior,
                    "wafers": args.wafers, "dies": args.dies, "seed": args.seed,
                    "compute": args.compute, "config": str(args.config or "defaults")},
        ) as run:
            run.log_files(out_dir, table_metrics(numeric, ["algorithm", "regime"]))
        print(f"MLflow run {run.run_id} in experiment 'benchmark' at {mask_uri(tracking_uri)}")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``wafer``."""
    from tuner.wafer.predictor import PRIORS

    p = sub.add_parser("wafer", help="align the dies of simulated wafers with a spatial prior")
    p.add_argument("--algorithm", required=True, help="single-stage aligner name")
    p.add_argument("--config", type=Path, help="YAML parameter overrides (or an export)")
    p.add_argument("--regime", default="HS-NH", help="regime name (default HS-NH)")
    p.add_argument("--wafers", type=positive_int, default=1, help="wafers (default 1)")
    p.add_argument("--dies", type=positive_int, default=200, help="dies per wafer (default 200)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="campaign seed (default 0)")
    p.add_argument("--prior", choices=PRIORS, default="affine", help="spatial prior")
    p.add_argument("--out", type=Path, help="output folder (default runs/wafers/<time>)")
    add_compute_option(p)
    add_tracking_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--physics", default="ideal",
                   help="piezo physics of the card: ideal (default), realistic or FILE.yaml")
    p.add_argument("--jobs", type=positive_int,
                   help="worker processes running wafers in parallel (default 1)")
    p.add_argument("--scheduler", help="Dask scheduler tcp://HOST:8786 running the wafers")
    p.set_defaults(func=cmd_wafer)
