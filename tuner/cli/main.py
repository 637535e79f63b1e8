"""The ``aligntune`` command line.

:func:`build_parser` gathers the command groups (one module each under
:mod:`tuner.cli`), :func:`main` runs one. Every error the
user can cause prints one line on stderr naming the bad value and what was
expected, and exits with status 2 (no traceback).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from tuner.logs import configure_logging  # stdlib only: the libraries load in main()

__all__ = ["LOG_LEVELS", "build_parser", "configure_logging", "main"]

#: The values of ``--log-level``, quietest last.
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
#: Exit status of a run stopped by Ctrl-C.
EXIT_INTERRUPTED = 130


def build_parser() -> argparse.ArgumentParser:
    """The ``aligntune`` parser with every subcommand."""
    from tuner.cli import bench, benchmark, calibrate, catalog, compare, export, scans, tune, wafer
    from tuner.cli.args import Parser

    parser = Parser(prog="aligntune", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--log-level", type=str.upper, choices=LOG_LEVELS, default="WARNING",
        help="how much of the instrument dialogue, workers and executors to log on stderr "
             "(default WARNING)",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for group in (catalog, scans, benchmark, tune, compare, export, bench, wafer, calibrate):
        group.add_parser(sub)
    return parser


def _quiet_libraries() -> None:
    """Keep MLflow's and Alembic's INFO chatter (database migrations) off the terminal."""
    import logging
    import os

    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")  # read when mlflow is imported
    for name in ("mlflow", "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``aligntune`` console script.

    The libraries are imported here, not at the top of the module, so a Ctrl-C
    during the seconds of start-up is one line and exit 130 too, not a traceback.
    """
    try:
        return _main(argv)
    except KeyboardInterrupt:  # while starting up, before a command runs
        print("aligntune: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _main(argv: Sequence[str] | None) -> int:
    from algorithms.errors import AligntuneError
    from tuner.cli.args import EXIT_USAGE, disk_problem, one_line

    args = build_parser().parse_args(argv)
    configure_logging(args.log_level)
    _quiet_libraries()
    try:
        return args.func(args)
    except AligntuneError as exc:
        print(f"aligntune: error: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as exc:  # a command may say what was kept
        print(f"aligntune: {one_line(str(exc)) or 'interrupted'}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - only a full disk or a refused write is caught
        problem = disk_problem(exc)
        if problem is None:
            raise
        print(f"aligntune: error: {one_line(problem)}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
