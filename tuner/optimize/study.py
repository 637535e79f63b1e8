"""Create or load a study (race-safe), what it stores, and its best trial.

* Trial 0 of a new study is the paper's defaults (enqueued), so "tuned vs
  paper" is always in the study.
* ``objectives=("success", "time")`` makes it a two-objective study (success
  rate up, median time down): Optuna keeps the Pareto front; no pruning.
  :func:`best_trial` picks one trial of the front the same way for the
  report, the parent run and ``aligntune export``.
* Creation is race-safe: the one process whose ``create_study`` succeeds
  enqueues trial 0 and writes the study attributes, ``algorithm`` last; every
  other process waits until ``algorithm`` is there (:data:`INIT_WAIT_S`).
  ``n_workers`` processes, and any number of invocations on any machines,
  share one study on one storage (:mod:`tuner.optimize.storage`).

What the study stores (other tools read it: ``aligntune export``, ``compare``):
``study.user_attrs`` (:data:`STUDY_ATTRS`) and each trial's ``user_attrs``
(``paper_default``, ``mlflow_run_id``, the metrics of
:func:`tuner.optimize.objective.trial_metrics` and their ``heldout_`` counterparts; a
pruned trial's ``partial_*`` figures and ``pruned_at_step``). The aligner's full params are
rebuilt from ``trial.params`` (:func:`tuner.optimize.trial_record.aligner_params`).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
from typing import Any

import optuna

from tuner.errors import StudyError
from tuner.eval.regimes import Regime, get_regime
from tuner.optimize.config import OBJECTIVES, Split, StudyConfig, split_scenarios
from tuner.optimize.samplers import make_pruner, make_sampler, process_seed
from tuner.optimize.storage import open_storage
from tuner.optimize.trial_record import TrialRecord
from tuner.sim.physics import load_physics
from tuner.sim.scenarios import Scenario
from tuner.tracking import tags as T
from tuner.tracking.uris import mask_uri

STUDY_ATTRS = (
    "algorithm", "regime", "objectives", "holdout_datasets", "train_datasets", "scans_dir",
    "seeds", "compute", "regime_constants", "score_bounds_au", "aligntune_version",
    "mlflow_experiment", "tracking_uri", "physics", "failure_cost_s", "noise", "min_success",
    "holdout_families", "wafer", "escape_cost_s",
)
#: Written last by the creating process: a study that has it is initialised.
INIT_MARKER = "algorithm"
#: Seconds a process waits for another one to initialise a study it just created.
INIT_WAIT_S = 60.0



def _regime_file_attr(regime: Regime) -> dict[str, Any]:
    """``{"regime_file": content}`` for a regime read from a file (else nothing)."""
    if regime.source is None:
        return {}
    from tuner.eval.regime_files import read_regime_file

    return {"regime_file": read_regime_file(regime.source).model_dump(mode="json")}


def study_attrs(config: StudyConfig, split: Split, tracking_uri: str | None) -> dict[str, Any]:
    """The study's user attributes (see the module docstring)."""
    from dataclasses import asdict

    from tuner.tracking.provenance import provenance

    regime = get_regime(config.regime)
    wafer = config.wafer_settings()  # a wafer study's settings (None for the others)
    return {
        "algorithm": config.algorithm,
        "regime": config.regime,
        "objectives": list(config.objectives),
        "holdout_datasets": split.heldout_datasets,
        "train_datasets": split.train_datasets,
        "scans_dir": str(config.scans_dir) if config.scans_dir else None,
        "truth": config.truth,
        "seeds": config.seeds,
        "compute": config.compute,
        "regime_constants": {**asdict(regime), "seconds_per_au": regime.au_s},
        **_regime_file_attr(regime),
        "score_bounds_au": list(config.bounds_au),
        "aligntune_version": provenance()[T.VERSION],
        "mlflow_experiment": config.name,
        "tracking_uri": mask_uri(tracking_uri) if tracking_uri else None,
        "physics": load_physics(config.physics).model_dump(mode="json"),
        "failure_cost_s": float(config.failure_cost_s),
        "escape_cost_s": float(config.escape_cost_s),
        "noise": [float(v) for v in config.noise],
        "min_success": config.min_success,
        "holdout_families": list(split.heldout_families),
        **({"wafer": wafer} if wafer else {}),
    }


def create_or_load(
    config: StudyConfig, split: Split, tracking_uri: str | None
) -> optuna.Study:
    """Open the study, creating it (with trial 0 = paper defaults) when new.

    See :func:`open_study`, which also says whether this call created it.
    """
    return open_study(config, split, tracking_uri)[0]


def open_study(
    config: StudyConfig, split: Split, tracking_uri: str | None
) -> tuple[optuna.Study, bool]:
    """Open the study, creating it (with trial 0 = paper defaults) when new; (study, created).

    Race-safe across processes and machines: the storage's unique study name
    lets exactly one ``create_study`` succeed; that process enqueues trial 0
    and writes the attributes (:data:`INIT_MARKER` last). The others load the
    study and wait for the marker. An existing study must be for the same
    aligner, regime and objectives, and keeps its own hold-out split.

    Raises:
        StudyError: the study is for another aligner, regime or objectives, or
            it was never initialised by aligntune.
    """
    storage = open_storage(config.storage, config.heartbeat_s)
    multi = len(config.objectives) > 1
    sampler = make_sampler(config.sampler, config.seed, multi)
    pruner = make_pruner("none" if multi else config.pruner)
    try:
        study = optuna.create_study(
            study_name=config.name, storage=storage, sampler=sampler, pruner=pruner,
            directions=OBJECTIVES[tuple(config.objectives)],
        )
    except optuna.exceptions.DuplicatedStudyError:
        sampler = make_sampler(config.sampler, process_seed(config.seed), multi)
        study = optuna.load_study(study_name=config.name, storage=storage,
                                  sampler=sampler, pruner=pruner)
        _check_same_study(config, _wait_initialised(study, config))
        return study, False
    try:
        _initialise(study, config, split, tracking_uri)
    except BaseException:  # e.g. Ctrl-C: leave no half-made study behind
        with contextlib.suppress(Exception):
            optuna.delete_study(study_name=config.name, storage=storage)
        raise
    return study, True


def discard_unstarted(study: optuna.Study, config: StudyConfig) -> bool:
    """Delete a study this invocation created when no trial of it has started; True if so.

    A start that fails after the study was made (the tracking store refused the
    parent run: a full disk) would otherwise leave a study whose paper-default
    trial 0 is WAITING. A study any process has begun a trial of is kept.
    """
    trials = study.get_trials(deepcopy=False)
    if any(t.state != optuna.trial.TrialState.WAITING for t in trials) or len(trials) > 1:
        return False
    with contextlib.suppress(Exception):  # the storage may refuse this too: keep the error
        optuna.delete_study(study_name=study.study_name,
                            storage=open_storage(config.storage, config.heartbeat_s))
        return True
    return False


def _initialise(study: optuna.Study, config: StudyConfig, split: Split,
                tracking_uri: str | None) -> None:
    """Enqueue the paper-default trial 0, then the attributes, the marker last."""
    from search_spaces import paper_default_params

    study.enqueue_trial(paper_default_params(config.algorithm),
                        user_attrs=TrialRecord(paper_default=True).to_user_attrs())
    attrs = study_attrs(config, split, tracking_uri)
    for key, value in sorted(attrs.items(), key=lambda item: item[0] == INIT_MARKER):
        study.set_user_attr(key, value)


def _wait_initialised(study: optuna.Study, config: StudyConfig) -> dict[str, Any]:
    """The study's attributes once its creator has written :data:`INIT_MARKER`."""
    deadline = time.monotonic() + INIT_WAIT_S
    while True:
        try:
            attrs = study.user_attrs
        except KeyError:  # the creator failed and deleted it
            raise StudyError(
                f"study {config.name!r} was deleted by the process creating it; rerun"
            ) from None
        if INIT_MARKER in attrs:
            return attrs
        if time.monotonic() > deadline:
            raise StudyError(
                f"study {config.name!r} in {mask_uri(config.storage)!r} has no aligntune "
                f"attributes after {INIT_WAIT_S:.0f} s (made by another tool, or its creator "
                "died); expected an aligntune study: delete it or pick another --study-name"
            )
        time.sleep(0.2)


def _check_same_study(config: StudyConfig, attrs: dict[str, Any]) -> None:
    """A resumed study must score trials the way its earlier trials were scored."""
    expected_attrs = {
        "algorithm": config.algorithm, "regime": config.regime,
        "objectives": list(config.objectives), "compute": config.compute,
        "seeds": config.seeds, "score_bounds_au": list(config.bounds_au),
        "physics": load_physics(config.physics).model_dump(mode="json"),
        "failure_cost_s": float(config.failure_cost_s),
        "escape_cost_s": float(config.escape_cost_s),
        "noise": [float(v) for v in config.noise],
        "min_success": config.min_success,
    }
    wafer = config.wafer_settings()
    if attrs.get("wafer") != wafer:  # a wafer study and a scan study never share trials
        raise StudyError(
            f"study {config.name!r} in {mask_uri(config.storage)!r} was made for wafer="
            f"{attrs.get('wafer')!r}, not {wafer!r}; resume it with the same settings or "
            "pick another --study-name"
        )
    for key, expected in expected_attrs.items():
        if attrs.get(key, expected) != expected:
            raise StudyError(
                f"study {config.name!r} in {mask_uri(config.storage)!r} was made for {key}="
                f"{attrs[key]!r}, not {expected!r}; resume it with the same settings or "
                "pick another --study-name"
            )


def resumed_split(study: optuna.Study, scenarios: Sequence[Scenario]) -> Split:
    """The split the study was created with (resumes keep their hold-out)."""
    heldout = study.user_attrs.get("holdout_datasets", [])
    families = list(study.user_attrs.get("holdout_families") or [])
    if not heldout:
        return Split(list(scenarios), [])
    split = split_scenarios(scenarios, tuple(heldout), seed=0)
    return Split(split.train, split.heldout, families)


def paper_default_trial(study: optuna.Study) -> optuna.trial.FrozenTrial | None:
    """The enqueued paper-default trial, if it completed."""
    for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
        if TrialRecord.from_trial(trial).is_paper_default:
            return trial
    return None


def best_trial(study: optuna.Study) -> optuna.trial.FrozenTrial | None:
    """The study's best COMPLETE (and, under ``--min-success``, feasible) trial, or None.

    Single objective: Optuna's best trial. Several objectives: of the Pareto
    front, the trial best on the first objective, ties broken by the next (in
    each objective's own direction). The report, the parent run and
    ``aligntune export`` all pick with this function.
    """
    complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    if not complete:
        return None
    if len(study.directions) == 1:
        try:
            return study.best_trial  # the best feasible one under --min-success
        except ValueError:  # every complete trial violates the constraint
            return None
    signs = [1.0 if d == optuna.study.StudyDirection.MAXIMIZE else -1.0 for d in study.directions]
    front = study.best_trials
    if not front:
        return None
    return max(front, key=lambda t: tuple(s * v for s, v in zip(signs, t.values)))
