"""Export a tuned trial as a versioned aligner config with provenance.

:func:`export_trial` opens an Optuna study written by :mod:`tuner.optimize.study`, picks
its best COMPLETE trial (:func:`~tuner.optimize.study.best_trial`) (or a named one),
writes the trial's full aligner params as an :mod:`algorithms.config` file
(atomically, never over an existing file unless forced), and logs the file as an
artifact on the trial's MLflow run (tags ``aligntune.exported=true``,
``aligntune.export_path``).
Before writing, the export gate (:mod:`tuner.optimize.gate`) runs the trial and
the paper defaults on the same held-out scenarios, seeds and noise draws (or
``against``), and gives a paired verdict (``better``, ``no_evidence``, ``worse``)
on the difference in expected seconds per die; it refuses ``worse`` (and, with
``require="better"``, ``no_evidence``); its table, difference, interval and
verdict go into the provenance (``gate``) and the trial's MLflow run.
:func:`export_all` does this for every study of a storage and writes ``index.yaml``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import optuna
import yaml

from algorithms import REGISTRY, make_aligner
from algorithms.config import SCHEMA_VERSION, dump_config
from algorithms.files import atomic_write_text
from tuner.errors import ExportError
from tuner.optimize.gate import gate_trial
from tuner.optimize.study import best_trial
from tuner.optimize.trial_record import TrialRecord, aligner_params
from tuner.tracking import tags as T
from tuner.tracking.provenance import provenance
from tuner.tracking.uris import first_line, mask_uri, resolve_tracking_uri

DEFAULT_EXPORT_DIR = Path("runs/exports")
INDEX_FILE = "index.yaml"
ARTIFACT_DIR = "export"

#: Trial user attrs copied into the provenance when present (see tuner.optimize.objective).
_TRIAL_METRICS = (
    "train_score", "heldout_score", "success_rate", "success_ci95_low", "success_ci95_high",
    "success_low", "success_high",  # studies tuned before the ci95 names (tuner.tracking.names)
    "mean_time_s", "median_time_s", "mean_time_au", "median_time_au", "mean_steps",
    "mean_accuracy", "heldout_success_rate", "heldout_median_time_s", "n_errors",
    "expected_s_per_die", "expected_s_per_die_ci95_low", "expected_s_per_die_ci95_high",
    "expected_au_per_die", "failure_rate", "heldout_expected_s_per_die",
    "heldout_expected_s_per_die_ci95_low", "heldout_expected_s_per_die_ci95_high",
    "heldout_success_ci95_low", "heldout_success_ci95_high",
    "expected_s_per_wafer", "heldout_expected_s_per_wafer", "failures_per_wafer",
    "heldout_failures_per_wafer",  # wafer studies (tuner.optimize.wafer_objective)
)
#: Study user attrs copied into the provenance when present.
_STUDY_ATTRS = (
    "objectives", "train_datasets", "holdout_datasets", "scans_dir", "seeds", "compute",
    "score_bounds_au", "regime_constants", "mlflow_experiment", "tracking_uri",
    "aligntune_version", "physics", "failure_cost_s", "noise", "min_success",
    "holdout_families", "wafer", "regime_file",
)
_COMPLETE = optuna.trial.TrialState.COMPLETE


@dataclass
class ExportResult:
    """What :func:`export_trial` did.

    Attributes:
        path: the written config file.
        study_name: the study.
        trial_number: the exported trial.
        algorithm: the aligner's registry name.
        regime: the regime the study tuned for (or None).
        objective: objective name -> the trial's value.
        mlflow_run_id: the trial's MLflow run (None when tracking was off).
        artifact_logged: whether the file was logged on that run.
        notes: anything the user should know (skipped MLflow logging, choices made).
        gate: the export gate's result (None when it did not run).
        tracking_uri: the MLflow store the trial's run is logged to (None: no run).
    """

    path: Path
    study_name: str
    trial_number: int
    algorithm: str
    regime: str | None
    objective: dict[str, float]
    mlflow_run_id: str | None = None
    artifact_logged: bool = False
    notes: list[str] = field(default_factory=list)
    gate: Any = None
    tracking_uri: str | None = None

    def summary(self) -> str:
        """A few lines for the terminal."""
        values = ", ".join(f"{k}={v:.6g}" for k, v in self.objective.items())
        lines = [self.gate.table()] if self.gate is not None else []
        lines.append(
            f"exported {self.study_name} trial {self.trial_number} ({self.algorithm}, "
            f"{self.regime or 'no regime'}; {values}) -> {self.path}"
        )
        if self.artifact_logged:
            lines.append(f"  logged as an artifact on MLflow run {self.mlflow_run_id}")
        lines += [f"  note: {note}" for note in self.notes]
        return "\n".join(lines)


@dataclass
class ExportIndex:
    """What :func:`export_all` did: one result per exported study and the index file."""

    results: list[ExportResult]
    index_path: Path
    skipped: dict[str, str] = field(default_factory=dict)

    def summary(self) -> str:
        """A few lines for the terminal."""
        lines = [result.summary() for result in self.results]
        lines += [f"skipped {name}: {why}" for name, why in self.skipped.items()]
        lines.append(f"wrote {self.index_path} ({len(self.results)} studies)")
        return "\n".join(lines)




def open_storage(storage_url: str) -> optuna.storages.BaseStorage:
    """The existing storage behind ``storage_url`` (never creates an empty one).

    Raises:
        ExportError: a local storage file that does not exist.
    """
    from tuner.optimize.storage import open_storage as open_any

    return open_any(storage_url, must_exist=True)


def load_study(storage: optuna.storages.BaseStorage, study_name: str, url: str) -> optuna.Study:
    """The study ``study_name``; a missing one lists the studies there."""
    try:
        return optuna.load_study(study_name=study_name, storage=storage)
    except KeyError:
        names = optuna.study.get_all_study_names(storage)
        known = ", ".join(sorted(names)) if names else "none"
        raise ExportError(
            f"no study {study_name!r} in storage {mask_uri(url)!r}; studies there: {known}"
        ) from None


def pick_trial(study: optuna.Study, trial_number: int | None) -> optuna.trial.FrozenTrial:
    """The named trial (must be COMPLETE) or the best COMPLETE one.

    Raises:
        ExportError: no such trial, not COMPLETE, or no COMPLETE trial at all.
    """
    trials = study.get_trials(deepcopy=False)
    complete = [t.number for t in trials if t.state == _COMPLETE]
    if trial_number is None:
        if not complete:
            raise ExportError(
                f"study {study.study_name!r} has no COMPLETE trial ({len(trials)} trials); "
                "expected at least one finished trial to export"
            )
        return best_trial(study)
    found = [t for t in trials if t.number == trial_number]
    if not found:
        raise ExportError(
            f"--trial {trial_number}: study {study.study_name!r} has trials 0-{len(trials) - 1}"
        )
    if found[0].state != _COMPLETE:
        raise ExportError(
            f"--trial {trial_number} of study {study.study_name!r} is {found[0].state.name}; "
            f"expected a COMPLETE trial (complete: {', '.join(map(str, complete)) or 'none'})"
        )
    return found[0]




def _algorithm_and_regime(study: optuna.Study) -> tuple[str, str | None]:
    """From the study attrs, else from the default name ``<algorithm>-<regime>``."""
    attrs = study.user_attrs
    algorithm = attrs.get("algorithm")
    regime = attrs.get("regime")
    if algorithm is None:
        algorithm, _, rest = study.study_name.partition("-")
        regime = regime or rest or None
    if algorithm not in list(REGISTRY):
        raise ExportError(
            f"study {study.study_name!r} is for algorithm={algorithm!r}; expected one of "
            f"{', '.join(REGISTRY)}"
        )
    return algorithm, regime


def trial_params(algorithm: str, trial: optuna.trial.FrozenTrial) -> dict[str, Any]:
    """The trial's full aligner params (:func:`tuner.optimize.trial_record.aligner_params`)."""
    return make_aligner(algorithm, aligner_params(algorithm, trial)).params.model_dump(mode="json")


def objective_values(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> dict[str, float]:
    """Objective name -> value (names from the study's ``objectives`` attr)."""
    names = list(study.user_attrs.get("objectives") or [])
    values = list(trial.values or [])
    if len(names) != len(values):
        names = [f"objective_{i}" for i in range(len(values))]
        names = ["objective"] if len(values) == 1 else names
    return dict(zip(names, values))


def _utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def build_provenance(
    study: optuna.Study, trial: optuna.trial.FrozenTrial, storage_url: str
) -> dict[str, Any]:
    """Where the params come from: study, trial, scores, timing constants, versions."""
    here = provenance()
    attrs = study.user_attrs
    trial_record = TrialRecord.from_trial(trial)
    record: dict[str, Any] = {
        "study": study.study_name,
        "trial": trial.number,
        "storage": mask_uri(storage_url),
        "mlflow_run_id": trial_record.mlflow_run_id,
        "paper_default": trial_record.is_paper_default,
        "objective": objective_values(study, trial),
    }
    record.update({k: trial_record.metrics[k] for k in _TRIAL_METRICS
                   if k in trial_record.metrics})
    record.update({k: attrs[k] for k in _STUDY_ATTRS if k in attrs})
    if "aligntune_version" in record:
        record["tuned_with_aligntune_version"] = record.pop("aligntune_version")
    record.update(
        aligntune_version=here.get(T.VERSION, "unknown"),
        git_commit=here.get(T.GIT_COMMIT, "unknown"),
        git_dirty=here.get(T.GIT_DIRTY, "unknown"),
        created_utc=_utc_now(),
    )
    return record




def _safe_name(study_name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", study_name).strip("_") or "study"


def default_out(study_name: str, out_dir: Path = DEFAULT_EXPORT_DIR) -> Path:
    """``runs/exports/<study>.yaml`` (the name made file-safe)."""
    return Path(out_dir) / f"{_safe_name(study_name)}.yaml"


def _refuse_existing(path: Path, force: bool) -> None:
    if path.exists() and not force:
        raise ExportError(f"{path} exists; pass --force to overwrite")


def _tracking_uri(explicit: str | None, study: optuna.Study) -> str:
    """``explicit``, else the study's (when not masked), else env / the default."""
    stored = study.user_attrs.get("tracking_uri")
    if explicit is None and isinstance(stored, str) and "***" not in stored:
        explicit = stored
    return resolve_tracking_uri(explicit)


def log_export(run_id: str, path: Path, tracking_uri: str) -> None:
    """Log ``path`` as an artifact on MLflow run ``run_id`` and tag the run exported."""
    from tuner.tracking.tracker import open_client

    client = open_client(tracking_uri)  # checked: fails fast instead of MLflow's long retries
    client.log_artifact(run_id, str(path), artifact_path=ARTIFACT_DIR)
    client.set_tag(run_id, T.EXPORTED, "true")
    client.set_tag(run_id, T.EXPORT_PATH, str(path.resolve()))


def _log_to_mlflow(result: ExportResult, study: optuna.Study, tracking_uri: str | None) -> None:
    if not result.mlflow_run_id:
        result.notes.append("trial has no MLflow run (tracking was off); artifact not logged")
        return
    uri = _tracking_uri(tracking_uri, study)
    result.tracking_uri = uri
    try:
        log_export(result.mlflow_run_id, result.path, uri)
    except Exception as exc:  # noqa: BLE001 - the file is written; MLflow is secondary
        result.notes.append(
            f"could not log to MLflow run {result.mlflow_run_id} at {mask_uri(uri)}: "
            f"{first_line(exc)} (pass --tracking-uri)"
        )
        return
    result.artifact_logged = True


def _export_study(
    study: optuna.Study,
    storage_url: str,
    trial_number: int | None,
    out: Path,
    force: bool,
    tracking_uri: str | None,
    against: str | Path | None = None,
    allow_regression: bool = False,
    require: str = "no_evidence",
) -> ExportResult:
    trial = pick_trial(study, trial_number)
    if trial is None:
        raise ExportError(f"study {study.study_name!r} has no feasible COMPLETE trial "
                          "(every one violates --min-success); pass --trial N")
    algorithm, regime = _algorithm_and_regime(study)
    regime = study.user_attrs.get("regime_file", {}).get("name", regime)  # a file: its name
    _refuse_existing(out, force)
    params = trial_params(algorithm, trial)
    notes: list[str] = []
    gate = gate_trial(study, trial, algorithm, params, against, allow_regression,
                      lambda: _tracking_uri(tracking_uri, study), notes, require)
    record = build_provenance(study, trial, storage_url)
    if gate is not None:
        record["gate"] = gate.record()
    atomic_write_text(out, dump_config(algorithm, params, regime, record))
    result = ExportResult(
        path=out,
        study_name=study.study_name,
        trial_number=trial.number,
        algorithm=algorithm,
        regime=regime,
        objective=objective_values(study, trial),
        mlflow_run_id=TrialRecord.from_trial(trial).mlflow_run_id,
        notes=notes,
        gate=gate,
    )
    if len(study.directions) > 1 and trial_number is None:
        result.notes.append(
            f"multi-objective study: picked trial {trial.number} of the Pareto front "
            f"({len(study.best_trials)} trials) by its first objective; pass --trial to choose"
        )
    _log_to_mlflow(result, study, tracking_uri)
    return result


def export_trial(
    storage_url: str,
    study_name: str,
    trial_number: int | None = None,
    out: str | Path | None = None,
    force: bool = False,
    tracking_uri: str | None = None,
    against: str | Path | None = None,
    allow_regression: bool = False,
    require: str = "no_evidence",
) -> ExportResult:
    """Export one trial of a study as an aligner config file, through the export gate.

    Args:
        storage_url: Optuna storage URL or ``journal:PATH``.
        study_name: the study (``<algorithm>-<regime>`` by default).
        trial_number: the trial; None for the best COMPLETE one.
        out: the file; None for ``runs/exports/<study>.yaml``.
        force: overwrite an existing file.
        tracking_uri: MLflow tracking URI; None for the study's (unmasked), else
            ``$MLFLOW_TRACKING_URI`` or ``sqlite:///runs/mlflow.db``.
        against: folder of scans to gate on (None: the study's held-out scans).
        allow_regression: export whatever the gate's verdict.
        require: the weakest gate verdict exported: ``no_evidence`` (refuse only
            ``worse``) or ``better``.

    Returns:
        What was written and logged.

    Raises:
        ExportError: missing storage, study or trial, or an existing file without ``force``.
        GateError: the gate's verdict is ``worse`` (or ``no_evidence`` under
            ``require="better"``) without ``allow_regression``.
    """
    storage = open_storage(storage_url)
    study = load_study(storage, study_name, storage_url)
    path = Path(out) if out is not None else default_out(study_name)
    return _export_study(study, storage_url, trial_number, path, force, tracking_uri,
                         against, allow_regression, require)


def _has_complete(study: optuna.Study) -> bool:
    return any(t.state == _COMPLETE for t in study.get_trials(deepcopy=False))


def export_all(
    storage_url: str,
    out_dir: str | Path = DEFAULT_EXPORT_DIR,
    force: bool = False,
    tracking_uri: str | None = None,
    allow_regression: bool = False,
    require: str = "no_evidence",
) -> ExportIndex:
    """Export the best trial of every study of a storage, plus ``index.yaml``.

    Studies without a COMPLETE trial, and those the export gate refuses, are
    skipped (named in the summary). Every target file is checked
    before anything is written, so a refused run writes nothing.

    Raises:
        ExportError: missing storage, no study to export, or existing files without ``force``.
    """
    storage = open_storage(storage_url)
    out_dir = Path(out_dir)
    names = sorted(optuna.study.get_all_study_names(storage))
    studies = [optuna.load_study(study_name=n, storage=storage) for n in names]
    ready = [s for s in studies if _has_complete(s)]
    skipped = {s.study_name: "no COMPLETE trial" for s in studies if not _has_complete(s)}
    if not ready:
        raise ExportError(
            f"storage {mask_uri(storage_url)!r} has no study with a COMPLETE trial "
            f"(studies: {', '.join(names) or 'none'})"
        )
    targets = [default_out(s.study_name, out_dir) for s in ready] + [out_dir / INDEX_FILE]
    existing = [str(p) for p in targets if p.exists()]
    if existing and not force:
        raise ExportError(f"{', '.join(existing)} exist(s); pass --force to overwrite")
    from tuner.errors import GateError

    results = []
    for study, path in zip(ready, targets):
        try:
            results.append(_export_study(study, storage_url, None, path, True, tracking_uri,
                                         None, allow_regression, require))
        except GateError as exc:  # the others still export; this one is named in the summary
            skipped[study.study_name] = str(exc)
    index_path = atomic_write_text(out_dir / INDEX_FILE, index_text(results, storage_url))
    return ExportIndex(results=results, index_path=index_path, skipped=skipped)


def index_text(results: list[ExportResult], storage_url: str) -> str:
    """``index.yaml``: study -> file (relative to the index), algorithm, regime, objective."""
    document = {
        "schema_version": SCHEMA_VERSION,
        "storage": mask_uri(storage_url),
        "created_utc": _utc_now(),
        "studies": {
            r.study_name: {
                "file": r.path.name,
                "algorithm": r.algorithm,
                "regime": r.regime,
                "trial": r.trial_number,
                "objective": r.objective,
                "mlflow_run_id": r.mlflow_run_id,
            }
            for r in results
        },
    }
    return yaml.safe_dump(document, sort_keys=False, default_flow_style=False)
