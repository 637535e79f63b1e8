"""Where a run comes from: the package version and git state, and process identity."""

from __future__ import annotations

import os
import socket
import subprocess
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

from tuner.tracking import tags as T


def provenance() -> dict[str, str]:
    """Package version, git commit and dirty flag of the aligntune source tree.

    Returns:
        ``{"aligntune.version", "aligntune.git_commit", "aligntune.git_dirty"}``;
        ``"unknown"`` where a value cannot be found (not a checkout, no git).
    """
    try:
        version = metadata.version("aligntune")
    except metadata.PackageNotFoundError:
        version = "unknown"
    commit = _git("rev-parse", "HEAD")
    dirty = _git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {
        T.VERSION: version,
        T.GIT_COMMIT: commit or "unknown",
        T.GIT_DIRTY: "unknown" if dirty is None else str(bool(dirty)).lower(),
    }


def _git(*args: str) -> str | None:
    """Output of ``git <args>`` in the source folder, None on any failure."""
    try:
        done = subprocess.run(
            ["git", *args],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=2.0,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip()


def process_identity(pid: int | None = None) -> str | None:
    """``<boot id>:<pid namespace>:<pid>:<start time>`` of a process, None if unknown.

    Linux only (read from ``/proc``); None elsewhere, or when ``pid`` (default:
    this process) does not exist. Two processes with the same identity are
    the same process: a recycled pid has another start time.
    """
    pid = os.getpid() if pid is None else pid
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
        namespace = os.readlink("/proc/self/ns/pid").replace(":", "")
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    start_ticks = stat.rsplit(")", 1)[1].split()[19]  # field 22, after the command name
    return f"{boot}:{namespace}:{pid}:{start_ticks}"


def process_tags(pid: int | None = None) -> dict[str, str]:
    """Readable tags naming a process: host, pid, start time, and what tells it from a reuse.

    Returns:
        ``aligntune.host`` and ``aligntune.pid`` always; on Linux also
        ``aligntune.process_started_utc`` (ISO 8601, to the second),
        ``aligntune.boot_id``, ``aligntune.pid_namespace`` and
        ``aligntune.process_start_ticks`` (the kernel's start time in clock ticks:
        a recycled pid has another one). Empty dict for a ``pid`` that does not exist.
    """
    identity = process_identity(pid)
    pid = os.getpid() if pid is None else pid
    tags = {T.HOST: socket.gethostname(), T.PID: str(pid)}
    if identity is None:
        return tags if pid == os.getpid() else {}
    boot, namespace, _, ticks = identity.split(":")
    tags.update({T.BOOT_ID: boot, T.PID_NAMESPACE: namespace, T.PROCESS_START_TICKS: ticks})
    started = _started_utc(int(ticks))
    if started:
        tags[T.PROCESS_STARTED_UTC] = started
    return tags


def _started_utc(start_ticks: int) -> str | None:
    """Wall-clock start of a process from its start ticks (``btime`` of ``/proc/stat``)."""
    try:
        btime = next(int(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                     if line.startswith("btime "))
        ticks_per_s = os.sysconf("SC_CLK_TCK")
    except (OSError, StopIteration, ValueError):
        return None
    when = datetime.fromtimestamp(btime + start_ticks / ticks_per_s, tz=timezone.utc)
    return when.isoformat(timespec="seconds")
