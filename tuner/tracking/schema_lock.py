"""One process at a time creates (or upgrades) MLflow's tables on a PostgreSQL server.

MLflow creates a fresh database's tables in its store's constructor, with no
lock between processes: several ``tune`` processes opening one new tracking
database at once run ``CREATE TABLE`` together, and the losers fail with
PostgreSQL's ``UniqueViolation`` (or find the tables made but not yet migrated).
:func:`schema_lock` holds a PostgreSQL session advisory lock (scoped to the
database by the server) around the first contact, so the first process builds
the schema whole and the others then find it complete. Any other URI gets no
lock (SQLite stores are serialised with a file lock in
:func:`tuner.tracking.tracker.open_client`).
"""

from __future__ import annotations

import contextlib
import hashlib
import time
from collections.abc import Iterator

from tuner.errors import TrackingError
from tuner.tracking.uris import driver_uri, mask_uri

#: The advisory-lock key (a signed 64-bit integer) every aligntune process uses.
LOCK_KEY = int.from_bytes(hashlib.sha256(b"aligntune: mlflow schema").digest()[:8], "big",
                          signed=True)
#: Seconds a process waits for another one to finish creating the schema.
LOCK_WAIT_S = 300.0
_POLL_S = 0.1


def is_postgresql(uri: str) -> bool:
    """Whether ``uri`` is a PostgreSQL URL (any driver)."""
    return uri.split(":", 1)[0].split("+", 1)[0].lower() in ("postgresql", "postgres")


@contextlib.contextmanager
def schema_lock(uri: str, wait_s: float = LOCK_WAIT_S) -> Iterator[None]:
    """Hold the database's aligntune schema lock for the block (no-op unless PostgreSQL).

    Args:
        uri: the tracking URI (its password is never shown).
        wait_s: give up after this many seconds another process holds the lock.

    Raises:
        TrackingError: the lock was held by another process for ``wait_s``.
    """
    if not is_postgresql(uri):
        yield
        return
    import sqlalchemy
    from sqlalchemy.pool import NullPool

    engine = sqlalchemy.create_engine(driver_uri(uri), poolclass=NullPool)
    try:
        with engine.connect() as connection:
            connection = connection.execution_options(isolation_level="AUTOCOMMIT")
            _acquire(connection, uri, wait_s)
            try:
                yield
            finally:
                connection.execute(sqlalchemy.text("SELECT pg_advisory_unlock(:key)"),
                                   {"key": LOCK_KEY})
    finally:
        engine.dispose()


def _acquire(connection: object, uri: str, wait_s: float) -> None:
    import sqlalchemy

    deadline = time.monotonic() + wait_s
    query = sqlalchemy.text("SELECT pg_try_advisory_lock(:key)")
    while not connection.execute(query, {"key": LOCK_KEY}).scalar():  # type: ignore[attr-defined]
        if time.monotonic() > deadline:
            raise TrackingError(
                f"MLflow tracking database {mask_uri(uri)}: another process has been creating "
                f"its tables for {wait_s:.0f} s; expected it to finish (or end it and rerun)")
        time.sleep(_POLL_S)
