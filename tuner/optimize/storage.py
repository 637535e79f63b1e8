"""Optuna storages by URL, with a heartbeat no RUNNING trial can escape.

The one module that reads a storage URL. :func:`parse_storage_url` parses it
(SQLAlchemy's ``make_url``; the ``journal:PATH`` prefix) into a
:class:`StorageUrl`; :func:`check_storage` checks one without creating
anything; :func:`open_storage` turns it into a storage, creating a new local
file or (``must_exist=True``) only opening an existing one. SQLite, PostgreSQL
and MySQL become a :class:`HeartbeatRDBStorage` (a trial whose worker died is
marked failed when the study is next run), ``journal:PATH`` a journal file
that keeps only whole records (:mod:`tuner.optimize.journal`).
A missing folder is created only for the default ``runs/`` folder of the
working folder, as for the tracking store. Errors are one line with the URL
masked. Optuna's private RDB pieces are reached only through
:mod:`tuner.optimize.optuna_rdb`.
"""

from __future__ import annotations

import os
import time
import urllib.parse
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path

import optuna

from tuner.errors import MissingStorageError, StudyError
from tuner.optimize.optuna_rdb import HookedRDBStorage, trial_id
from tuner.tracking.uris import driver_uri, first_line, mask_uri, remember_secrets

HEARTBEAT_ENV = "ALIGNTUNE_HEARTBEAT_S"
DEFAULT_HEARTBEAT_S = 30


def default_heartbeat_s() -> int:
    """``$ALIGNTUNE_HEARTBEAT_S`` if set (seconds, >= 1), else :data:`DEFAULT_HEARTBEAT_S`.

    Raises:
        StudyError: the variable is not an integer >= 1.
    """
    text = os.environ.get(HEARTBEAT_ENV, "").strip()
    if not text:
        return DEFAULT_HEARTBEAT_S
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise StudyError(f"{HEARTBEAT_ENV}={text!r}; expected an integer number of seconds >= 1")
    return value


#: The prefix of a journal-file storage URL (``journal:PATH``).
JOURNAL_PREFIX = "journal:"
#: The storage ``aligntune tune`` and ``export`` use when given none.
DEFAULT_STORAGE = "sqlite:///runs/optuna.db"
#: The folder a missing parent may be created for: ``runs/`` of the working folder.
DEFAULT_FOLDER = Path("runs")
_RDB_BACKENDS = ("sqlite", "postgresql", "mysql")
_SUPPORTED = "expected sqlite:///PATH, postgresql://..., mysql://... or journal:PATH"


@dataclass(frozen=True)
class StorageUrl:
    """A parsed storage URL.

    Attributes:
        text: the URL as given (it may hold a password: show :attr:`masked`).
        backend: ``journal``, ``sqlite``, ``postgresql`` or ``mysql``.
        path: the local file (journal or SQLite database), relative paths kept;
            None for a database server or an in-memory SQLite database.
    """

    text: str
    backend: str
    path: Path | None

    @property
    def masked(self) -> str:
        """The URL with its password hidden (what may be printed or stored)."""
        return mask_uri(self.text)

    @property
    def in_memory(self) -> bool:
        """An in-memory SQLite database (``sqlite://``): gone when the process exits."""
        return self.backend == "sqlite" and self.path is None

    def absolute(self) -> str:
        """The URL with a relative SQLite or journal path made absolute (query kept)."""
        if self.path is None or self.path.is_absolute():
            return self.text
        if self.backend == "journal":
            return JOURNAL_PREFIX + str(self.path.resolve())
        query = urllib.parse.urlsplit(self.text).query
        return f"sqlite:///{self.path.resolve()}" + (f"?{query}" if query else "")


def parse_storage_url(url: str) -> StorageUrl:
    """Parse an Optuna storage URL (SQLAlchemy's ``make_url``) or ``journal:PATH``.

    Raises:
        StudyError: an unsupported scheme, an unparsable URL or an empty journal path.
    """
    if url.startswith(JOURNAL_PREFIX):
        name = url[len(JOURNAL_PREFIX):]
        if not name.strip():
            raise StudyError(f"storage {url!r} names no file; expected journal:PATH")
        return StorageUrl(url, "journal", Path(name))
    remember_secrets(url)
    scheme = url.split(":", 1)[0].split("+", 1)[0].lower()
    if scheme not in _RDB_BACKENDS:
        raise StudyError(f"storage URL {mask_uri(url)!r} is not supported; {_SUPPORTED}")
    from sqlalchemy.engine import make_url

    try:
        parsed = make_url(url)
    except Exception as exc:  # noqa: BLE001 - sqlalchemy raises several kinds; one line
        raise StudyError(f"cannot open storage {mask_uri(url)!r}: {first_line(exc)}") from None
    backend = parsed.get_backend_name()
    path = None
    if backend == "sqlite" and parsed.database not in (None, "", ":memory:"):
        path = Path(parsed.database)
    return StorageUrl(url, backend, path)


def check_storage(url: str) -> StorageUrl:
    """Fail on a storage URL that cannot be opened, creating nothing.

    A local file that does not exist yet (``sqlite:///PATH``, ``journal:PATH``) is
    only parsed and its folder checked: opening it would create it. An in-memory
    SQLite database is refused (the study would vanish at exit). Anything else
    is opened, so an unreachable server fails here, before any study or run exists.

    Raises:
        StudyError: the first problem, in one line with the URL masked.
    """
    parsed = parse_storage_url(url)
    if parsed.in_memory:
        raise StudyError(f"storage {parsed.masked!r} is an in-memory database, gone when the "
                         "process exits; expected sqlite:///PATH of a file")
    if parsed.path is None:
        open_storage(url)
        return parsed
    if not parsed.path.is_file():
        _check_new_file(parsed)
        return parsed
    if parsed.backend == "sqlite":
        open_storage(url)
    return parsed


def _check_new_file(parsed: StorageUrl) -> None:
    """A storage file to be created: its path must be free and its folder exist (or be runs/)."""
    path = parsed.path
    if path.exists():
        raise StudyError(f"storage {parsed.masked!r} points at {str(path)!r}, which is not a "
                         "file; expected sqlite:///PATH of a database file"
                         if parsed.backend == "sqlite" else
                         f"storage {parsed.masked!r} points at {str(path)!r}, which is not a "
                         "file; expected journal:PATH of a journal file")
    folder = next(p for p in path.absolute().parents if p.exists())
    if not folder.is_dir():
        raise StudyError(
            f"storage {parsed.masked!r}: {str(folder)!r} is a file, so the database "
            "cannot be created under it; expected sqlite:///PATH in a folder"
        )
    parent = path.absolute().parent
    if not parent.is_dir() and parent != DEFAULT_FOLDER.absolute():
        raise StudyError(f"storage {parsed.masked!r} points into missing folder "
                         f"{str(parent)!r}; expected an existing folder")


def open_storage(url: str, heartbeat_s: int | None = None,
                 must_exist: bool = False) -> optuna.storages.BaseStorage:
    """The Optuna storage behind ``url`` (RDB URL or ``journal:PATH``).

    Args:
        url: ``sqlite:///PATH``, ``postgresql://...``, ``mysql://...`` or ``journal:PATH``;
            a bare ``postgresql://`` uses SQLAlchemy's default driver (psycopg 3 with
            SQLAlchemy 2.1), or the other one when only that is installed
            (:func:`tuner.tracking.uris.driver_uri`).
        heartbeat_s: RDB heartbeat interval (s); None: :func:`default_heartbeat_s`.
        must_exist: open an existing local file only, never create one (export).

    Raises:
        MissingStorageError: ``must_exist`` and the local file is not there.
        StudyError: a malformed or unreachable storage, or a new file in a missing
            folder (the URL is masked).
    """
    parsed = parse_storage_url(url)
    if parsed.path is not None and not parsed.path.is_file():
        if must_exist:
            raise MissingStorageError(
                f"storage {parsed.masked!r}: no such file {str(parsed.path)!r}; expected the "
                "storage of an 'aligntune tune' run (see --storage)")
        _check_new_file(parsed)
        parsed.path.parent.mkdir(parents=True, exist_ok=True)  # only runs/ can be missing
    if parsed.backend == "journal":
        from tuner.optimize.journal import WholeRecordJournalBackend

        try:
            return optuna.storages.JournalStorage(
                WholeRecordJournalBackend(str(parsed.path), repair=not must_exist))
        except OSError as exc:
            raise StudyError(f"cannot open storage {parsed.masked!r}: {first_line(exc)}") from None
    heartbeat_s = default_heartbeat_s() if heartbeat_s is None else heartbeat_s
    new_file = parsed.path is not None and not parsed.path.exists()
    try:
        return _rdb_storage(driver_uri(url), heartbeat_s, pre_ping=parsed.backend != "sqlite")
    except Exception as exc:  # sqlalchemy raises many kinds; one line for the user
        if new_file and parsed.path.is_file() and parsed.path.stat().st_size == 0:
            parsed.path.unlink()  # e.g. a full disk: no empty database left behind
        raise StudyError(f"cannot open storage {parsed.masked!r}: {first_line(exc)}") from None


def _rdb_storage(url: str, heartbeat_s: int, pre_ping: bool,
                 attempts: int = 5) -> optuna.storages.RDBStorage:
    """An RDBStorage; retried when concurrent processes race to create the tables.

    Two processes opening an empty database both issue ``CREATE TABLE``; the
    loser fails with a duplicate-object error (SQLite: "table ... already
    exists"), and a second try finds the tables made.
    """
    import sqlalchemy.exc

    for attempt in range(attempts):
        try:
            with warnings.catch_warnings():  # the heartbeat is "experimental" in Optuna 5
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                return HeartbeatRDBStorage(
                    url,
                    heartbeat_interval=heartbeat_s,
                    grace_period=2 * heartbeat_s,
                    engine_kwargs=_engine_kwargs(url, pre_ping),
                )
        except (sqlalchemy.exc.IntegrityError, sqlalchemy.exc.ProgrammingError,
                sqlalchemy.exc.OperationalError, optuna.exceptions.StorageInternalError) as exc:
            lost_race = not isinstance(exc, sqlalchemy.exc.OperationalError) or (
                "already exists" in str(exc))  # SQLite's word for the same race
            if not lost_race or attempt == attempts - 1:
                raise
            time.sleep(0.2 * (attempt + 1))
    raise AssertionError("unreachable")


#: Seconds a SQLite writer waits for another process's transaction to end.
SQLITE_BUSY_TIMEOUT_S = 60.0


def _engine_kwargs(url: str, pre_ping: bool) -> dict[str, object]:
    if url.startswith("sqlite"):
        # The driver opens no transaction itself; _serialise_sqlite issues BEGIN IMMEDIATE.
        return {"connect_args": {"isolation_level": None, "timeout": SQLITE_BUSY_TIMEOUT_S}}
    return {"pool_pre_ping": True} if pre_ping else {}


def _serialise_sqlite(engine: object) -> None:
    """Make every transaction on a SQLite ``engine`` take the write lock at BEGIN.

    Python's sqlite3 driver starts a transaction only at the first write, so
    Optuna's read-then-update (popping an enqueued trial: "is it WAITING? then
    RUNNING") runs its read outside the transaction, and two processes can both
    pop the same trial: with ``--n-workers 2`` on SQLite, trial 0 ran twice and
    one worker died with "Cannot tell a COMPLETE trial". With ``BEGIN
    IMMEDIATE`` the second process waits (up to :data:`SQLITE_BUSY_TIMEOUT_S`)
    and then sees the trial RUNNING. This is SQLAlchemy's documented recipe
    for pysqlite; Optuna's transactions are milliseconds long.
    """
    import sqlalchemy

    @sqlalchemy.event.listens_for(engine, "begin")
    def _begin_immediate(connection: sqlalchemy.engine.Connection) -> None:
        connection.exec_driver_sql("BEGIN IMMEDIATE")


class HeartbeatRDBStorage(HookedRDBStorage):
    """An ``RDBStorage`` on which no RUNNING trial can escape the heartbeat.

    On SQLite its transactions are serialised (:func:`_serialise_sqlite`), so
    several local aligntune workers can share a SQLite study safely (reads
    queue behind writes too; a plain Optuna process on the same file, e.g.
    optuna-dashboard, does not take part in that and can still race).

    Optuna creates a trial RUNNING and starts its heartbeat thread a few
    queries later; a worker killed in between leaves a RUNNING trial with no
    heartbeat row, which Optuna never calls stale, so it stays RUNNING for
    ever. Here a trial gets its first heartbeat as soon as it is RUNNING, and a
    RUNNING trial that has none and started more than the grace period ago
    counts as stale too (its start is the creating client's clock, in UTC, so
    workers on other hosts need synchronised clocks, as Optuna's durations do).
    Unlike plain Optuna, this also fails a trial made by ``ask()`` outside
    ``optimize()`` and left RUNNING past the grace period without a heartbeat;
    aligntune itself runs every trial through ``optimize()``.
    """

    def __init__(self, url: str, **kwargs: object) -> None:
        super().__init__(url, **kwargs)
        self._serialise_if_sqlite()

    def __setstate__(self, state: dict) -> None:
        super().__setstate__(state)
        self._serialise_if_sqlite()

    def _serialise_if_sqlite(self) -> None:
        if self.engine.dialect.name == "sqlite":
            _serialise_sqlite(self.engine)

    def on_trial_created(self, trial: optuna.trial.FrozenTrial) -> optuna.trial.FrozenTrial:
        if trial.state == optuna.trial.TrialState.RUNNING:
            self.record_heartbeat(trial_id(trial))
        return trial

    def set_trial_state_values(self, trial_id: int, state: optuna.trial.TrialState,
                               values: Sequence[float] | None = None) -> bool:
        changed = super().set_trial_state_values(trial_id, state, values)
        if changed and state == optuna.trial.TrialState.RUNNING:  # a WAITING trial popped
            self.record_heartbeat(trial_id)
        return changed

    def stale_trial_ids(self, study_id: int, optuna_stale: Sequence[int]) -> list[int]:
        stale = list(optuna_stale)
        grace_s = self.grace_period or 2 * (self.heartbeat_interval or 0)
        oldest = datetime.now(timezone.utc).replace(tzinfo=None) - timedelta(seconds=grace_s)
        unbeaten = self.running_trial_ids_without_heartbeat(study_id, oldest)
        return stale + [t for t in unbeaten if t not in stale]
