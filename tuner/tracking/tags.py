"""MLflow tag keys and the names of values aligntune records (stable: other tools filter on them).

Import as ``from tuner.tracking import tags as T`` and write ``T.KIND``; no
module spells a key as a string of its own.
"""

from __future__ import annotations

#: What a run is: ``study`` (a parent run), ``trial`` or ``benchmark``.
KIND = "aligntune.kind"
#: Optuna state of a trial run: ``COMPLETE``, ``PRUNED`` or ``FAIL``.
STATE = "aligntune.state"
#: ``true`` on a trial run the pruner stopped, ``false`` on every other trial run: a
#: search ``tags.`aligntune.pruned` = 'false'`` leaves the partial figures out.
PRUNED = "aligntune.pruned"
#: The pruner's step a pruned trial was stopped at (training scenarios done).
PRUNED_AT_STEP = "aligntune.pruned_at_step"
TRIAL = "aligntune.trial_number"
ALGORITHM = "aligntune.algorithm"
REGIME = "aligntune.regime"
STUDY = "aligntune.study"
SAMPLER = "aligntune.sampler"
STORAGE = "aligntune.storage"
#: ``maximize`` (the default) or ``minimize``: how ``compare`` ranks a study's objective.
DIRECTION = "aligntune.direction"
#: The trial metric that holds the study's (first) objective, e.g. ``expected_s_per_die``.
OBJECTIVE_METRIC = "aligntune.objective_metric"
PAPER_DEFAULT = "aligntune.paper_default"
PARENT = "mlflow.parentRunId"
HOST = "aligntune.host"
#: The process that started a parent run, one readable field each
#: (:func:`tuner.tracking.provenance.process_tags`); the KILLED-parent detection
#: compares host, boot id, pid namespace, pid and start ticks.
PID = "aligntune.pid"
PROCESS_STARTED_UTC = "aligntune.process_started_utc"
BOOT_ID = "aligntune.boot_id"
PID_NAMESPACE = "aligntune.pid_namespace"
PROCESS_START_TICKS = "aligntune.process_start_ticks"
#: Old (before the fields above): ``<boot id>:<pid namespace>:<pid>:<start ticks>`` in one
#: tag; still read, so parent runs written by an older aligntune are closed too.
PROCESS = "aligntune.process"
#: Why a run failed or was closed by someone else (a stale trial, an abandoned invocation).
FAILURE = "aligntune.failure"
#: Set on a parent run when it closes.
BEST_TRIAL = "aligntune.best_trial"
BEST_RUN_ID = "aligntune.best_run_id"
#: Set on a trial run by ``aligntune export``.
EXPORTED = "aligntune.exported"
EXPORT_PATH = "aligntune.export_path"
#: A benchmark run's output folder.
OUT_DIR = "aligntune.out_dir"
#: Provenance (:func:`tuner.tracking.provenance.provenance`).
VERSION = "aligntune.version"
GIT_COMMIT = "aligntune.git_commit"
GIT_DIRTY = "aligntune.git_dirty"
#: Model-registry tags of a registered version (:mod:`tuner.tracking.registry`).
GATE_VERDICT = "aligntune.gate_verdict"
GATE_DIFFERENCE = "aligntune.gate_difference_s_per_die"
GATE_DIFFERENCE_LOW = "aligntune.gate_difference_ci95_low"
GATE_DIFFERENCE_HIGH = "aligntune.gate_difference_ci95_high"
GATE_TUNED = "aligntune.gate_tuned_s_per_die"
GATE_DEFAULT = "aligntune.gate_default_s_per_die"
#: Hash of what the gate ran on (scans, seeds, noise, physics, regime, failure cost).
GATE_BASIS = "aligntune.gate_basis"
CONFIG_SHA256 = "aligntune.config_sha256"
#: Why the ``champion`` alias moved to this version, or did not.
CHAMPION_DECISION = "aligntune.champion_decision"
