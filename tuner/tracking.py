"""MLflow logging of studies, trials and benchmarks, and the tuned-vs-default comparison.

Everything goes through :class:`mlflow.MlflowClient` (no global ``mlflow.start_run``
state), because trials are logged from several worker processes at once.

Layout in MLflow:

* one *parent* run per study (tag ``aligntune.kind=study``), carrying provenance tags;
* one *nested* run per trial (``mlflow.parentRunId``, ``aligntune.kind=trial``,
  ``aligntune.state`` = the Optuna state), run name ``trial-<n>``, the aligner's
  params, the metrics (``objective``, ``success_rate``, ``median_time_s``,
  ``mean_steps``, ``heldout_score``...) and ``results.csv`` (one row per scenario);
* the trial with ``aligntune.paper_default=true`` is the paper-default baseline;
* one run per ``aligntune benchmark`` in experiment ``benchmark``.

Tags read by :func:`compare_runs` on a trial (falling back to its parent run):
``aligntune.algorithm``, ``aligntune.regime``, ``aligntune.study`` and
``aligntune.direction`` (``maximize``, the default, or ``minimize``).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import subprocess
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterable, Iterator, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

from algorithms.errors import AligntuneError

if TYPE_CHECKING:
    import pandas as pd
    from mlflow import MlflowClient
    from mlflow.entities import Run

#: Tag keys (stable: other tools filter on them).
KIND_TAG = "aligntune.kind"
STATE_TAG = "aligntune.state"
TRIAL_TAG = "aligntune.trial_number"
ALGORITHM_TAG = "aligntune.algorithm"
REGIME_TAG = "aligntune.regime"
STUDY_TAG = "aligntune.study"
DIRECTION_TAG = "aligntune.direction"
PAPER_DEFAULT_TAG = "aligntune.paper_default"
PARENT_TAG = "mlflow.parentRunId"

BENCHMARK_EXPERIMENT = "benchmark"
RESULTS_ARTIFACT = "results.csv"
HEALTH_TIMEOUT_S = 2.0
_SCHEMES = ("http", "https", "sqlite", "postgresql", "mysql", "mssql", "file", "databricks")

#: Optuna trial state -> MLflow run status.
TRIAL_STATUS = {"COMPLETE": "FINISHED", "PRUNED": "FINISHED", "FAIL": "FAILED"}
RUN_STATUSES = ("FINISHED", "FAILED", "KILLED")

COMPARE_COLUMNS = [
    "algorithm", "regime", "study", "objective", "baseline_objective",
    "success_rate", "baseline_success_rate", "median_time_s", "baseline_median_time_s",
    "mean_steps", "baseline_mean_steps", "heldout_score", "baseline_heldout_score", "run_id",
]  # fmt: skip
_COMPARED_METRICS = ("objective", "success_rate", "median_time_s", "mean_steps", "heldout_score")

_SECRET_QUERY = re.compile(
    r"(?i)((?:^|[?&;])[^=&;]*(?:password|passwd|pwd|secret|token)[^=&;]*=)([^&;#]*)"
)


class TrackingError(AligntuneError):
    """The MLflow store is unreachable or malformed, or a logged value is invalid."""


# ----------------------------------------------------------------------------- URIs


def default_tracking_uri() -> str:
    """``sqlite:///<abs path of ./runs/mlflow.db>``; creates ``runs/``."""
    runs = Path("runs").resolve()
    runs.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{runs / 'mlflow.db'}"


def resolve_tracking_uri(uri: str | None) -> str:
    """``uri``, else ``$MLFLOW_TRACKING_URI``, else :func:`default_tracking_uri`."""
    return uri or os.environ.get("MLFLOW_TRACKING_URI") or default_tracking_uri()


def mask_uri(uri: str) -> str:
    """Hide passwords in a URL (``user:***@host``, ``?password=***``); others unchanged."""
    try:
        parts = urllib.parse.urlsplit(uri)
    except ValueError:
        return uri
    netloc = parts.netloc
    if "@" in netloc:
        userinfo, host = netloc.rsplit("@", 1)
        if ":" in userinfo:
            netloc = f"{userinfo.split(':', 1)[0]}:***@{host}"
    query = _SECRET_QUERY.sub(r"\1***", parts.query)
    if (netloc, query) == (parts.netloc, parts.query):
        return uri
    return urllib.parse.urlunsplit(parts._replace(netloc=netloc, query=query))


def _sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (None for other URIs or ``:memory:``)."""
    if not uri.startswith("sqlite:"):
        return None
    if not uri.startswith("sqlite:///"):
        raise TrackingError(
            f"malformed SQLite tracking URI {mask_uri(uri)!r}; "
            "expected sqlite:///<relative path> or sqlite:////<absolute path>"
        )
    path = urllib.parse.urlsplit(uri).path[1:]
    return None if path in ("", ":memory:") else Path(path)


def _is_server(uri: str) -> bool:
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
    if _is_server(uri):
        _probe_health(uri)
        return
    path = _sqlite_path(uri)
    if path is not None and not path.resolve().parent.is_dir():
        raise TrackingError(
            f"SQLite tracking URI {mask_uri(uri)!r} points into missing folder "
            f"{str(path.resolve().parent)!r}; expected an existing folder"
        )


def _probe_health(uri: str) -> None:
    parts = urllib.parse.urlsplit(uri)
    host = parts.netloc.rsplit("@", 1)[-1]  # urllib cannot send user:password@ itself
    url = urllib.parse.urlunsplit(parts._replace(netloc=host)).rstrip("/") + "/health"
    expected = "expected a running server or a sqlite:/// URI"
    try:
        with urllib.request.urlopen(url, timeout=HEALTH_TIMEOUT_S) as response:
            status = response.status
    except urllib.error.HTTPError as exc:
        status = exc.code
    except (urllib.error.URLError, OSError, ValueError) as exc:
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


def _artifact_location(uri: str, experiment_name: str) -> str | None:
    """Local artifact folder for a database store (None: the server decides)."""
    if _is_server(uri) or uri.startswith("databricks"):
        return None
    path = _sqlite_path(uri)
    root = path.resolve().parent if path is not None else Path("runs").resolve()
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", experiment_name).strip("_") or "experiment"
    return (root / "mlartifacts" / slug).as_uri()


# ----------------------------------------------------------------------------- provenance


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
        "aligntune.version": version,
        "aligntune.git_commit": commit or "unknown",
        "aligntune.git_dirty": "unknown" if dirty is None else str(bool(dirty)).lower(),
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


# ----------------------------------------------------------------------------- entities


def _now_ms() -> int:
    return int(time.time() * 1000)


def _metrics(values: Mapping[str, Any]) -> list[Any]:
    """MLflow metrics from a mapping, skipping None and NaN."""
    from mlflow.entities import Metric

    out, now = [], _now_ms()
    for key, value in values.items():
        if value is None:
            continue
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise TrackingError(f"metric {key!r} = {value!r}; expected a number") from None
        if not math.isnan(number):
            out.append(Metric(str(key), number, now, 0))
    return out


def _params(values: Mapping[str, Any]) -> list[Any]:
    from mlflow.entities import Param
    from mlflow.utils.validation import MAX_PARAM_VAL_LENGTH

    return [Param(str(k), str(v)[:MAX_PARAM_VAL_LENGTH]) for k, v in values.items()]


def _tags(values: Mapping[str, Any]) -> list[Any]:
    from mlflow.entities import RunTag

    return [RunTag(str(k), str(v)) for k, v in values.items()]


def _chunks(items: list[Any], size: int) -> Iterable[list[Any]]:
    for start in range(0, len(items), size):
        yield items[start : start + size]


def _check_status(status: str) -> str:
    if status not in RUN_STATUSES:
        raise TrackingError(f"run status {status!r}; expected one of {', '.join(RUN_STATUSES)}")
    return status


# ----------------------------------------------------------------------------- tracker


class Tracker:
    """Logs studies and trials to one MLflow experiment.

    Picklable: holds only the tracking URI and experiment name; the
    :class:`~mlflow.MlflowClient` is created lazily, once per process.

    Args:
        tracking_uri: MLflow tracking URI; None resolves with :func:`resolve_tracking_uri`.
        experiment_name: experiment the runs go to (created if missing).
    """

    def __init__(self, tracking_uri: str | None, experiment_name: str) -> None:
        if not experiment_name or not experiment_name.strip():
            raise TrackingError(f"experiment name {experiment_name!r}; expected a non-empty name")
        self.tracking_uri = resolve_tracking_uri(tracking_uri)
        self.experiment_name = experiment_name
        self._client_obj: MlflowClient | None = None
        self._client_pid: int | None = None
        self._experiment_id: str | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"tracking_uri": self.tracking_uri, "experiment_name": self.experiment_name}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["tracking_uri"], state["experiment_name"])  # type: ignore[misc]

    def __repr__(self) -> str:
        return f"Tracker({mask_uri(self.tracking_uri)!r}, {self.experiment_name!r})"

    @property
    def client(self) -> MlflowClient:
        """This process's client (checks the URI on first use)."""
        if self._client_obj is None or self._client_pid != os.getpid():
            self._client_obj = _make_client(self.tracking_uri)
            self._client_pid = os.getpid()
            self._experiment_id = None
        return self._client_obj

    @property
    def experiment_id(self) -> str:
        """The experiment's id; created if missing, race-safe across processes."""
        if self._experiment_id is None or self._client_pid != os.getpid():
            client = self.client
            with _wrapped(self.tracking_uri):
                self._experiment_id = _get_or_create_experiment(
                    client, self.experiment_name, self.tracking_uri
                )
        return self._experiment_id

    def start_parent_run(self, run_name: str, tags: dict, params: dict) -> str:
        """Create the study's parent run (provenance tags added); return its id."""
        all_tags = {KIND_TAG: "study", **provenance(), **tags}
        return self._create_run(run_name, all_tags, params, {})

    def log_trial_run(
        self,
        parent_run_id: str,
        trial_number: int,
        params: dict,
        metrics: dict,
        tags: dict,
        state: str,
        results: pd.DataFrame | None = None,
    ) -> str:
        """Log one finished trial as a nested run; return its id.

        Args:
            parent_run_id: the study's run (:meth:`start_parent_run`).
            trial_number: Optuna trial number (run name ``trial-<n>``).
            params: aligner parameters (stringified).
            metrics: numbers; None and NaN values are skipped.
            tags: extra tags (e.g. ``aligntune.algorithm``, ``aligntune.paper_default``).
            state: Optuna state name ``COMPLETE``, ``PRUNED`` or ``FAIL`` (or a ``TrialState``).
            results: per-scenario frame, stored as ``results.csv``.
        """
        state = str(getattr(state, "name", state))
        if state not in TRIAL_STATUS:
            raise TrackingError(
                f"trial state {state!r}; expected one of {', '.join(TRIAL_STATUS)}"
            )
        all_tags = {
            **tags,
            PARENT_TAG: parent_run_id,
            KIND_TAG: "trial",
            STATE_TAG: state,
            TRIAL_TAG: trial_number,
        }
        run_id = self._create_run(f"trial-{trial_number}", all_tags, params, metrics)
        with _wrapped(self.tracking_uri):
            if results is not None:
                self._log_frame(run_id, results, RESULTS_ARTIFACT)
            self.client.set_terminated(run_id, TRIAL_STATUS[state])
        return run_id

    def finish_parent_run(
        self,
        run_id: str,
        metrics: dict,
        tags: dict,
        artifacts: Mapping[str, Path] | Sequence[Path] = (),
        status: str = "FINISHED",
    ) -> None:
        """Log final metrics, tags and artifacts, then end the run.

        Args:
            artifacts: files or folders; a mapping's key is the artifact folder in the
                run (``""`` for the root), a sequence puts everything at the root.
        """
        _check_status(status)
        if isinstance(artifacts, Mapping):
            pairs = list(artifacts.items())
        else:
            pairs = [("", path) for path in artifacts]
        self._log_batch(run_id, {}, metrics, tags)
        for folder, path in pairs:
            self.log_artifact(run_id, Path(path), folder or None)
        with _wrapped(self.tracking_uri):
            self.client.set_terminated(run_id, status)

    def log_artifact(self, run_id: str, path: Path, artifact_path: str | None = None) -> None:
        """Upload a file (or a folder's contents) to a run."""
        path = Path(path)
        if not path.exists():
            raise TrackingError(f"artifact {str(path)!r} does not exist; expected a file or folder")
        with _wrapped(self.tracking_uri):
            if path.is_dir():
                self.client.log_artifacts(run_id, str(path), artifact_path)
            else:
                self.client.log_artifact(run_id, str(path), artifact_path)

    def set_tags(self, run_id: str, tags: dict) -> None:
        """Set (overwrite) tags on a run."""
        self._log_batch(run_id, {}, {}, tags)

    def trial_results(self, run_id: str) -> pd.DataFrame:
        """The per-scenario ``results.csv`` of a trial run."""
        import pandas as pd
        from mlflow.exceptions import MlflowException

        client = self.client
        with tempfile.TemporaryDirectory() as tmp, _no_progress_bar():
            try:
                local = client.download_artifacts(run_id, RESULTS_ARTIFACT, tmp)
            except (MlflowException, OSError) as exc:
                raise TrackingError(
                    f"run {run_id!r} in {mask_uri(self.tracking_uri)} has no readable "
                    f"{RESULTS_ARTIFACT} ({_first_line(exc)}); expected a trial run"
                ) from None
            return pd.read_csv(local)

    # -- helpers ---------------------------------------------------------------

    def _create_run(self, name: str, tags: dict, params: dict, metrics: dict) -> str:
        experiment_id = self.experiment_id
        with _wrapped(self.tracking_uri):
            run = self.client.create_run(experiment_id, run_name=name)
        self._log_batch(run.info.run_id, params, metrics, tags)
        return run.info.run_id

    def _log_batch(self, run_id: str, params: dict, metrics: dict, tags: dict) -> None:
        from mlflow.utils.validation import MAX_METRICS_PER_BATCH, MAX_PARAMS_TAGS_PER_BATCH

        client = self.client
        with _wrapped(self.tracking_uri):
            for chunk in _chunks(_params(params), MAX_PARAMS_TAGS_PER_BATCH):
                client.log_batch(run_id, params=chunk)
            for chunk in _chunks(_tags(tags), MAX_PARAMS_TAGS_PER_BATCH):
                client.log_batch(run_id, tags=chunk)
            for chunk in _chunks(_metrics(metrics), MAX_METRICS_PER_BATCH):
                client.log_batch(run_id, metrics=chunk)

    def _log_frame(self, run_id: str, frame: pd.DataFrame, name: str) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / name
            frame.to_csv(path, index=False)
            self.client.log_artifact(run_id, str(path))


@contextlib.contextmanager
def _no_progress_bar() -> Iterator[None]:
    """Silence MLflow's artifact download progress bar for the block."""
    key = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"
    old = os.environ.get(key)
    os.environ[key] = "false"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = old


def _make_client(uri: str) -> MlflowClient:
    """A checked client; a SQLite store is opened (and migrated) under a file lock."""
    from mlflow import MlflowClient

    check_tracking_uri(uri)
    path = _sqlite_path(uri)
    with _wrapped(uri), _file_lock(path.with_name(path.name + ".lock") if path else None):
        client = MlflowClient(tracking_uri=uri)
        if path is not None:  # first use creates the tables: two processes must not race
            client.search_experiments(max_results=1)
        return client


@contextlib.contextmanager
def _file_lock(path: Path | None) -> Iterator[None]:
    """Exclusive inter-process lock on ``path`` (no-op for None or without fcntl)."""
    try:
        import fcntl
    except ImportError:  # Windows: MLflow's own retries are all we have
        fcntl = None  # type: ignore[assignment]
    if path is None or fcntl is None:
        yield
        return
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _get_or_create_experiment(client: MlflowClient, name: str, uri: str) -> str:
    from mlflow.exceptions import MlflowException

    experiment = client.get_experiment_by_name(name)
    if experiment is not None:
        return experiment.experiment_id
    try:
        return client.create_experiment(name, artifact_location=_artifact_location(uri, name))
    except MlflowException as exc:
        if exc.error_code != "RESOURCE_ALREADY_EXISTS":
            raise
    experiment = client.get_experiment_by_name(name)  # another process won the race
    if experiment is None:
        raise TrackingError(f"experiment {name!r} vanished from {mask_uri(uri)} while creating it")
    return experiment.experiment_id


class _wrapped:
    """Context manager turning MLflow / database failures into one-line TrackingErrors."""

    def __init__(self, uri: str) -> None:
        self.uri = uri

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind: type | None, exc: BaseException | None, tb: Any) -> bool:
        if exc is None or isinstance(exc, AligntuneError) or not isinstance(exc, Exception):
            return False
        from mlflow.exceptions import MlflowException

        if isinstance(exc, (MlflowException, OSError)) or type(exc).__module__.startswith(
            ("sqlalchemy", "alembic", "requests", "urllib3")
        ):
            raise TrackingError(
                f"MLflow tracking store {mask_uri(self.uri)} failed: {_first_line(exc)}; "
                "expected a reachable server or a writable sqlite:/// database"
            ) from None
        return False


def _first_line(exc: BaseException) -> str:
    text = str(getattr(exc, "message", None) or exc).strip()
    return mask_uri(text.splitlines()[0] if text else type(exc).__name__)


# ----------------------------------------------------------------------------- benchmark


def log_benchmark_run(
    tracking_uri: str | None,
    out_dir: Path,
    summary: pd.DataFrame,
    tags: dict,
    params: dict,
) -> str:
    """Log one benchmark as a run of experiment ``benchmark``; return its id.

    Every numeric summary column becomes a metric ``<column>.<algorithm>.<regime>``
    (e.g. ``success_pct.fix_grad.HS-H``); every file of ``out_dir`` an artifact.
    """
    tracker = Tracker(tracking_uri, BENCHMARK_EXPERIMENT)
    metrics = _summary_metrics(summary)
    all_tags = {KIND_TAG: "benchmark", **provenance(), **tags}
    run_id = tracker._create_run(Path(out_dir).name, all_tags, params, metrics)
    tracker.finish_parent_run(run_id, {}, {}, [Path(out_dir)])
    return run_id


def _summary_metrics(summary: pd.DataFrame) -> dict[str, float]:
    import pandas as pd

    columns = [
        c for c in summary.columns
        if c not in ("algorithm", "regime") and pd.api.types.is_numeric_dtype(summary[c])
    ]  # fmt: skip
    return {
        f"{column}.{row['algorithm']}.{row['regime']}": float(row[column])
        for row in summary.to_dict("records")
        for column in columns
    }


# ----------------------------------------------------------------------------- compare


def compare_runs(tracking_uri: str | None) -> pd.DataFrame:
    """Best tuned trial beside the paper-default trial, per algorithm x regime x study.

    Reads every trial run (``aligntune.kind=trial``, ``aligntune.state=COMPLETE``)
    of every experiment; the best is chosen by ``objective`` (``aligntune.direction``
    ``maximize`` unless tagged ``minimize``); the baseline is the study's trial tagged
    ``aligntune.paper_default=true`` (NaN columns when there is none).

    Returns:
        Frame with :data:`COMPARE_COLUMNS`; empty when the store holds no trials.
    """
    import pandas as pd

    uri = resolve_tracking_uri(tracking_uri)
    path = _sqlite_path(uri)
    if path is not None and not path.exists():
        return pd.DataFrame(columns=COMPARE_COLUMNS)
    client = _make_client(uri)
    with _wrapped(uri):
        trials = _search_all(
            client, f"tags.`{KIND_TAG}` = 'trial' and tags.`{STATE_TAG}` = 'COMPLETE'"
        )
        parents = {r.info.run_id: r for r in _search_all(client, f"tags.`{KIND_TAG}` = 'study'")}
    rows = [_trial_row(run, parents.get(run.data.tags.get(PARENT_TAG, ""))) for run in trials]
    frame = pd.DataFrame(rows)
    if frame.empty:
        return pd.DataFrame(columns=COMPARE_COLUMNS)
    best = [_compare_group(group) for _, group in frame.groupby(["algorithm", "regime", "study"])]
    return _ordered(pd.DataFrame(best, columns=COMPARE_COLUMNS))


def _search_all(client: MlflowClient, filter_string: str) -> list[Run]:
    experiment_ids = [e.experiment_id for e in _paged(client.search_experiments)]
    if not experiment_ids:
        return []
    return _paged(client.search_runs, experiment_ids=experiment_ids, filter_string=filter_string)


def _paged(method: Any, **kwargs: Any) -> list[Any]:
    items, token = [], None
    while True:
        page = method(page_token=token, **kwargs)
        items.extend(page)
        token = page.token
        if not token:
            return items


def _trial_row(run: Run, parent: Run | None) -> dict[str, Any]:
    tags, parent_tags = run.data.tags, parent.data.tags if parent else {}

    def tag(key: str, default: str) -> str:
        return tags.get(key) or parent_tags.get(key) or default

    parent_id = tags.get(PARENT_TAG, "")
    study = tag(STUDY_TAG, parent.info.run_name if parent and parent.info.run_name else parent_id)
    return {
        "algorithm": tag(ALGORITHM_TAG, "unknown"),
        "regime": tag(REGIME_TAG, "unknown"),
        "study": study,
        "minimize": tag(DIRECTION_TAG, "maximize").lower() == "minimize",
        "paper_default": tags.get(PAPER_DEFAULT_TAG, "").lower() == "true",
        "run_id": run.info.run_id,
        **{m: run.data.metrics.get(m, math.nan) for m in _COMPARED_METRICS},
    }


def _compare_group(group: pd.DataFrame) -> dict[str, Any]:
    scored = group.dropna(subset=["objective"])
    scored = scored if not scored.empty else group
    minimize = bool(group["minimize"].iloc[0])
    best = scored.sort_values("objective", ascending=minimize, kind="stable").iloc[0]
    baselines = group[group["paper_default"]]
    base = baselines.iloc[0] if not baselines.empty else None
    row = {key: best[key] for key in ("algorithm", "regime", "study", "run_id")}
    for metric in _COMPARED_METRICS:
        row[metric] = best[metric]
        row[f"baseline_{metric}"] = base[metric] if base is not None else math.nan
    return row


def _ordered(frame: pd.DataFrame) -> pd.DataFrame:
    from tuner.profiles import order_algorithms, order_regimes

    rank_a = {n: i for i, n in enumerate(order_algorithms(frame["algorithm"]))}
    rank_r = {n: i for i, n in enumerate(order_regimes(frame["regime"]))}
    ranks = {"algorithm": rank_a, "regime": rank_r}
    frame = frame.sort_values(
        ["algorithm", "regime", "study"],
        key=lambda col: col.map(ranks[col.name]) if col.name in ranks else col,
    )
    return frame.reset_index(drop=True)
