"""Passwords in storage and tracking URIs never leave the process unmasked.

Places a URI is recorded: the parent run's ``aligntune.storage`` tag, the study's
``tracking_uri`` user attr, the exported config's provenance (``storage``,
``tracking_uri``) and ``index.yaml``, error messages and the terminal. Each must
hold :func:`tuner.tracking.uris.mask_uri` of the URI.

SQLite has no password, but SQLAlchemy, Optuna and MLflow all accept a query
string on a SQLite URL (``sqlite:////tmp/x.db?password=hunter2``), so a real study
on local files carries a secret through every one of those places. The end-to-end
test does the same on the PostgreSQL server of the machine (trust auth ignores the
password); it is skipped when the server is down, unless ``$CI`` is set.
"""

from __future__ import annotations

import json
import logging
import os
import re
import uuid
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import optuna
import pytest
import yaml
from mlflow import MlflowClient

from algorithms.errors import AligntuneError
from tuner.cli.args import one_line
from tuner.cli.main import main
from tuner.export import export_all, export_trial
from tuner.optimize.config import StudyConfig
from tuner.optimize.run import run_study
from tuner.optimize.storage import open_storage
from tuner.sim.scans import bundled_scans_dir
from tuner.tracking.tracker import Tracker
from tuner.tracking.uris import check_tracking_uri, mask_uri

SECRET = "hunter2"
PG_HOST, PG_PORT = "127.0.0.1", 5432
#: Passwords SQLAlchemy accepts in a URL that a pattern on ``user:password@`` misses:
#: raw ``/``, ``?``, ``#``, a stray ``@``, and %-escapes (the driver sees them decoded).
NASTY = ("s3cr/etpw", "s3cr?etpw", "s3cr#etpw", "s3cr%40etpw", "s3cr%2Fet%3Fpw", "s3/cr@et")
#: One password holding all of them, for the end-to-end study (decoded: s3cr/et?pw#x@y/z).
NASTY_ALL = "s3cr/et?pw#x%40y%2Fz"

optuna.logging.set_verbosity(optuna.logging.WARNING)


@pytest.fixture(scope="module")
def scans(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two bundled scans: one to train on, one held out."""
    folder = tmp_path_factory.mktemp("scans")
    for name in ("scan_01", "scan_04"):
        (folder / f"{name}.csv").write_bytes((bundled_scans_dir() / f"{name}.csv").read_bytes())
    return folder


@pytest.fixture(autouse=True)
def _no_env_tracking(monkeypatch: pytest.MonkeyPatch,
                     tmp_path_factory: pytest.TempPathFactory) -> None:
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("ALIGNTUNE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "surfaces"))


def _config(storage: str, scans: Path, name: str = "fix_grad-HS-H") -> StudyConfig:
    return StudyConfig(algorithm="fix_grad", regime="HS-H", storage=storage, study_name=name,
                       scans_dir=scans, holdout=1, sampler="random", compute="fixed", seed=1)


def _mlflow_records(uri: str) -> list[str]:
    """Every run's params, tags and metrics (keys and values) and every experiment."""
    client = MlflowClient(uri)
    experiments = client.search_experiments()
    runs = client.search_runs([e.experiment_id for e in experiments])
    records = [json.dumps(e.to_proto().__str__()) for e in experiments]
    for run in runs:
        data = run.data
        records += [f"{k}={v}" for k, v in {**data.params, **data.tags}.items()]
        records += [f"{k}={v}" for k, v in data.metrics.items()]
        records.append(run.info.artifact_uri or "")
    return records


def _files_holding(root: Path, needle: str) -> list[str]:
    return [str(p) for p in root.rglob("*") if p.is_file() and needle.encode() in p.read_bytes()]


def _study_records(study: optuna.Study) -> str:
    trials = [{"user_attrs": t.user_attrs, "system_attrs": t.system_attrs, "params": t.params}
              for t in study.get_trials(deepcopy=False)]
    system = study._storage.get_study_system_attrs(study._study_id)
    return json.dumps({"user_attrs": study.user_attrs, "system_attrs": system,
                       "trials": trials}, default=str)


# --- mask_uri ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "masked"),
    [
        (f"sqlite:////tmp/o.db?password={SECRET}", "sqlite:////tmp/o.db?password=***"),
        (f"sqlite:///runs/o.db?x=1&pwd={SECRET}", "sqlite:///runs/o.db?x=1&pwd=***"),
        (f"postgresql+psycopg2://postgres:{SECRET}@127.0.0.1:5432/test",
         "postgresql+psycopg2://postgres:***@127.0.0.1:5432/test"),
        (f"study 'x' in 'mysql://u:{SECRET}@db/optuna' was made for algorithm='cross'",
         "study 'x' in 'mysql://u:***@db/optuna' was made for algorithm='cross'"),
        (f"invalid dsn: host=db password={SECRET} user=u",
         "invalid dsn: host=db password=*** user=u"),
        ("journal:runs/journal.log", "journal:runs/journal.log"),
        ("see https://sqlalche.me/e/21/e3q8", "see https://sqlalche.me/e/21/e3q8"),
    ],
)
def test_mask_uri_keeps_the_url_and_hides_the_secret(text: str, masked: str) -> None:
    assert mask_uri(text) == masked


def _forms(password: str) -> list[str]:
    """The password as typed, %-decoded, and its pieces longer than 3 characters."""
    from urllib.parse import unquote

    pieces = [p for p in re.split(r"[/?#@%]", unquote(password)) if len(p) > 3]
    return [password, unquote(password), *pieces]


@pytest.mark.parametrize("password", NASTY)
def test_mask_uri_hides_passwords_with_url_special_characters(password: str) -> None:
    for scheme in ("postgresql", "postgresql+psycopg2", "mysql", "http"):
        url = f"{scheme}://u:{password}@127.0.0.1:5432/db"
        assert mask_uri(url) == f"{scheme}://u:***@127.0.0.1:5432/db"
        message = mask_uri(f"cannot open storage '{url}': auth failed for {unquote(password)}")
        assert not [f for f in _forms(password) if f in message], message
    query = f"sqlite:////tmp/o.db?password={password}&x=1"
    assert mask_uri(query) == "sqlite:////tmp/o.db?password=***&x=1"


@pytest.mark.parametrize("password", NASTY)
def test_storage_errors_and_the_cli_hide_passwords_with_special_characters(
        password: str, capsys: pytest.CaptureFixture[str]) -> None:
    url = f"postgresql+psycopg2://u:{password}@127.0.0.1:1/x"
    with pytest.raises(AligntuneError) as info:
        open_storage(url)
    assert "u:***@127.0.0.1:1/x" in str(info.value)
    code = main(["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "1",
                 "--storage", url, "--no-tracking", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1, err
    assert not [f for f in _forms(password) if f in err + str(info.value)], err


def test_one_line_joins_lines_and_masks() -> None:
    text = f"cannot open\n  postgresql://u:{SECRET}@h/db\n\n(background)"
    assert one_line(text) == "cannot open; postgresql://u:***@h/db; (background)"


# --- every record of a real study on SQLite URLs that carry a secret ------------------------


def test_study_run_and_export_record_masked_uris(tmp_path: Path, scans: Path) -> None:
    storage = f"sqlite:///{tmp_path}/optuna.db?password={SECRET}"
    tracking = f"sqlite:///{tmp_path}/mlflow.db?password={SECRET}"
    outcome = run_study(_config(storage, scans), 2, tracking_uri=tracking)

    parent = MlflowClient(tracking).get_run(outcome.parent_run_id)
    assert parent.data.tags["aligntune.storage"] == mask_uri(storage)
    assert parent.data.tags["aligntune.storage"].endswith("optuna.db?password=***")
    assert outcome.study.user_attrs["tracking_uri"] == mask_uri(tracking)

    result = export_trial(storage, "fix_grad-HS-H", out=tmp_path / "out" / "best.yaml",
                          tracking_uri=tracking)
    assert result.artifact_logged, result.notes
    provenance = yaml.safe_load(result.path.read_text())["provenance"]
    assert provenance["storage"] == mask_uri(storage)
    assert provenance["tracking_uri"] == mask_uri(tracking)
    index = export_all(storage, tmp_path / "all", tracking_uri=tracking)
    assert yaml.safe_load(index.index_path.read_text())["storage"] == mask_uri(storage)

    assert not [r for r in _mlflow_records(tracking) if SECRET in r]
    assert SECRET not in _study_records(optuna.load_study(study_name="fix_grad-HS-H",
                                                          storage=storage))
    assert _files_holding(tmp_path, SECRET) == []


def test_error_messages_mask_the_storage_and_tracking_uris(
    tmp_path: Path, scans: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    missing = f"sqlite:///{tmp_path}/none.db?password={SECRET}"
    messages = []
    for call in (
        lambda: export_trial(missing, "x"),
        lambda: open_storage(f"redis://u:{SECRET}@127.0.0.1/0"),
        lambda: open_storage(f"postgresql+psycopg2://u:{SECRET}@127.0.0.1:1/x"),
        lambda: check_tracking_uri(f"http://u:{SECRET}@127.0.0.1:9"),
        lambda: check_tracking_uri(f"postgresql+psycopg2://u:{SECRET}@127.0.0.1:1/x"),
        lambda: Tracker(f"sqlite:///{tmp_path}/no/m.db?token={SECRET}", "x").experiment_id,
    ):
        with pytest.raises(AligntuneError) as info:
            call()
        messages.append(str(info.value))
    assert all("***" in m and SECRET not in m for m in messages), messages
    # A study made for another aligner: study.py names the raw storage; the CLI masks it.
    storage = f"sqlite:///{tmp_path}/optuna.db?password={SECRET}"
    run_study(_config(storage, scans, name="taken"), 1, tracking=False)
    code = main(["tune", "--algorithm", "cross", "--regime", "HS-H", "--trials", "1",
                 "--storage", storage, "--study-name", "taken", "--scans", str(scans),
                 "--holdout", "1", "--no-tracking", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "was made for algorithm='fix_grad'" in err
    assert SECRET not in err and "optuna.db?password=***" in err


# --- end to end on PostgreSQL ------------------------------------------------------------


def _postgres_urls() -> tuple[str, str]:
    """``(url, driver_url)`` with a password, or skip (fail on CI) when there is no server.

    ``url`` is the bare ``postgresql://`` a user types (the CLI picks the driver);
    ``driver_url`` names the installed driver, for Optuna calls made directly.
    """
    url = f"postgresql://postgres:{NASTY_ALL}@{PG_HOST}:{PG_PORT}/test"
    driver_url = url
    try:
        import psycopg  # noqa: F401  (SQLAlchemy 2.1's default PostgreSQL driver)
    except ImportError:
        driver_url = url.replace("postgresql://", "postgresql+psycopg2://", 1)
    try:
        import sqlalchemy

        engine = sqlalchemy.create_engine(driver_url, connect_args={"connect_timeout": 2})
        with engine.connect():
            pass
        engine.dispose()
    except Exception as exc:  # noqa: BLE001 - any failure means: no usable server
        reason = f"PostgreSQL at {PG_HOST}:{PG_PORT} unusable: {type(exc).__name__}"
        if os.environ.get("CI"):
            pytest.fail(reason)
        pytest.skip(reason)
    return url, driver_url


def test_postgres_study_leaks_the_password_nowhere(
    tmp_path: Path, scans: Path, capfd: pytest.CaptureFixture[str],
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch,
) -> None:
    storage, driver_storage = _postgres_urls()
    name = f"aligntune-secrets-{uuid.uuid4().hex[:12]}"
    tracking = f"sqlite:///{tmp_path}/mlflow.db?password={SECRET}"
    out = tmp_path / "exports" / "best.yaml"
    monkeypatch.chdir(tmp_path)
    caplog.set_level(logging.INFO)
    try:
        tune = main(["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "2",
                     "--storage", storage, "--study-name", name, "--tracking-uri", tracking,
                     "--scans", str(scans), "--holdout", "1", "--sampler", "random",
                     "--compute", "fixed"])
        export = main(["export", "--study-name", name, "--storage", storage, "--out", str(out),
                       "--tracking-uri", tracking])
        study = optuna.load_study(study_name=name, storage=driver_storage)
        records: dict[str, Any] = {
            "n_trials": len(study.trials),
            "attrs": dict(study.user_attrs),
            "study": _study_records(study),
            "mlflow": _mlflow_records(tracking),
            "yaml": out.read_text(),
        }
    finally:
        if name in optuna.get_all_study_names(driver_storage):
            optuna.delete_study(study_name=name, storage=driver_storage)
    captured = capfd.readouterr()
    assert (tune, export) == (0, 0), captured.err
    assert records["n_trials"] == 2
    assert yaml.safe_load(records["yaml"])["provenance"]["storage"] == mask_uri(storage)
    assert records["attrs"]["tracking_uri"] == mask_uri(tracking)
    parent = [r for r in records["mlflow"] if r.startswith("aligntune.storage=")]
    assert parent == [f"aligntune.storage={mask_uri(storage)}"]
    assert yaml.safe_load(records["yaml"])["provenance"]["storage"].startswith(
        "postgresql://postgres:***@")
    for secret in (SECRET, *_forms(NASTY_ALL)):
        assert secret not in records["study"]
        assert not [r for r in records["mlflow"] if secret in r]
        assert secret not in records["yaml"]
        assert secret not in captured.out and secret not in captured.err
        assert not [r.getMessage() for r in caplog.records if secret in r.getMessage()]
        assert _files_holding(tmp_path, secret) == []
