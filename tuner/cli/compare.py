"""``aligntune compare``: the best tuned trial beside the paper default, read from MLflow."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any


def add_parser(subparsers: Any) -> None:
    """Register the ``compare`` subcommand on an ``add_subparsers()`` object."""
    p = subparsers.add_parser(
        "compare", help="best tuned trial vs the paper default, per algorithm x regime"
    )
    p.add_argument(
        "--tracking-uri",
        help="MLflow tracking URI (default: $MLFLOW_TRACKING_URI, else sqlite:///runs/mlflow.db)",
    )
    p.add_argument("--format", choices=["table", "csv", "markdown"], default="table")
    p.set_defaults(func=cmd_compare)


def cmd_compare(args: argparse.Namespace) -> int:
    """Print :func:`tuner.tracking.compare.compare_runs`; exit 0 (an empty store says so on stderr).

    Raises:
        TrackingError: the store is unreachable or malformed (the CLI exits 2).
    """
    from tuner.tracking.compare import WINNERS_CURSE, compare_runs
    from tuner.tracking.uris import mask_uri, resolve_tracking_uri

    uri = resolve_tracking_uri(args.tracking_uri)
    table = compare_runs(uri)
    registered = "" if args.format == "csv" else champions_text(uri, args.format)
    if table.empty:
        print(f"aligntune: no tuned runs in {mask_uri(uri)}", file=sys.stderr)
        sys.stdout.write(registered)
        return 0
    if args.format == "csv":
        sys.stdout.write(table.to_csv(index=False))
        return 0
    if args.format == "markdown":
        sys.stdout.write(markdown_table(table))
    else:
        text = table.to_string(index=False, float_format=lambda v: f"{v:.4g}")
        sys.stdout.write(text + "\n")
    sys.stdout.write(f"\n{WINNERS_CURSE}\n")
    sys.stdout.write(registered)
    return 0


def champions_text(uri: str, fmt: str) -> str:
    """Which version holds ``champion`` per registered model (empty when none is registered)."""
    from tuner.tracking.registry import champions
    from tuner.tracking.uris import sqlite_path

    path = sqlite_path(uri)
    frame = champions(uri) if path is None or path.exists() else None
    if frame is None or frame.empty:
        return ""
    text = markdown_table(frame) if fmt == "markdown" else frame.to_string(
        index=False, float_format=lambda v: f"{v:+.4g}") + "\n"
    return f"\nregistered models (alias champion; docs/registry.md):\n{text}"


def markdown_table(frame: Any) -> str:
    """A GitHub markdown table of a DataFrame (no ``tabulate`` needed); NaN shows as ``-``."""
    header = [str(c) for c in frame.columns]
    body = [[_cell(v) for v in row] for row in frame.itertuples(index=False)]
    lines = [header, ["---"] * len(header), *body]
    return "".join("| " + " | ".join(cells) + " |\n" for cells in lines)


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.4g}"
    return str(value).replace("|", "\\|")
