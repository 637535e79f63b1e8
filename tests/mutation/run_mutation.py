"""Run mutmut module by module, each with its own fast test selection (``make mutation``).

mutmut 3 reads one ``[tool.mutmut]`` table and, per mutant, runs the selected
tests that reached the mutated function. One selection for every module would
drag the slow ones (the calibration suite, the process pool) into every mutant,
so this script gives each module its own: it copies the sources and tests into
``mutants-work/<module>/``, rewrites that copy's ``only_mutate`` and test
selection, runs ``mutmut run`` there and collects ``mutmut results --all true``
into ``mutants-work/summary.json`` (killed, survived, timeouts per module).

Usage::

    python tests/mutation/run_mutation.py [--jobs N] [--only motion,profiles]
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
WORK = ROOT / "mutants-work"
COPY = ("algorithms", "tuner", "search_spaces", "docs", "bench", "tests", "pyproject.toml")

#: Module key -> (file to mutate, fast tests that exercise it).
MODULES: dict[str, tuple[str, list[str]]] = {
    "motion": ("algorithms/motion.py", [
        "tests/algorithms/test_motion.py", "tests/algorithms/test_motion_edges.py",
        "tests/tuner/eval/test_regimes.py", "tests/tuner/properties/test_timing_laws.py"]),
    "regimes": ("tuner/eval/regimes.py", [
        "tests/tuner/eval/test_regimes.py", "tests/algorithms/test_motion.py",
        "tests/algorithms/test_motion_edges.py", "tests/tuner/properties/test_timing_laws.py"]),
    "evaluate": ("tuner/eval/evaluate.py", [
        "tests/tuner/eval/test_evaluate.py", "tests/tuner/eval/test_success_threshold.py",
        "-k", "not process_pool"]),
    "profiles": ("tuner/eval/profiles.py", [
        "tests/tuner/eval/test_profiles.py", "tests/tuner/eval/test_profile_regimes.py",
        "tests/tuner/properties/test_profile_laws.py"]),
    "cost": ("tuner/eval/cost.py", ["tests/tuner/eval/test_cost.py",
                                    "tests/tuner/eval/test_cost_edges.py"]),
    "objective": ("tuner/optimize/objective.py", [
        "tests/tuner/optimize/test_objective.py"]),
    "probe_card": ("tuner/sim/probe_card.py", ["tests/tuner/sim/test_probe_card.py"]),
}


def _existing(args: list[str], root: Path) -> list[str]:
    """Drop test paths that do not exist (yet), keep options and their values."""
    out: list[str] = []
    for arg in args:
        if arg.startswith("tests/") and not (root / arg).exists():
            continue
        out.append(arg)
    return out


def _configure(copy: Path, target: str, selection: list[str]) -> None:
    text = (copy / "pyproject.toml").read_text()
    text = re.sub(r"only_mutate = \[.*?\n\]", f"only_mutate = {json.dumps([target])}",
                  text, flags=re.S)
    text = re.sub(r"pytest_add_cli_args_test_selection = \[.*?\n\]",
                  "pytest_add_cli_args_test_selection = "
                  + json.dumps(selection + ["-m", "not slow"]), text, flags=re.S)
    (copy / "pyproject.toml").write_text(text)


def _statuses(copy: Path, mutmut: str) -> dict[str, str]:
    out = subprocess.run([mutmut, "results", "--all", "true"], cwd=copy,
                         capture_output=True, text=True, check=False).stdout
    found = {}
    for line in out.splitlines():
        name, _, status = line.strip().rpartition(": ")
        if name:
            found[name] = status
    return found


def run_module(key: str, jobs: int, mutmut: str, source: Path = ROOT) -> dict[str, object]:
    """Mutate one module in its own copy and return its counts and survivors."""
    target, selection = MODULES[key]
    copy = WORK / key
    shutil.rmtree(copy, ignore_errors=True)
    copy.mkdir(parents=True)
    for name in COPY:
        src = source / name
        if src.is_dir():
            shutil.copytree(src, copy / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, copy / name)
    chosen = _existing(selection, copy)
    if not any(arg.startswith("tests/") for arg in chosen):  # else pytest runs the whole suite
        return {"module": target, "counts": {}, "kill_rate": None, "survivors": [],
                "seconds": 0.0, "note": "no fast test file for this module"}
    _configure(copy, target, chosen)
    start = time.monotonic()
    with open(copy / "mutmut.log", "w") as log:
        subprocess.run([mutmut, "run", "--max-children", str(jobs)], cwd=copy,
                       stdout=log, stderr=subprocess.STDOUT, check=False)
    statuses = _statuses(copy, mutmut)
    counts: dict[str, int] = {}
    for status in statuses.values():
        counts[status] = counts.get(status, 0) + 1
    killed = counts.get("killed", 0) + counts.get("timeout", 0)
    judged = killed + counts.get("survived", 0)
    return {
        "module": target,
        "counts": counts,
        "kill_rate": killed / judged if judged else None,
        "survivors": sorted(n for n, s in statuses.items() if s == "survived"),
        "seconds": round(time.monotonic() - start, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2, help="mutmut --max-children")
    parser.add_argument("--only", default="", help="comma-separated module keys")
    parser.add_argument("--out", default=str(WORK / "summary.json"))
    parser.add_argument("--source", default=str(ROOT),
                        help="tree to copy sources and tests from (a snapshot for a baseline)")
    args = parser.parse_args(argv)
    keys = [k for k in args.only.split(",") if k] or list(MODULES)
    unknown = sorted(set(keys) - set(MODULES))
    if unknown:
        parser.error(f"unknown module keys {unknown}; expected some of {sorted(MODULES)}")
    mutmut = str(Path(sys.executable).with_name("mutmut"))
    summary = {}
    for key in keys:
        summary[key] = run_module(key, args.jobs, mutmut, Path(args.source))
        result = summary[key]
        print(f"{key:11s} kill rate {result['kill_rate']!s:.6} {result['counts']} "
              f"({result['seconds']} s)", flush=True)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
