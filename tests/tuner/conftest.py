"""Fixtures shared by the tuner tests."""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from pathlib import Path

import pytest

from tuner.errors import StudyError
from tuner.optimize.storage import open_storage
from tuner.sim.scans import bundled_scans_dir

#: The PostgreSQL server of the multi-worker and client tests (trust auth on this machine kind).
POSTGRES_URL = os.environ.get("ALIGNTUNE_TEST_POSTGRES",
                              "postgresql://postgres@127.0.0.1:5432/test")


@pytest.fixture(scope="module")
def scans(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A user-style scans folder of three bundled scans (27 scenarios: quick studies)."""
    folder = tmp_path_factory.mktemp("scans")
    for name in ("scan_01", "scan_04", "scan_07"):
        (folder / f"{name}.csv").write_bytes((bundled_scans_dir() / f"{name}.csv").read_bytes())
    return folder


@pytest.fixture(scope="module")
def postgres() -> str:
    """The bare PostgreSQL URL (no driver named); skip without a server, fail without one
    under CI.
    """
    assert POSTGRES_URL.startswith("postgresql://"), "the point is a URL naming no driver"
    try:
        open_storage(POSTGRES_URL)
    except StudyError as exc:
        if os.environ.get("CI"):
            pytest.fail(f"PostgreSQL is required under CI: {exc}")
        pytest.skip(f"no PostgreSQL: {exc}")
    return POSTGRES_URL


def _execute_autocommit(url: str, statement: str) -> None:
    """Run one SQL statement outside a transaction (CREATE/DROP DATABASE or SCHEMA)."""
    import psycopg2

    connection = psycopg2.connect(url)
    try:
        connection.autocommit = True
        with connection.cursor() as cursor:
            cursor.execute(statement)
    finally:
        connection.close()


@pytest.fixture
def pg_execute(postgres: str) -> Callable[[str, str], None]:
    """``pg_execute(url, statement)``: one autocommit statement on a database of the server."""
    return _execute_autocommit


def _take_ctrl_c() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def interruptible() -> Callable[[], None]:
    """A ``preexec_fn`` for a child the test will Ctrl-C (``send_signal(SIGINT)``).

    A test runner started as a background job of a non-interactive shell inherits
    SIGINT ignored, and so would the child: Python then installs no KeyboardInterrupt
    handler and the signal is lost. The child gets the default disposition back.
    """
    return _take_ctrl_c
