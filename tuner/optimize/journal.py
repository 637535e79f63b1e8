"""A journal-file backend whose file keeps only whole records, whatever the disk does.

Optuna's :class:`~optuna.storages.journal.JournalFileBackend` appends each batch
of records with one buffered write. On a full disk the write stops part-way and
leaves a torn last line; Optuna skips a torn *last* line when reading, but the
next append (once space is freed) is glued onto it, and from then on the
journal raises ``JSONDecodeError`` at that line: every trial of every study in
the file is unreadable. :class:`WholeRecordJournalBackend` writes a batch with
``os.write`` under the journal's lock and, when the write fails, truncates the
file back to its size before the batch (truncating needs no free space), so a
failed append leaves the journal exactly as it was. A torn tail left by an
older writer (or a crash mid-write) is cut off, under the same lock, when the
journal is opened.
"""

from __future__ import annotations

import json
import logging
import os
from typing import Any

from optuna.storages.journal import JournalFileBackend, JournalFileSymlinkLock

logger = logging.getLogger(__name__)
_CHUNK = 1 << 16


class WholeRecordJournalBackend(JournalFileBackend):
    """A :class:`JournalFileBackend` that never leaves a partial record in its file.

    Args:
        file_path: the journal file (created empty when missing, as Optuna does).
        repair: cut a torn last record on opening (False for a read-only use such as
            export: reading skips a torn last record anyway).
    """

    def __init__(self, file_path: str, repair: bool = True) -> None:
        self._whole_lock = JournalFileSymlinkLock(file_path)
        super().__init__(file_path, self._whole_lock)
        if not repair:
            return
        self._whole_lock.acquire()
        try:
            _cut_torn_tail(file_path)
        finally:
            self._whole_lock.release()

    def append_logs(self, logs: list[dict[str, Any]]) -> None:
        data = ("\n".join(json.dumps(log, separators=(",", ":")) for log in logs)
                + "\n").encode("utf-8")
        self._whole_lock.acquire()
        try:
            _append_whole(self._file_path, data)
        finally:
            self._whole_lock.release()


def _append_whole(path: str, data: bytes) -> None:
    """Append ``data`` to ``path`` and fsync; on failure the file is cut back to its old size."""
    fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    try:
        size = os.fstat(fd).st_size
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        except OSError:
            os.ftruncate(fd, size)  # frees what the cut-short write took
            raise
    finally:
        os.close(fd)


#: How every journal record starts (Optuna writes compact JSON, ``op_code`` first).
RECORD_START = b'{"op_code":'


def _cut_torn_tail(path: str) -> int:
    """Truncate ``path`` after its last newline; the number of bytes cut (0: it was whole).

    Only a journal's torn record is cut: the kept part must be whole lines and the
    tail must start like a record, so a file that is not a journal (a binary file
    given by mistake) is never changed.
    """
    with open(path, "rb+") as handle:
        end = handle.seek(0, os.SEEK_END)
        position = end
        while position > 0:
            start = max(0, position - _CHUNK)
            handle.seek(start)
            chunk = handle.read(position - start)
            newline = chunk.rfind(b"\n")
            if newline >= 0:
                keep = start + newline + 1
                break
            position = start
        else:
            keep = 0
        handle.seek(keep)
        tail = handle.read(len(RECORD_START))
        if keep == end or tail != RECORD_START[: len(tail)]:
            return 0  # whole, or not a journal record: leave the file alone
        handle.truncate(keep)
    logger.warning("journal %s: cut a torn last record of %d bytes (a write cut short, e.g. by "
                   "a full disk); every whole record is kept", path, end - keep)
    return end - keep
