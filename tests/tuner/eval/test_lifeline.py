"""Workers die with their parent: a SIGKILLed parent leaves no orphan computing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]

#: The parent: starts one child that calls die_with_parent, prints the child's pid, waits.
PARENT = textwrap.dedent("""
    import os, subprocess, sys, time
    child = subprocess.Popen([sys.executable, "-c", sys.argv[1], str(os.getpid())])
    print(child.pid, flush=True)
    time.sleep(120)
""")
CHILD = textwrap.dedent("""
    import sys, time
    import tuner.eval.lifeline as lifeline
    if {watchdog_only}:
        lifeline._set_parent_death_signal = lambda: False
    lifeline.die_with_parent(int(sys.argv[1]), interval_s=0.2)
    time.sleep(120)
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as stat:  # a zombie is dead, only not yet reaped
        return stat.read().split(")")[-1].split()[0] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("watchdog_only", [False, True], ids=["prctl", "watchdog"])
def test_a_worker_dies_within_seconds_of_its_parents_sigkill(watchdog_only: bool) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, CHILD.format(watchdog_only=watchdog_only)],
        stdout=subprocess.PIPE, text=True, env=env)
    try:
        child_pid = int(parent.stdout.readline())
        time.sleep(3.0)  # the child has imported and armed itself
        assert _alive(child_pid)
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 10.0
        while _alive(child_pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(child_pid), "the child outlived its SIGKILLed parent by 10 s"
    finally:
        parent.kill()
        parent.wait()


def test_a_worker_whose_parent_is_already_gone_exits_at_once() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    code = ("import tuner.eval.lifeline as l; l.die_with_parent(1 if l.os.getppid() != 1 "
            "else 2); print('survived')")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=60)
    assert done.returncode == 1 and "survived" not in done.stdout


def test_a_spawned_worker_that_imports_tuner_dies_with_its_parent(tmp_path: Path) -> None:
    """No initialiser: importing :mod:`tuner` in a multiprocessing child arms the guard."""
    (tmp_path / "spawned_target.py").write_text(textwrap.dedent("""
        import time
        import tuner  # noqa: F401 - arms the guard


        def work() -> None:
            time.sleep(120)
    """))
    parent_code = textwrap.dedent("""
        import multiprocessing, time
        import spawned_target
        if __name__ == "__main__":
            child = multiprocessing.get_context("spawn").Process(target=spawned_target.work)
            child.start()
            print(child.pid, flush=True)
            time.sleep(120)
    """)
    (tmp_path / "parent.py").write_text(parent_code)
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{tmp_path}"}
    parent = subprocess.Popen([sys.executable, str(tmp_path / "parent.py")],
                              stdout=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        child_pid = int(parent.stdout.readline())
        deadline = time.monotonic() + 60.0  # the child has imported tuner
        while time.monotonic() < deadline and not _armed(child_pid):
            time.sleep(0.2)
        assert _alive(child_pid)
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 10.0
        while _alive(child_pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(child_pid)
    finally:
        parent.kill()
        parent.wait()


def _armed(pid: int) -> bool:
    """The process runs a second thread (the watchdog)."""
    try:
        return len(os.listdir(f"/proc/{pid}/task")) >= 2
    except FileNotFoundError:
        return False


def test_the_main_process_is_not_guarded() -> None:
    """Only multiprocessing children die with their parent, never a command itself."""
    import tuner.eval.lifeline as lifeline

    lifeline.guard_spawned_child()
    assert (
        os.getpid() not in [p for p in lifeline._WATCHED]
        and os.getppid() not in lifeline._WATCHED
    )
