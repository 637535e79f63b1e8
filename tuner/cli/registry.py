"""The registry side of ``aligntune export``: ``--register`` and ``--from-registry``.

:func:`check_options` refuses combinations that make no sense before anything
runs; :func:`register` registers what an export wrote
(:func:`tuner.tracking.registry.register_config`); :func:`fetch` writes a
registered version's config file byte for byte (atomically, never over an
existing file unless ``--force``).
"""

from __future__ import annotations

import argparse
from typing import Any

from tuner.errors import CliError, GateError


def add_options(p: argparse.ArgumentParser) -> None:
    """``--register`` and ``--from-registry`` on the ``export`` parser."""
    p.add_argument("--register", action="store_true",
                   help="also register the config as a version of the MLflow registered "
                        "model aligntune-<aligner>-<regime>; alias champion moves to it when "
                        "its gate is better (docs/registry.md)")
    p.add_argument("--from-registry", metavar="MODEL",
                   help="write a registered config to --out instead of exporting a trial: "
                        "NAME@champion, NAME@<version>, models:/NAME/<version> or "
                        "models:/NAME@<alias>")


def check_options(args: argparse.Namespace) -> None:
    """Refuse ``--register``/``--from-registry`` with options they do not go with."""
    args.register = getattr(args, "register", False)  # a Namespace built without these options
    args.from_registry = getattr(args, "from_registry", None)
    if args.register and args.all:
        raise CliError("--register registers one study's export; expected it with "
                       "--study-name, not --all")
    if args.from_registry is None:
        return
    clashing = [flag for flag, given in (("--study-name", args.study_name), ("--all", args.all),
                                         ("--trial", args.trial is not None),
                                         ("--register", args.register),
                                         ("--against", args.against is not None)) if given]
    if clashing:
        raise CliError(f"--from-registry fetches a registered config; expected it without "
                       f"{', '.join(clashing)}")
    if args.out is None or args.out.is_dir():
        raise CliError("--from-registry needs --out FILE.yaml (the config file to write)")


def refused(exc: GateError) -> GateError:
    """The gate's refusal, saying that nothing was registered (the table kept)."""
    error = GateError(f"{exc}; nothing registered")
    error.table = getattr(exc, "table", "")
    return error


def register(result: Any, tracking_uri: str | None) -> str:
    """Register the config an export wrote; the lines to print."""
    from tuner.tracking.registry import register_config
    from tuner.tracking.uris import resolve_tracking_uri

    uri = result.tracking_uri or resolve_tracking_uri(tracking_uri)
    table = result.gate.table() if result.gate is not None else None
    return register_config(result.path, result.mlflow_run_id, uri, table).summary()


def fetch(args: argparse.Namespace) -> int:
    """``aligntune export --from-registry REF --out FILE``: the config, byte for byte."""
    from algorithms.files import atomic_write
    from tuner.tracking.registry import fetch_config, parse_ref
    from tuner.tracking.uris import resolve_tracking_uri

    ref = parse_ref(args.from_registry)
    if args.out.exists() and not args.force:
        raise CliError(f"{args.out} exists; pass --force to overwrite")
    content, version = fetch_config(ref, resolve_tracking_uri(args.tracking_uri))
    atomic_write(args.out, lambda handle: handle.write(content))
    print(f"wrote {args.out} from {version.name} version {version.version} "
          f"(run {version.run_id}, {len(content)} bytes)")
    return 0
