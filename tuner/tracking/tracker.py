"""MLflow logging of studies, trials and benchmarks through one :class:`Tracker`.

Everything goes through :class:`mlflow.MlflowClient` (no global ``mlflow.start_run``
state), because trials are logged from several worker processes at once.

Layout in MLflow:

* one *parent* run per study (tag ``aligntune.kind=study``), carrying provenance tags;
* one *nested* run per trial (``mlflow.parentRunId``, ``aligntune.kind=trial``,
  ``aligntune.state`` = the Optuna state), run name ``trial-<n>``, spanning the
  Optuna trial (created with its start time, ended when its work ended), the
  aligner's params (volts rounded to the stage resolution) beside the names the
  sampler suggested, the metrics (``train_score``, ``success_rate``,
  ``success_ci95_low``, ``median_time_s``, ``mean_steps``, ``heldout_score``...),
  the pruner's reports as a step metric and ``results.csv`` (one row per scenario);
  status FINISHED (COMPLETE), KILLED (PRUNED: stopped early on purpose, see
  :data:`TRIAL_STATUS`) or FAILED (FAIL);
* the trial with ``aligntune.paper_default=true`` is the paper-default baseline;
* one run per ``aligntune benchmark`` in experiment ``benchmark``
  (:mod:`tuner.tracking.benchmark_run`).

Tags read by :func:`tuner.tracking.compare.compare_runs` on a trial (falling back to its
parent run):
``aligntune.algorithm``, ``aligntune.regime``, ``aligntune.study`` and
``aligntune.direction`` (``maximize``, the default, or ``minimize``).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from algorithms.errors import AligntuneError
from tuner.errors import TrackingError
from tuner.tracking import tags as T
from tuner.tracking.provenance import process_identity, process_tags, provenance
from tuner.tracking.schema_lock import is_postgresql, schema_lock
from tuner.tracking.uris import (
    check_tracking_uri,
    default_uri,
    driver_uri,
    first_line,
    is_server,
    mask_uri,
    resolve_tracking_uri,
    sqlite_path,
)
from tuner.tracking.values import chunks as _chunks
from tuner.tracking.values import metrics as _metrics
from tuner.tracking.values import params as _params
from tuner.tracking.values import tags as _tags

if TYPE_CHECKING:
    import pandas as pd
    from mlflow import MlflowClient

BENCHMARK_EXPERIMENT = "benchmark"
RESULTS_ARTIFACT = "results.csv"

#: Optuna trial state -> MLflow run status. A pruned trial is KILLED: the pruner
#: stopped it early on purpose. FINISHED would show it with the same green check as
#: a complete trial, and FAILED would mix it up with trials that raised.
TRIAL_STATUS = {"COMPLETE": "FINISHED", "PRUNED": "KILLED", "FAIL": "FAILED"}
RUN_STATUSES = ("FINISHED", "FAILED", "KILLED")


def _artifact_location(uri: str, experiment_name: str) -> str | None:
    """Local artifact folder for a database store (None: the server decides)."""
    if is_server(uri) or uri.startswith("databricks"):
        return None
    path = sqlite_path(uri)
    root = path.resolve().parent if path is not None else Path("runs").resolve()
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", experiment_name).strip("_") or "experiment"
    return (root / "mlartifacts" / slug).as_uri()



def _check_status(status: str) -> str:
    if status not in RUN_STATUSES:
        raise TrackingError(f"run status {status!r}; expected one of {', '.join(RUN_STATUSES)}")
    return status


def epoch_ms(when: Any, round_up: bool = False) -> int | None:
    """Milliseconds since the epoch of a datetime (naive: local time, as Optuna's); None for None.

    Args:
        round_up: ceil instead of floor, so a run's start is never before the trial's.
    """
    if when is None:
        return None
    ms = when.timestamp() * 1000
    return math.ceil(ms) if round_up else math.floor(ms)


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
            self._client_obj = open_client(self.tracking_uri)
            self._client_pid = os.getpid()
            self._experiment_id = None
        return self._client_obj

    @property
    def experiment_id(self) -> str:
        """The experiment's id; created if missing, race-safe across processes."""
        if self._experiment_id is None or self._client_pid != os.getpid():
            client = self.client
            with tracking_errors(self.tracking_uri):
                self._experiment_id = _get_or_create_experiment(
                    client, self.experiment_name, self.tracking_uri
                )
        return self._experiment_id

    def start_parent_run(self, run_name: str, tags: dict, params: dict) -> str:
        """Create the study's parent run (with provenance and :func:`process_tags`); its id."""
        all_tags = {T.KIND: "study", **process_tags(), **provenance(), **tags}
        return self._create_run(run_name, all_tags, params, {})

    def close_abandoned_parent_runs(self, kind: str = "study") -> list[str]:
        """Mark KILLED the RUNNING parent runs whose invocation is gone; return their ids.

        An invocation killed outright (SIGKILL, power loss) cannot close its
        parent run. Each parent run names the process that started it
        (:func:`process_tags`: host, boot id, pid namespace, pid and start
        ticks, Linux only; older runs hold the same in ``aligntune.process``).
        The next invocation on the same host, boot and pid namespace ends a run
        KILLED, with an ``aligntune.failure`` tag, when that process no longer
        exists (or its pid now belongs to a later process). Runs from other
        hosts, containers or boots, and runs without these tags, are left alone.
        ``kind`` is the runs' ``aligntune.kind`` tag (``study``; ``benchmark``).
        """
        here = process_identity()
        if here is None:
            return []
        host, boot, namespace = process_tags()[T.HOST], *here.split(":")[:2]
        query = f"tags.`{T.KIND}` = '{kind}' and attributes.status = 'RUNNING'"
        closed = []
        with tracking_errors(self.tracking_uri):
            for run in self.client.search_runs([self.experiment_id], query, max_results=1000):
                tags = run.data.tags
                parts = _recorded_identity(tags)
                if tags.get(T.HOST) != host or len(parts) != 4 or parts[:2] != [boot, namespace]:
                    continue
                pid = parts[2]
                if not pid.isdigit() or process_identity(int(pid)) == ":".join(parts):
                    continue  # malformed, or still running
                self.client.set_tag(
                    run.info.run_id, T.FAILURE,
                    f"its invocation (pid {pid} on {host}) ended without closing it",
                )
                self.client.set_terminated(run.info.run_id, "KILLED")
                closed.append(run.info.run_id)
        return closed

    def log_trial_run(
        self,
        parent_run_id: str,
        trial_number: int,
        params: dict,
        metrics: dict,
        tags: dict,
        state: str,
        results: pd.DataFrame | None = None,
        start_ms: int | None = None,
        end_ms: int | None = None,
        step_metrics: Mapping[str, Mapping[int, float]] | None = None,
        json_artifacts: Mapping[str, Any] | None = None,
    ) -> str:
        """Log one finished trial as a nested run; return its id.

        Args:
            parent_run_id: the study's run (:meth:`start_parent_run`).
            trial_number: Optuna trial number (run name ``trial-<n>``).
            params: aligner parameters (shown with :func:`param_text`).
            metrics: numbers; None and NaN values are skipped.
            tags: extra tags (e.g. ``aligntune.algorithm``, ``aligntune.paper_default``).
            state: Optuna state name ``COMPLETE``, ``PRUNED`` or ``FAIL`` (or a ``TrialState``).
            results: per-scenario frame, stored as ``results.csv``.
            start_ms: when the trial started (ms since the epoch; None: now).
            end_ms: when it ended (ms since the epoch; None: now, after logging).
            step_metrics: metric name -> {step: value}, e.g. the pruner's reports.
            json_artifacts: artifact file name -> JSON-ready value (``aligner_params.json``).
        """
        state = str(getattr(state, "name", state))
        if state not in TRIAL_STATUS:
            raise TrackingError(
                f"trial state {state!r}; expected one of {', '.join(TRIAL_STATUS)}"
            )
        all_tags = {
            **tags,
            T.PARENT: parent_run_id,
            T.KIND: "trial",
            T.STATE: state,
            T.TRIAL: trial_number,
        }
        run_id = self._create_run(f"trial-{trial_number}", all_tags, params, metrics,
                                  start_ms=start_ms, step_metrics=step_metrics,
                                  metric_time_ms=end_ms)
        with tracking_errors(self.tracking_uri):
            if results is not None:
                self._log_frame(run_id, results, RESULTS_ARTIFACT)
            for name, value in (json_artifacts or {}).items():
                self.client.log_dict(run_id, value, name)
            self.client.set_terminated(run_id, TRIAL_STATUS[state], end_time=end_ms)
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
        with tracking_errors(self.tracking_uri):
            self.client.set_terminated(run_id, status)

    def log_artifact(self, run_id: str, path: Path, artifact_path: str | None = None) -> None:
        """Upload a file (or a folder's contents) to a run."""
        path = Path(path)
        if not path.exists():
            raise TrackingError(f"artifact {str(path)!r} does not exist; expected a file or folder")
        with tracking_errors(self.tracking_uri):
            if path.is_dir():
                self.client.log_artifacts(run_id, str(path), artifact_path)
            else:
                self.client.log_artifact(run_id, str(path), artifact_path)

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
                    f"{RESULTS_ARTIFACT} ({first_line(exc)}); expected a trial run"
                ) from None
            return pd.read_csv(local)

    # -- helpers ---------------------------------------------------------------

    def _create_run(self, name: str, tags: dict, params: dict, metrics: dict,
                    start_ms: int | None = None,
                    step_metrics: Mapping[str, Mapping[int, float]] | None = None,
                    metric_time_ms: int | None = None) -> str:
        experiment_id = self.experiment_id
        with tracking_errors(self.tracking_uri):
            run = self.client.create_run(experiment_id, start_time=start_ms, run_name=name,
                                         tags={str(k): str(v) for k, v in tags.items()})
        self._log_batch(run.info.run_id, params, metrics, {}, step_metrics, metric_time_ms)
        return run.info.run_id

    def _log_batch(self, run_id: str, params: dict, metrics: dict, tags: dict,
                   step_metrics: Mapping[str, Mapping[int, float]] | None = None,
                   metric_time_ms: int | None = None) -> None:
        from mlflow.utils.validation import MAX_METRICS_PER_BATCH, MAX_PARAMS_TAGS_PER_BATCH

        client = self.client
        with tracking_errors(self.tracking_uri):
            for chunk in _chunks(_params(params), MAX_PARAMS_TAGS_PER_BATCH):
                client.log_batch(run_id, params=chunk)
            for chunk in _chunks(_tags(tags), MAX_PARAMS_TAGS_PER_BATCH):
                client.log_batch(run_id, tags=chunk)
            for chunk in _chunks(_metrics(metrics, step_metrics, metric_time_ms),
                                 MAX_METRICS_PER_BATCH):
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


def open_client(uri: str) -> MlflowClient:
    """A checked :class:`~mlflow.MlflowClient` for ``uri`` (see :func:`check_tracking_uri`).

    A SQLite store is opened (and migrated) under a file lock, a PostgreSQL one
    under an advisory lock (:func:`tuner.tracking.schema_lock.schema_lock`).

    Raises:
        TrackingError: the store is unreachable or malformed (URI masked).
    """
    from mlflow import MlflowClient

    check_tracking_uri(uri)
    path = sqlite_path(uri)
    if path is not None and uri == default_uri():
        path.parent.mkdir(parents=True, exist_ok=True)  # the default runs/ folder, on first use
    with tracking_errors(uri), _file_lock(path.with_name(path.name + ".lock") if path else None), \
            schema_lock(uri):
        if path is not None and not path.exists():
            _create_sqlite_store(uri, path)
        client = MlflowClient(tracking_uri=driver_uri(uri))
        if path is not None or is_postgresql(uri):  # first use creates the tables: no race
            client.search_experiments(max_results=1)
        return client


def _create_sqlite_store(uri: str, path: Path) -> None:
    """Create a new SQLite tracking store under a temporary name, then rename it into place.

    MLflow creates its tables in many migrations; one that fails half-way (a full
    disk) would leave a store that says "table ... already exists" for ever.
    Built aside, the store at ``path`` is either complete or absent.
    """
    from mlflow import MlflowClient

    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".new")
    os.close(fd)
    tmp = Path(name)
    query = uri.partition("?")[2]
    try:
        tmp.unlink()  # MLflow makes the file itself
        client = MlflowClient(
            tracking_uri=f"sqlite:///{tmp.resolve()}" + (f"?{query}" if query else ""))
        client.search_experiments(max_results=1)
        os.replace(tmp, path)  # an open connection follows the file (POSIX)
    finally:
        tmp.unlink(missing_ok=True)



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


class tracking_errors:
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
                f"MLflow tracking store {mask_uri(self.uri)} failed: {first_line(exc)}; "
                "expected a reachable server or a writable sqlite:/// database"
            ) from None
        return False



def _recorded_identity(tags: Mapping[str, str]) -> list[str]:
    """``[boot id, pid namespace, pid, start ticks]`` a parent run recorded ([] if none)."""
    fields = [tags.get(key, "") for key in (T.BOOT_ID, T.PID_NAMESPACE, T.PID,
                                            T.PROCESS_START_TICKS)]
    if all(fields):
        return fields
    return tags.get(T.PROCESS, "").split(":") if tags.get(T.PROCESS) else []
