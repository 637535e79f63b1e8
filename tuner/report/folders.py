"""Outputs of several files (a benchmark folder, a generated world): complete or marked so.

:func:`staged_folder` hands the writer a hidden sibling folder
(``.<name>.partial-<pid>-<random>``) and, when the writer is done, moves each
file into the real folder under an :data:`INCOMPLETE_MARKER` file that is
removed last. So a process killed while it computes leaves the real folder as
it was (and its hidden stage, which the next run removes once its pid is gone);
one killed while the files move leaves the marker. A re-run replaces an
incomplete folder's files.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

#: The file that marks a folder whose files are not all written yet.
INCOMPLETE_MARKER = ".incomplete"


def is_incomplete(folder: Path) -> bool:
    """True when ``folder`` was left half-written (it holds :data:`INCOMPLETE_MARKER`)."""
    return (Path(folder) / INCOMPLETE_MARKER).exists()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def _remove_dead_stages(out_dir: Path) -> None:
    """Remove the hidden stages of ``out_dir`` whose writing process is gone."""
    for stage in out_dir.parent.glob(f".{out_dir.name}.partial-*"):
        pid = stage.name.rsplit(".partial-", 1)[1].split("-", 1)[0]
        if pid.isdigit() and not _pid_alive(int(pid)):
            shutil.rmtree(stage, ignore_errors=True)


def publish(stage: Path, out_dir: Path) -> None:
    """Move every file of ``stage`` into ``out_dir`` (replacing same names), marker first
    and last.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    marker = out_dir / INCOMPLETE_MARKER
    marker.write_text("written by aligntune; files are still being moved in\n")
    for source in sorted(p for p in stage.rglob("*") if p.is_file()):
        target = out_dir / source.relative_to(stage)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(source, target)
    marker.unlink()
    shutil.rmtree(stage, ignore_errors=True)


@contextlib.contextmanager
def staged_folder(out_dir: str | Path) -> Iterator[Path]:
    """A folder to write ``out_dir``'s files into; they reach ``out_dir`` only on success.

    Args:
        out_dir: the real output folder (new or existing; its parent is created).

    Yields:
        The hidden stage folder, on the same file system as ``out_dir``.
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    _remove_dead_stages(out_dir)
    stage = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-{os.getpid()}-",
                                  dir=out_dir.parent))
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    publish(stage, out_dir)
