"""The private Optuna pieces the heartbeat storage needs are still where the wrapper expects."""

from __future__ import annotations

import optuna

from tuner.optimize.optuna_rdb import HookedRDBStorage, check_optuna_shape, rdb_backend, trial_id
from tuner.optimize.storage import HeartbeatRDBStorage, open_storage


def test_pinned_optuna_has_the_private_rdb_pieces_the_heartbeat_storage_uses() -> None:
    problems = check_optuna_shape()
    assert not problems, (
        f"Optuna {optuna.__version__} changed what tuner/optimize/optuna_rdb.py wraps: "
        + "; ".join(problems) + ". Update that module (and only it) to the new Optuna."
    )


def test_the_wrapper_reaches_the_rdb_backend_and_trial_ids(tmp_path) -> None:
    storage = open_storage(f"sqlite:///{tmp_path}/s.db", heartbeat_s=5)
    assert isinstance(storage, HeartbeatRDBStorage) and isinstance(storage, HookedRDBStorage)
    study = optuna.create_study(study_name="s", storage=storage)
    assert rdb_backend(study) is storage  # under Optuna's cache
    trial = study.ask()
    frozen = study.trials[0]
    assert trial_id(frozen) == trial._trial_id
    assert rdb_backend(optuna.create_study()) is None  # in memory
