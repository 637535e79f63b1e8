"""Fault injections for the hostile sweep: SIGKILL and SIGINT of real ``aligntune`` processes.

Each fault starts the CLI in a fresh folder, kills it after a delay (or once a
file appears), and checks what it left: an output file is the old one or a whole
new one, an output folder is absent, whole or marked incomplete, a study resumes
with unique trial numbers, a journal stays readable, Ctrl-C is one line and exit
130, and no worker outlives its parent. ``bench/hostile_sweep.py`` counts each as
a case (*clean* when everything holds, *data lost* when an old file or a kept
trial is gone, *traceback* when stderr holds one).
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TUNE = ["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--scans", "one", "--holdout", "0",
        "--compute", "fixed", "--seeds", "1", "--no-tracking", "--quiet"]


def _env() -> dict[str, str]:
    cache = Path(tempfile.gettempdir()) / "sweep-cache"
    return {**os.environ, "PYTHONPATH": str(ROOT), "ALIGNTUNE_CACHE_DIR": str(cache),
            "PYTHONUNBUFFERED": "1"}


def _start(root: Path, argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tuner.cli", *argv], cwd=root, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _run(root: Path, argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tuner.cli", *argv], cwd=root, env=_env(),
                          capture_output=True, text=True, timeout=900, check=False)


def _kill_after(proc: subprocess.Popen, delay_s: float, sig: int = signal.SIGKILL,
                when: Callable[[], bool] | None = None) -> str:
    """Send ``sig`` once ``when()`` holds (or after ``delay_s``); the process's stderr."""
    deadline = time.monotonic() + 600
    started = time.monotonic()
    while proc.poll() is None and time.monotonic() < deadline:
        if (when() if when else True) and time.monotonic() - started >= delay_s:
            proc.send_signal(sig)
            break
        time.sleep(0.05)
    return proc.communicate(timeout=600)[1]


def _group_gone(proc: subprocess.Popen, wait_s: float = 10.0) -> bool:
    """Whether every process of ``proc``'s session (its workers) is gone within ``wait_s``."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep leaves nothing running either way
    return False


def _one(root: Path) -> None:
    (root / "one").mkdir()
    from tuner.sim.scans import bundled_scans_dir

    (root / "one" / "scan_01.csv").write_bytes((bundled_scans_dir() / "scan_01.csv").read_bytes())


def _trace(path: Path) -> None:
    rng, position, lines = random.Random(0), [60.0, 60.0], []
    for index in range(60):
        axis, step = index % 2, rng.choice([2, 4, 8, 16, 32]) * rng.choice([-1, 1])
        target = list(position)
        target[axis] = min(110.0, max(10.0, position[axis] + step))
        latency_s = abs(target[axis] - position[axis]) / 800 + 0.02
        lines.append(json.dumps({"from_v": position, "to_v": target, "latency_s": latency_s}))
        position = target
    path.write_text("\n".join(lines) + "\n")


def _result(ok: bool, err: str, lost: list[str], note: str) -> dict[str, object]:
    return {"code": None, "clean": ok, "traceback": "Traceback" in err, "lost": lost,
            "leaked": False, "err": f"{note}: {err[-300:]}"}


# --- the faults --------------------------------------------------------------------------------


def kill_export(root: Path, storage_db: Path, delay_s: float) -> dict[str, object]:
    shutil.copy(storage_db, root / "o.db")
    (root / "cfg.yaml").write_text("old\n")
    proc = _start(root, ["export", "--study-name", "fix_grad-HS-H", "--storage", "sqlite:///o.db",
                         "--out", "cfg.yaml", "--force", "--allow-regression"])
    err = _kill_after(proc, delay_s)
    text = (root / "cfg.yaml").read_text()
    whole = text == "old\n" or ("algorithm: fix_grad" in text and text.endswith("\n"))
    return _result(whole and not list(root.glob(".cfg.yaml*")), err,
                   [] if whole else ["cfg.yaml"], f"export killed at {delay_s:.1f} s")


def kill_benchmark(root: Path, delay_s: float) -> dict[str, object]:
    proc = _start(root, ["benchmark", "--algorithms", "fix_grad", "--regimes", "HS-H",
                         "--scans", "one", "--seeds", "1", "--jobs", "1", "--no-tracking",
                         "--quiet", "--out", "B"])
    err = _kill_after(proc, delay_s)
    out = root / "B"
    marked = (out / ".incomplete").exists() if out.exists() else False
    whole = not out.exists() or marked or (out / "results.csv").exists()
    rerun = _run(root, ["benchmark", "--algorithms", "fix_grad", "--regimes", "HS-H", "--scans",
                        "one", "--seeds", "1", "--jobs", "1", "--no-tracking", "--quiet",
                        "--out", "B"])
    replaced = rerun.returncode == 0 and not (out / ".incomplete").exists()
    return _result(whole and replaced, err + rerun.stderr, [],
                   f"benchmark killed at {delay_s:.1f} s (marked {marked}, rerun {replaced})")


def kill_benchmark_parent(root: Path, workers: int) -> dict[str, object]:
    proc = _start(root, ["benchmark", "--algorithms", "fix_grad", "--scans", "one", "--seeds",
                         "2", "--jobs", str(workers), "--no-tracking", "--quiet", "--out", "B"])
    err = _kill_after(proc, 8.0)
    gone = _group_gone(proc)
    return _result(gone, err, [], f"benchmark --jobs {workers} parent killed, workers gone {gone}")


def kill_generate(root: Path, delay_s: float) -> dict[str, object]:
    proc = _start(root, ["scans", "generate", "--n", "4", "--seed", "0", "--out", "W"])
    err = _kill_after(proc, delay_s)
    out = root / "W"
    ok = not out.exists() or (out / ".incomplete").exists() or (out / "manifest.yaml").exists()
    if ok and (out / "manifest.yaml").exists() and not (out / ".incomplete").exists():
        listed = (out / "manifest.yaml").read_text()
        ok = all(p.name in listed for p in out.glob("*.csv"))
    return _result(ok, err, [], f"scans generate killed at {delay_s:.1f} s")


def kill_tune(root: Path, storage: str, delay_s: float, sig: int) -> dict[str, object]:
    import optuna

    from tuner.optimize.storage import open_storage

    here = storage.replace("sqlite:///", f"sqlite:///{root}/").replace("journal:",
                                                                      f"journal:{root}/")
    first = _run(root, [*TUNE, "--trials", "2", "--storage", storage])
    before = _complete_numbers(here)
    proc = _start(root, [*TUNE, "--trials", "30", "--storage", storage])
    err = _kill_after(proc, delay_s, sig)
    after_kill = _complete_numbers(here)
    resumed = _run(root, [*TUNE, "--trials", "1", "--storage", storage])
    study = optuna.load_study(study_name="fix_grad-HS-H", storage=open_storage(here))
    numbers = [t.number for t in study.trials]
    unique = numbers == list(range(len(numbers)))
    kept = set(before) <= set(after_kill) <= set(_complete_numbers(here))
    ok = first.returncode == 0 and resumed.returncode == 0 and unique and kept
    if sig == signal.SIGINT:
        lines = err.strip().splitlines()
        ok = ok and proc.returncode in (130, 0) and len(lines) <= 1
    name = "SIGINT" if sig == signal.SIGINT else "SIGKILL"
    return _result(ok, err + resumed.stderr, [] if kept else ["trials"],
                   f"tune {storage.split(':')[0]} {name} at {delay_s:.1f} s, exit "
                   f"{proc.returncode}, resumed {resumed.returncode}")


def _complete_numbers(storage: str) -> list[int]:
    import optuna

    from tuner.optimize.storage import open_storage

    try:
        study = optuna.load_study(study_name="fix_grad-HS-H", storage=open_storage(storage))
    except KeyError:
        return []
    return [t.number for t in study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))]


def kill_tune_workers(root: Path) -> dict[str, object]:
    proc = _start(root, [*TUNE, "--trials", "40", "--n-workers", "2", "--storage",
                         "sqlite:///o.db"])
    err = _kill_after(proc, 10.0)
    gone = _group_gone(proc)
    return _result(gone, err, [], f"tune --n-workers 2 parent killed, workers gone {gone}")


def kill_small_write(root: Path, argv: list[str], out: str, delay_s: float) -> dict[str, object]:
    (root / out).write_text("old\n")
    proc = _start(root, argv)
    err = _kill_after(proc, delay_s)
    text = (root / out).read_text()
    whole = text == "old\n" or text.endswith("\n") and len(text) > 20
    return _result(whole and not list(root.glob(f".{out}*.tmp")), err,
                   [] if whole else [out], f"{argv[0]} killed at {delay_s:.1f} s")


def fault_cases() -> list[tuple[str, Callable[[Path], dict[str, object]]]]:
    """(id, run(root)) of every fault; ``run`` gets a fresh folder holding ``one/``."""
    storage_db = Path(tempfile.mkdtemp(prefix="sweep-db-")) / "o.db"

    def make_storage(root: Path) -> None:
        if not storage_db.exists():
            _run(root, [*TUNE, "--trials", "1", "--storage", f"sqlite:///{storage_db}"])

    cases: list[tuple[str, Callable[[Path], dict[str, object]]]] = []
    for delay_s in (0.5, 2.0, 4.0, 6.0):
        cases.append((f"sigkill-export-{delay_s}",
                      lambda r, d=delay_s: (make_storage(r), kill_export(r, storage_db, d))[1]))
    for delay_s in (3.0, 6.0, 9.0):
        cases.append((f"sigkill-benchmark-{delay_s}", lambda r, d=delay_s: kill_benchmark(r, d)))
    cases.append(("sigkill-benchmark-parent-jobs-2", lambda r: kill_benchmark_parent(r, 2)))
    for delay_s in (2.0, 4.0):
        cases.append((f"sigkill-scans-generate-{delay_s}",
                      lambda r, d=delay_s: kill_generate(r, d)))
    for storage in ("sqlite:///o.db", "journal:j.log"):
        for delay_s in (4.0, 8.0):
            cases.append((f"sigkill-tune-{storage.split(':')[0]}-{delay_s}",
                          lambda r, s=storage, d=delay_s: kill_tune(r, s, d, signal.SIGKILL)))
    cases.append(("sigint-tune-sqlite", lambda r: kill_tune(r, "sqlite:///o.db", 6.0,
                                                           signal.SIGINT)))
    cases.append(("sigkill-tune-parent-workers-2", kill_tune_workers))
    for delay_s in (1.0, 3.0):
        cases.append((f"sigkill-calibrate-{delay_s}", lambda r, d=delay_s: (
            _trace(r / "t.jsonl"),
            kill_small_write(r, ["calibrate", "--from-trace", "t.jsonl", "--out", "cal.yaml"],
                             "cal.yaml", d))[1]))
        cases.append((f"sigkill-scans-convert-{delay_s}", lambda r, d=delay_s: kill_small_write(
            r, ["scans", "convert", "one/scan_01.csv", "--out", "c.csv"], "c.csv", d)))
    return cases


def run_fault(run: Callable[[Path], dict[str, object]]) -> dict[str, object]:
    """Run one fault in a fresh folder holding ``one/`` (a one-scan folder)."""
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        _one(root)
        try:
            return run(root)
        except Exception as exc:  # noqa: BLE001 - a harness failure is reported, not fatal
            return _result(False, repr(exc), [], "the fault's own check failed")
