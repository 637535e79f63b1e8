"""Tracking URIs: the default store, masking secrets, and fail-fast reachability checks.

Every URI that aligntune logs, stores or prints goes through :func:`mask_uri`
first, so a password in a storage or tracking URI never leaves the process.
"""

from __future__ import annotations

import http.client
import os
import re
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from tuner.errors import TrackingError

HEALTH_TIMEOUT_S = 2.0
_SCHEMES = ("http", "https", "sqlite", "postgresql", "mysql", "mssql", "file", "databricks")

#: A URL in a text: ``scheme://`` up to the next blank or quote.
_URL = re.compile(r"(?i)\b[a-z][a-z0-9+.\-]*://[^\s'\"]*")
#: ``scheme://user:password@``: the password runs to the URL's *last* ``@``, so one
#: holding ``/``, ``?``, ``#`` or a stray ``@`` is masked whole.
_USERINFO = re.compile(r"(?i)^([a-z][a-z0-9+.\-]*://[^:/@]*:)(.*)@")
#: ``password=...``-like pairs of a query string, a DSN or a message.
_SECRET_PAIR = re.compile(
    r"(?i)((?:^|[?&;\s])[^=&;\s'\"]*(?:password|passwd|pwd|secret|token)[^=&;\s'\"]*=)"
    r"([^&;\s'\"]*)"
)
#: Passwords seen in URLs this process masked, raw and %-decoded; hidden in any later text.
_KNOWN_SECRETS: set[str] = set()
#: Shorter remembered passwords are not searched for in free text (they would mask digits).
_MIN_SECRET_CHARS = 4
#: Database URI schemes whose server :func:`check_tracking_uri` connects to.
_DATABASES = ("postgresql", "mysql", "mssql")
#: SQLAlchemy drivers known to accept a ``connect_timeout`` (s) argument.
_TIMEOUT_DRIVERS = ("", "psycopg2", "psycopg", "pymysql", "mysqldb")


def default_uri() -> str:
    """The default tracking URI, without creating its folder."""
    return f"sqlite:///{Path('runs').resolve() / 'mlflow.db'}"


def resolve_tracking_uri(uri: str | None) -> str:
    """``uri``, else ``$MLFLOW_TRACKING_URI``, else the default ``sqlite:///<cwd>/runs/mlflow.db``.

    Nothing is created: the default ``runs/`` folder is made when a client first
    opens the store, so a command that fails on bad input leaves no folder behind.
    """
    return uri or os.environ.get("MLFLOW_TRACKING_URI") or default_uri()


def mask_uri(uri: str) -> str:
    """Hide passwords in a URL (``user:***@host``, ``?password=***``); others unchanged.

    Works on any text, so a whole error message can be passed. Each URL in it is
    parsed with SQLAlchemy's ``make_url``; its password (raw and %-decoded) is
    remembered and hidden wherever it appears in this or a later text (a driver's
    message may quote it decoded). The userinfo is masked up to the URL's last
    ``@``, and every ``password=``/``token=``/``secret=`` pair is masked. The rest of
    the text is kept byte for byte.
    """
    for url in _URL.findall(uri):
        remember_secrets(url)
    text = _URL.sub(lambda match: _mask_one_url(match.group(0)), uri)
    text = _SECRET_PAIR.sub(r"\1***", text)
    for secret in sorted(_KNOWN_SECRETS, key=len, reverse=True):
        text = text.replace(secret, "***")
    return text


def remember_secrets(url: str) -> None:
    """Remember the password and the secret query values of ``url`` (raw and %-decoded).

    :func:`mask_uri` hides them in every text it is given afterwards.
    """
    from sqlalchemy.engine import make_url

    found: list[str] = []
    match = _USERINFO.match(url)
    if match:
        found.append(match.group(2))
    try:
        parsed = make_url(url)
    except Exception:  # noqa: BLE001 - not a SQLAlchemy URL: the patterns above suffice
        parsed = None
    if parsed is not None:
        found.append(parsed.password or "")
        found += [str(v) for k, v in parsed.query.items()
                  if _SECRET_PAIR.match(f"{k}=") or _SECRET_PAIR.match(f"?{k}=")]
    found += [value for _, value in _SECRET_PAIR.findall(url)]
    for secret in found:
        for form in (secret, urllib.parse.unquote(secret), urllib.parse.quote(secret, safe="")):
            if len(form) >= _MIN_SECRET_CHARS and form != "***":
                _KNOWN_SECRETS.add(form)


def _mask_one_url(url: str) -> str:
    match = _USERINFO.match(url)
    if not match:
        return url
    return f"{match.group(1)}***@{url[match.end():]}"


def sqlite_file(url: str) -> Path | None:
    """The database file of a ``sqlite:///PATH`` URL, without its ``?query``.

    None for any other URL, and for an in-memory database (``sqlite://``,
    ``sqlite:///:memory:``). Relative paths stay relative (to the working folder).
    """
    if not url.startswith("sqlite:///"):
        return None
    path = urllib.parse.urlsplit(url).path[1:]
    return None if path in ("", ":memory:") else Path(path)


def sqlite_path(uri: str) -> Path | None:
    """:func:`sqlite_file` of a tracking URI; a ``sqlite:`` URI without ``///`` is an error.

    Raises:
        TrackingError: ``sqlite:`` not followed by ``///``.
    """
    if uri.startswith("sqlite:") and not uri.startswith("sqlite:///"):
        raise TrackingError(
            f"malformed SQLite tracking URI {mask_uri(uri)!r}; "
            "expected sqlite:///<relative path> or sqlite:////<absolute path>"
        )
    return sqlite_file(uri)


def is_server(uri: str) -> bool:
    return uri.startswith(("http://", "https://"))


def check_tracking_uri(uri: str) -> None:
    """Fail fast with one clear line if ``uri`` cannot be used.

    A server is probed with ``GET <uri>/health`` (``HEALTH_TIMEOUT_S``), so an
    unreachable one fails at once instead of after MLflow's long HTTP retries.

    Raises:
        TrackingError: the server does not answer, or the SQLite folder is missing.
    """
    scheme = uri.split(":", 1)[0].split("+", 1)[0].lower() if ":" in uri else ""
    if scheme not in _SCHEMES:
        raise TrackingError(
            f"unsupported tracking URI {mask_uri(uri)!r}; expected one of "
            "http(s)://host:port, sqlite:///path.db, postgresql://, mysql://, mssql://, file:"
        )
    if is_server(uri):
        _probe_health(uri)
        return
    if scheme in _DATABASES:
        _probe_database(uri)
        return
    if scheme == "file":
        folder = Path(urllib.parse.unquote(urllib.parse.urlsplit(uri).path))
        if not folder.resolve().parent.is_dir():
            raise TrackingError(
                f"file tracking URI {mask_uri(uri)!r} points into missing folder "
                f"{str(folder.resolve().parent)!r}; expected an existing folder")
        return
    path = sqlite_path(uri)
    if path is not None and not path.resolve().parent.is_dir() and uri != default_uri():
        raise TrackingError(
            f"SQLite tracking URI {mask_uri(uri)!r} points into missing folder "
            f"{str(path.resolve().parent)!r}; expected an existing folder"
        )


def _probe_health(uri: str) -> None:
    parts = urllib.parse.urlsplit(uri)
    match = _USERINFO.match(uri)
    if match and "@" not in parts.netloc:  # a raw / ? # in the password cut the authority
        raise TrackingError(
            f"tracking URI {mask_uri(uri)!r}: the password holds '/', '?' or '#', which an "
            "HTTP URL cannot carry raw; expected them %-escaped (%2F, %3F, %23) or "
            "MLFLOW_TRACKING_USERNAME / MLFLOW_TRACKING_PASSWORD")
    host = parts.netloc.rsplit("@", 1)[-1]  # urllib cannot send user:password@ itself
    url = urllib.parse.urlunsplit(parts._replace(netloc=host)).rstrip("/") + "/health"
    expected = "expected a running server or a sqlite:/// URI"
    try:
        with urllib.request.urlopen(url, timeout=HEALTH_TIMEOUT_S) as response:
            status = response.status
    except urllib.error.HTTPError as exc:
        status = exc.code
    except (urllib.error.URLError, OSError, ValueError, http.client.HTTPException) as exc:
        reason = getattr(exc, "reason", exc)
        reason = getattr(reason, "strerror", None) or str(reason)
        raise TrackingError(
            f"cannot reach MLflow tracking server at {mask_uri(uri)}: {reason.lower()}; {expected}"
        ) from None
    if status != 200:
        raise TrackingError(
            f"MLflow tracking server at {mask_uri(uri)} answered HTTP {status} on /health; "
            f"{expected}"
        )


def driver_uri(uri: str) -> str:
    """A bare ``postgresql://`` pointed at an installed driver when SQLAlchemy's default is missing.

    SQLAlchemy 2.1 maps a bare ``postgresql://`` to psycopg 3 (``psycopg``; the
    ``tune`` extra installs it, so the same URL works in ``optuna.load_study`` and
    optuna-dashboard), SQLAlchemy 2.0 to psycopg2. When the default driver is not
    installed but the other one is, the URL handed to SQLAlchemy and MLflow
    names the installed one; the URL as given is what is recorded. A URL that
    names its driver (``postgresql+psycopg2://``) is left alone.
    """
    import importlib.util

    if not uri.startswith("postgresql://"):
        return uri
    drivers = {"psycopg": "psycopg", "psycopg2": "psycopg2"}  # SQLAlchemy name -> module
    default = _default_postgresql_driver()
    if default not in drivers or importlib.util.find_spec(drivers[default]):
        return uri
    for name, module in drivers.items():
        if name != default and importlib.util.find_spec(module):
            return f"postgresql+{name}://" + uri[len("postgresql://"):]
    return uri


def _default_postgresql_driver() -> str:
    """The DBAPI SQLAlchemy uses for a bare ``postgresql://`` (``psycopg`` or ``psycopg2``)."""
    import sqlalchemy

    return sqlalchemy.engine.make_url("postgresql://").get_dialect().driver


def _probe_database(uri: str) -> None:
    """Connect once to a database tracking store (``HEALTH_TIMEOUT_S``), or fail in one line.

    MLflow itself retries a refused connection for minutes, printing each attempt.
    """
    import sqlalchemy
    from sqlalchemy.pool import NullPool

    expected = "expected a reachable database server or a sqlite:/// URI"
    try:
        url = sqlalchemy.engine.make_url(driver_uri(uri))
        driver = url.drivername.partition("+")[2]
        connect_args = {"connect_timeout": max(1, int(HEALTH_TIMEOUT_S))} if (
            url.get_backend_name() in ("postgresql", "mysql") and driver in _TIMEOUT_DRIVERS
        ) else {}
        engine = sqlalchemy.create_engine(url, poolclass=NullPool, connect_args=connect_args)
        try:
            with engine.connect():
                pass
        finally:
            engine.dispose()
    except Exception as exc:  # noqa: BLE001 - drivers raise many kinds; one line for the user
        raise TrackingError(
            f"cannot reach MLflow tracking database {mask_uri(uri)}: {first_line(exc)}; {expected}"
        ) from None


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (its type name when empty), masked.

    The one way a library's (often multi-line) error becomes part of an aligntune message.
    """
    text = str(getattr(exc, "message", None) or exc).strip()
    return mask_uri(text.splitlines()[0] if text else type(exc).__name__)
