"""The one place that touches Optuna's private RDB internals (pinned: Optuna 4-5).

The heartbeat storage (:mod:`tuner.optimize.storage`) needs four things Optuna
does not expose publicly: the hook where Optuna's cache creates a trial
(``RDBStorage._create_new_trial``), the stale-trial query
(``RDBStorage._get_stale_trial_ids``), the ORM models with their session helper
(``optuna.storages._rdb``), and a frozen trial's storage id (``_trial_id``), plus
the RDB backend under a study's cache (``Study._storage._backend``).
:class:`HookedRDBStorage` turns the two private methods into public hooks, and
the helpers below wrap the rest, so nothing else in aligntune names a private
Optuna attribute. :func:`check_optuna_shape` says, in one line each, what
changed when a new Optuna moves one of them (``tests/tuner/optimize/test_optuna_rdb.py``).
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from datetime import datetime

import optuna


class HookedRDBStorage(optuna.storages.RDBStorage):
    """An ``RDBStorage`` with public hooks in place of the private methods it overrides."""

    def _create_new_trial(self, study_id: int,
                          template_trial: optuna.trial.FrozenTrial | None = None
                          ) -> optuna.trial.FrozenTrial:
        # Optuna's cache (the storage a Study holds) calls this, not create_new_trial.
        return self.on_trial_created(super()._create_new_trial(study_id, template_trial))

    def _get_stale_trial_ids(self, study_id: int) -> list[int]:
        return self.stale_trial_ids(study_id, super()._get_stale_trial_ids(study_id))

    def on_trial_created(self, trial: optuna.trial.FrozenTrial) -> optuna.trial.FrozenTrial:
        """Called with every trial this storage creates (RUNNING or WAITING); returns it."""
        return trial

    def stale_trial_ids(self, study_id: int, optuna_stale: Sequence[int]) -> list[int]:
        """The trial ids Optuna fails as stale: by default those its heartbeat found."""
        return list(optuna_stale)

    def running_trial_ids_without_heartbeat(self, study_id: int,
                                            started_before_utc: datetime) -> list[int]:
        """RUNNING trials of the study with no heartbeat row, started before a naive UTC time."""
        from optuna.storages._rdb import models
        from optuna.storages._rdb.storage import _create_scoped_session

        with _create_scoped_session(self.scoped_session, True) as session:
            rows = (session.query(models.TrialModel.trial_id)
                    .outerjoin(models.TrialHeartbeatModel)
                    .filter(models.TrialModel.study_id == study_id,
                            models.TrialModel.state == optuna.trial.TrialState.RUNNING,
                            models.TrialHeartbeatModel.trial_heartbeat_id.is_(None),
                            models.TrialModel._datetime_start_utc < started_before_utc)
                    .all())
        return [row[0] for row in rows]


def trial_id(trial: optuna.trial.FrozenTrial) -> int:
    """The storage's id of a trial (what the storage methods take; not ``trial.number``)."""
    return trial._trial_id


def rdb_backend(study: optuna.Study) -> optuna.storages.RDBStorage | None:
    """The ``RDBStorage`` under a study's cache, or None for journal and in-memory storages."""
    storage = study._storage
    backend = getattr(storage, "_backend", storage)
    return backend if isinstance(backend, optuna.storages.RDBStorage) else None


def check_optuna_shape() -> list[str]:
    """What this module needs from Optuna and no longer finds; empty when all is there."""
    problems = []
    rdb = optuna.storages.RDBStorage
    expected = {"_create_new_trial": ["self", "study_id", "template_trial"],
                "_get_stale_trial_ids": ["self", "study_id"]}
    for name, params in expected.items():
        method = getattr(rdb, name, None)
        got = list(inspect.signature(method).parameters) if method else None
        if got != params:
            problems.append(f"RDBStorage.{name}{tuple(params)} is now {got}")
    try:
        from optuna.storages._cached_storage import _CachedStorage
        from optuna.storages._rdb import models
        from optuna.storages._rdb import storage as rdb_module
    except ImportError as exc:
        return [*problems, f"optuna.storages private module moved: {exc}"]
    if not callable(getattr(rdb_module, "_create_scoped_session", None)):
        problems.append("optuna.storages._rdb.storage._create_scoped_session is gone")
    if "_create_new_trial" not in inspect.getsource(_CachedStorage):
        problems.append("_CachedStorage no longer creates trials through _create_new_trial")
    for model, column in (("TrialModel", "_datetime_start_utc"), ("TrialModel", "trial_id"),
                          ("TrialModel", "state"), ("TrialHeartbeatModel", "trial_heartbeat_id")):
        if not hasattr(getattr(models, model, None), column):
            problems.append(f"optuna.storages._rdb.models.{model}.{column} is gone")
    study = optuna.create_study()  # in memory
    study.optimize(lambda trial: 0.0, n_trials=1)
    if not isinstance(getattr(study.trials[0], "_trial_id", None), int):
        problems.append("FrozenTrial._trial_id is gone")
    if not hasattr(study, "_storage"):
        problems.append("Study._storage is gone")
    if "heartbeat_stale_trial_callback" not in inspect.signature(rdb.__init__).parameters:
        problems.append("RDBStorage takes no heartbeat_stale_trial_callback")
    return problems
