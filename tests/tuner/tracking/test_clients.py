"""One bare ``postgresql://`` URL opens the study ``aligntune tune`` wrote in every client.

Needs the machine's PostgreSQL (``127.0.0.1:5432``, database ``test``; override with
``$ALIGNTUNE_TEST_POSTGRES``, a bare ``postgresql://`` URL). Without it the test
skips, except under CI (``$CI`` set), where it fails, as in ``test_workers.py``.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest
import sqlalchemy

from tuner.optimize.storage import open_storage


@pytest.fixture(scope="module")
def tuned(postgres: str, scans: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A study written by ``aligntune tune`` (one trial: the paper default); deleted after."""
    name = f"test-clients-{uuid.uuid4().hex[:12]}"
    folder = tmp_path_factory.mktemp("clients")
    command = [sys.executable, "-m", "tuner.cli", "tune", "--algorithm", "fix_grad",
               "--regime", "HS-H", "--study-name", name, "--storage", postgres,
               "--scans", str(scans), "--holdout", "1", "--compute", "fixed", "--trials", "1",
               "--tracking-uri", f"sqlite:///{folder}/mlflow.db", "--quiet"]
    done = subprocess.run(command, cwd=folder, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    yield name
    optuna.delete_study(study_name=name, storage=postgres)


@pytest.mark.slow
def test_plain_optuna_and_sqlalchemy_open_the_study(postgres: str, tuned: str) -> None:
    # Optuna itself, with the URL as a string: no aligntune code between them.
    study = optuna.load_study(study_name=tuned, storage=postgres)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE]
    assert study.metric_names == ["expected_s_per_die"]  # tune's default objective
    assert study.trials[0].user_attrs["expected_s_per_die"] == study.trials[0].value

    # SQLAlchemy picks the installed driver for the bare URL (psycopg 3 under SQLAlchemy 2.1).
    engine = sqlalchemy.create_engine(postgres)
    try:
        with engine.connect() as connection:
            names = connection.execute(sqlalchemy.text(
                "select study_name from studies where study_name = :n"), {"n": tuned}).scalars()
            assert list(names) == [tuned]
        assert engine.dialect.driver in ("psycopg", "psycopg2")
    finally:
        engine.dispose()


@pytest.mark.slow
def test_optuna_dashboard_opens_the_study_and_names_its_objective(postgres: str,
                                                                  tuned: str) -> None:
    # optuna-dashboard's own app on the same URL (the dashboard extra).
    dashboard = pytest.importorskip("optuna_dashboard")
    body = _get(dashboard.wsgi(postgres), "/api/studies")
    listed = {s["study_name"]: s for s in body["study_summaries"]}
    assert tuned in listed
    detail = _get(dashboard.wsgi(postgres), f"/api/studies/{listed[tuned]['study_id']}")
    assert detail["objective_names"] == ["expected_s_per_die"]  # not "Objective 0"


def _get(app: object, path: str) -> dict:
    """GET ``path`` from a WSGI app; the decoded JSON body."""
    from wsgiref.util import setup_testing_defaults

    environ: dict = {"PATH_INFO": path, "REQUEST_METHOD": "GET", "wsgi.input": io.BytesIO()}
    setup_testing_defaults(environ)
    status: list[str] = []

    def start_response(code: str, headers: list, exc_info: object = None) -> None:
        status.append(code)

    chunks = app(environ, start_response)  # type: ignore[operator]
    body = b"".join(chunks)
    assert status and status[0].startswith("200"), (status, body[:300])
    return json.loads(body)


def test_a_url_naming_psycopg2_still_works(postgres: str) -> None:
    named = postgres.replace("postgresql://", "postgresql+psycopg2://", 1)
    storage = open_storage(named, 5)
    assert storage.engine.dialect.driver == "psycopg2"
    storage.engine.dispose()


def test_driver_uri_falls_back_only_when_the_default_driver_is_missing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import importlib.util

    from tuner.tracking import uris

    bare = "postgresql://u@h/db"
    default = uris._default_postgresql_driver()
    assert default == sqlalchemy.engine.make_url(bare).get_dialect().driver
    assert uris.driver_uri(bare) == bare  # the default driver is installed: left alone
    assert uris.driver_uri("postgresql+psycopg2://u@h/db") == "postgresql+psycopg2://u@h/db"
    other = {"psycopg": "psycopg2", "psycopg2": "psycopg"}[default]
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == default else real(name, *a))
    assert uris.driver_uri(bare) == f"postgresql+{other}://u@h/db"
