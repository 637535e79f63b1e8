"""Worker processes die with their parent: no orphan keeps computing after a SIGKILL.

:func:`die_with_parent` is called first thing in a worker (a process pool's
initialiser, a tune worker's entry point). On Linux it asks the kernel for a
parent-death signal (``prctl(PR_SET_PDEATHSIG, SIGKILL)`` through ctypes); on
every platform it also starts a daemon thread that polls the parent's pid and
kills the worker when the parent is gone (the fallback where ``prctl`` is
missing, and a second guard: the kernel's signal follows the parent *thread*
that started the worker).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time

#: ``PR_SET_PDEATHSIG`` of ``<linux/prctl.h>``.
PR_SET_PDEATHSIG = 1
#: How often the watchdog thread looks at the parent's pid, s.
WATCH_INTERVAL_S = 1.0
#: Parent pids this process already watches -> whether the kernel signal is set.
_WATCHED: dict[int, bool] = {}


def _set_parent_death_signal() -> bool:
    """Ask Linux to SIGKILL this process when its parent exits; False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _parent_gone(parent_pid: int) -> bool:
    """The parent exited: this process was re-parented (to init or a subreaper)."""
    return os.getppid() != parent_pid


def _watch(parent_pid: int, interval_s: float) -> None:
    while True:
        time.sleep(interval_s)
        if _parent_gone(parent_pid):
            os.kill(os.getpid(), signal.SIGKILL)


def die_with_parent(parent_pid: int | None = None,
                    interval_s: float = WATCH_INTERVAL_S) -> bool:
    """Make this (worker) process die when ``parent_pid`` exits.

    Args:
        parent_pid: the process that started this one (None: the current parent);
            pass the pid the parent read itself, so a parent that died before this
            call is noticed.
        interval_s: the watchdog's polling interval, s.

    Returns:
        True if the kernel's parent-death signal is set (Linux), False when only
        the watchdog guards the process.
    """
    parent_pid = os.getppid() if parent_pid is None else parent_pid
    if parent_pid in _WATCHED:
        return _WATCHED[parent_pid]
    kernel = _set_parent_death_signal()
    if _parent_gone(parent_pid):  # the parent died before the signal was set
        os._exit(1)
    threading.Thread(target=_watch, args=(parent_pid, interval_s), daemon=True,
                     name="aligntune-parent-watch").start()
    _WATCHED[parent_pid] = kernel
    return kernel


def guard_spawned_child() -> None:
    """In a ``multiprocessing`` child, :func:`die_with_parent` at once (else nothing).

    Called when :mod:`tuner` is first imported, which in a spawned worker is while
    it unpickles its task, long before a pool's initialiser runs (the imports of a
    worker took over a minute on a loaded machine).
    """
    import multiprocessing
    import multiprocessing.spawn

    parent = multiprocessing.parent_process()
    if parent is not None and parent.pid is not None:
        die_with_parent(parent.pid)
    elif _spawning(multiprocessing):  # still starting up: no parent_process yet
        die_with_parent(os.getppid())


def _spawning(multiprocessing: object) -> bool:
    """This process is a ``spawn`` child still importing and unpickling what it runs."""
    current = multiprocessing.current_process()  # type: ignore[attr-defined]
    return bool(getattr(current, "_inheriting", False)  # set by spawn for its start-up
                or multiprocessing.spawn.is_forking(sys.argv))  # type: ignore[attr-defined]
