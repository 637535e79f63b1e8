"""A hostile-input sweep of the CLI: count clean errors, tracebacks, data lost, secrets leaked.

Runs every case of ``tests/tuner/cli/test_hostile_input.py`` and
``tests/tuner/cli/test_bad_input.py``, plus each URL-special password in every
place a URL is given (``--storage`` and ``--tracking-uri`` of tune, tune-all,
export, compare, benchmark, wafer), in-process through ``tuner.cli.main.main``,
each in a fresh folder holding the prepared files. A case is a *clean error* when
it exits 2 with one ``aligntune: error:`` line; a *traceback* when an exception
escapes or stderr holds one; *data lost* when a prepared file changed or vanished;
a *secret leaked* when any form of a password is in stdout, stderr or a file.

    python bench/hostile_sweep.py            # prints the counts and any bad case
    python bench/hostile_sweep.py --no-faults --only regime-   # a subset, no kills

The cases of ``tests/tuner/cli/test_hostile_files.py`` (regime, physics, robust_fit
config, bench, trace and scan files, calibrate/emulate/export options) and the
SIGKILL/SIGINT faults of ``bench/hostile_faults.py`` (each a *clean* case when
what the killed process left is whole) are counted too.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NASTY = ("s3cr/etpw", "s3cr?etpw", "s3cr#etpw", "s3cr%40etpw", "s3cr%2Fet%3Fpw", "s3/cr@et",
         "hunter2")


def _module(name: str, path: Path) -> object:
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def _secret_forms(password: str) -> list[str]:
    import re
    from urllib.parse import unquote

    pieces = [p for p in re.split(r"[/?#@%]", unquote(password)) if len(p) > 3]
    return [password, unquote(password), *pieces]


def _password_cases() -> list[tuple[str, list[str], str]]:
    cases = []
    for i, password in enumerate(NASTY):
        db = f"postgresql+psycopg2://u:{password}@127.0.0.1:1/x"
        http = f"http://u:{password}@127.0.0.1:9"
        tune = ["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "1"]
        for name, argv in (
            ("tune-storage", [*tune, "--storage", db, "--no-tracking"]),
            ("tune-tracking-db", [*tune, "--tracking-uri", db]),
            ("tune-tracking-http", [*tune, "--tracking-uri", http]),
            ("tune-all-storage", ["tune-all", "--algorithms", "fix_grad", "--regimes", "HS-H",
                                  "--trials", "1", "--storage", db, "--no-tracking"]),
            ("export-storage", ["export", "--study-name", "s", "--storage", db]),
            ("export-tracking", ["export", "--study-name", "s", "--tracking-uri", http]),
            ("compare-tracking", ["compare", "--tracking-uri", db]),
            ("benchmark-tracking", ["benchmark", "--algorithms", "fix_grad", "--tracking-uri",
                                    http]),
            ("wafer-tracking", ["wafer", "--algorithm", "peak_fit", "--tracking-uri", db]),
        ):
            cases.append((f"pw{i}-{name}", argv, password))
    return cases


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _run_case(argv: list[str], prepare: object, secret: str | None) -> dict[str, object]:
    from tuner.cli.main import main

    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        old = Path.cwd()
        os.chdir(root)
        try:
            for step in prepare:  # type: ignore[attr-defined]
                step(root, argv) if step.__code__.co_argcount == 2 else step(root)
            before = _files(root)
            out, err = io.StringIO(), io.StringIO()
            escaped = None
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    code = main(argv)
                except SystemExit as exit_:
                    code = exit_.code
                except BaseException:  # noqa: BLE001 - what the sweep counts
                    code, escaped = None, traceback.format_exc()
            after = _files(root)
        finally:
            os.chdir(old)
    text = out.getvalue() + err.getvalue() + "".join(
        v.decode("utf-8", "replace") for v in after.values())
    lost = [k for k, v in before.items() if after.get(k) != v]
    leaked = secret is not None and any(f in text for f in _secret_forms(secret))
    lines = err.getvalue().splitlines()
    return {"code": code, "clean": code == 2 and len(lines) == 1
            and lines[0].startswith("aligntune: error: "),
            "traceback": escaped is not None or "Traceback" in err.getvalue(),
            "lost": lost, "leaked": leaked, "err": (escaped or err.getvalue())[-300:]}


def _cases() -> list[tuple[str, object, str | None, list[object]]]:
    """(id, argv or a fault's run(root), secret, prepare steps) of every case."""
    hostile = _module("hostile_cases", ROOT / "tests/tuner/cli/test_hostile_input.py")
    bad = _module("bad_cases", ROOT / "tests/tuner/cli/test_bad_input.py")
    files = _module("hostile_files", ROOT / "tests/tuner/cli/test_hostile_files.py")
    cases = [(i, a, None, [hostile._prepare]) for i, a, _ in hostile.CASES]
    cases += [(p.id, p.values[0], bad.SECRET, [bad._prepare]) for p in bad.CASES]
    cases += [(i, a, s, [hostile._prepare]) for i, a, s in _password_cases()]
    cases += [(i, a, None, [files._prepare]) for i, a, _ in files.CASES]
    return cases


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-faults", action="store_true", help="skip the SIGKILL/SIGINT faults")
    parser.add_argument("--only", default="", help="run the cases whose id contains this")
    args = parser.parse_args(argv)
    os.environ.setdefault("ALIGNTUNE_CACHE_DIR", str(Path(tempfile.gettempdir()) / "sweep-cache"))
    os.environ.pop("MLFLOW_TRACKING_URI", None)
    sys.path.insert(0, str(ROOT))
    cases = _cases()
    if not args.no_faults:
        faults = _module("hostile_faults", ROOT / "bench/hostile_faults.py")
        cases += [(i, run, None, []) for i, run in faults.fault_cases()]
    cases = [case for case in cases if args.only in case[0]]
    counts = {"cases": 0, "clean errors": 0, "tracebacks": 0, "data lost": 0,
              "secrets leaked": 0}
    started = time.monotonic()
    for case_id, argv_or_run, secret, prepare in cases:
        if callable(argv_or_run):
            result = faults.run_fault(argv_or_run)
        else:
            result = _run_case(list(argv_or_run), prepare, secret)
        counts["cases"] += 1
        counts["clean errors"] += bool(result["clean"])
        counts["tracebacks"] += bool(result["traceback"])
        counts["data lost"] += bool(result["lost"])
        counts["secrets leaked"] += bool(result["leaked"])
        if not result["clean"] or result["traceback"] or result["lost"] or result["leaked"]:
            print(f"{case_id}: exit {result['code']}, lost {result['lost']}, "
                  f"leaked {result['leaked']}: {result['err']!r}", flush=True)
    print(", ".join(f"{k}: {v}" for k, v in counts.items()))
    print(f"wall {time.monotonic() - started:.0f} s, load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
