"""Optuna studies that tune one aligner for one regime against the data-profile score.

A study is one aligner x one regime. Each trial suggests parameters (the
aligner family's module in :mod:`search_spaces`), runs the aligner on the
*training* scenarios (whole scans held out, since the nine windows of one scan
are correlated), and returns the data-profile score of :mod:`tuner.profiles`.
The held-out scenarios are scored too and recorded beside it, never optimised.

* Trial 0 of a new study is the paper's defaults (enqueued), so "tuned vs
  paper" is always in the study.
* Intermediate scores are reported every ``report_every`` scenarios, on a fixed
  shuffled order, so the pruner (median or successive halving) can stop a
  hopeless trial early.
* ``objectives=("success", "time")`` makes it a two-objective study (success
  rate up, median time down): Optuna keeps the Pareto front; no pruning.
* Storage is any Optuna URL (SQLite, PostgreSQL, MySQL) or ``journal:PATH``. RDB
  storages get a heartbeat (``heartbeat_s``, default 30 s or
  ``$ALIGNTUNE_HEARTBEAT_S``), so a worker killed mid-trial leaves a trial that
  the next run marks failed. Ctrl-C marks the running trial failed and keeps
  the completed ones; the same command resumes the study.
* Every trial is an MLflow run nested under the invocation's parent run (see
  :mod:`tuner.tracking`); ``n_workers`` processes, and any number of
  invocations on any machines, share one study on one storage.
* Creation is race-safe: the one process whose ``create_study`` succeeds
  enqueues trial 0 and writes the study attributes, ``algorithm`` last; every
  other process waits until ``algorithm`` is there (:data:`INIT_WAIT_S`).

What the study stores (other tools read it: ``aligntune export``, ``compare``):
``study.user_attrs`` (:data:`STUDY_ATTRS`) and each trial's ``user_attrs``
(``aligner_params``, ``paper_default``, ``mlflow_run_id``, the metrics of
:func:`trial_metrics` and their ``heldout_`` counterparts).
"""

from __future__ import annotations

import contextlib
import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import pandas as pd

from algorithms import make_aligner
from algorithms.errors import ConfigError
from tuner.evaluate import EvaluationSettings, run_one
from tuner.profiles import DEFAULT_SCORE_BOUNDS_AU, score_runs, success_interval
from tuner.regimes import SECONDS_PER_AU, ComputeMode, get_regime
from tuner.sim.physics import load_physics
from tuner.storage import (  # noqa: F401  (re-exported for callers of this module)
    PRUNERS,
    SAMPLERS,
    StudyError,
    _check_choice,
    default_heartbeat_s,
    make_pruner,
    make_sampler,
    open_storage,
    process_seed,
)
from tuner.surfaces import Scenario, build_suite

OBJECTIVES = {("score",): ["maximize"], ("success", "time"): ["maximize", "minimize"]}
STUDY_ATTRS = (
    "algorithm", "regime", "objectives", "holdout_datasets", "train_datasets", "scans_dir",
    "seeds", "compute", "regime_constants", "score_bounds_au", "aligntune_version",
    "mlflow_experiment", "tracking_uri", "physics",
)
#: Written last by the creating process: a study that has it is initialised.
INIT_MARKER = "algorithm"
#: Seconds a process waits for another one to initialise a study it just created.
INIT_WAIT_S = 60.0
#: ``aligntune.failure`` tag of a trial the heartbeat failed (its worker died mid-trial).
STALE_FAILURE = "its worker stopped beating (killed or lost) mid-trial; failed by the heartbeat"


@dataclass(frozen=True)
class StudyConfig:
    """Everything one ``aligntune tune`` invocation needs.

    Attributes:
        algorithm: registered aligner name.
        regime: regime name (``HS-H`` ...).
        storage: Optuna storage URL or ``journal:PATH``.
        study_name: defaults to ``<algorithm>-<regime>``.
        sampler: one of :data:`SAMPLERS`.
        seed: seed of the sampler and of the hold-out choice.
        scans_dir: folder of scan CSVs (None: the bundled scans).
        holdout: number of whole scans to hold out (chosen with ``seed``), or their names.
        seeds: runs per scenario for stochastic aligners (seeds 0..n-1).
        objectives: ``("score",)`` or ``("success", "time")``.
        pruner: one of :data:`PRUNERS` (single objective only).
        compute: how compute time enters alignment time (see :func:`tuner.regimes.time_trace`).
        report_every: scenarios between intermediate reports to the pruner.
        score_bounds_au: ``(low, high)`` of the score; default per regime.
        heartbeat_s: RDB heartbeat interval (s); a trial silent for twice this is
            stale. Default :func:`default_heartbeat_s`.
        physics: piezo physics of the simulated card: ``ideal`` (the paper's),
            ``realistic`` or a YAML file (:func:`tuner.sim.physics.load_physics`).
    """

    algorithm: str
    regime: str
    storage: str
    study_name: str | None = None
    sampler: str = "tpe"
    seed: int = 0
    scans_dir: Path | None = None
    holdout: int | tuple[str, ...] = 2
    seeds: int = 1
    objectives: tuple[str, ...] = ("score",)
    pruner: str = "median"
    compute: ComputeMode = "measured"
    report_every: int = 9
    score_bounds_au: tuple[float, float] | None = None
    heartbeat_s: int = field(default_factory=default_heartbeat_s)
    physics: str = "ideal"

    @property
    def name(self) -> str:
        return self.study_name or f"{self.algorithm}-{self.regime}"

    @property
    def bounds_au(self) -> tuple[float, float]:
        return self.score_bounds_au or DEFAULT_SCORE_BOUNDS_AU[self.regime]

    def validate(self) -> None:
        """Raise a one-line error for the first bad value."""
        from algorithms import REGISTRY

        REGISTRY[self.algorithm]
        get_regime(self.regime)
        _check_choice("sampler", self.sampler, SAMPLERS)
        _check_choice("pruner", self.pruner, PRUNERS)
        if tuple(self.objectives) not in OBJECTIVES:
            raise StudyError(
                f"objectives {','.join(self.objectives)!r} are not supported; "
                "expected 'score' or 'success,time'"
            )
        if self.seeds < 1:
            raise StudyError(f"seeds={self.seeds}; expected an integer >= 1")
        if self.heartbeat_s < 1:
            raise StudyError(f"heartbeat_s={self.heartbeat_s}; expected an integer >= 1")
        load_physics(self.physics)  # PhysicsConfigError names the value


# --- scenarios ----------------------------------------------------------------


@dataclass(frozen=True)
class Split:
    """Training and held-out scenarios, split by whole scans."""

    train: list[Scenario]
    heldout: list[Scenario]

    @property
    def train_datasets(self) -> list[str]:
        return sorted({s.dataset for s in self.train})

    @property
    def heldout_datasets(self) -> list[str]:
        return sorted({s.dataset for s in self.heldout})


def split_scenarios(
    scenarios: Sequence[Scenario], holdout: int | Sequence[str], seed: int
) -> Split:
    """Hold out whole scans: ``holdout`` of them chosen with ``seed``, or by name."""
    datasets = sorted({s.dataset for s in scenarios})
    if isinstance(holdout, int):
        if not 0 <= holdout < len(datasets):
            raise StudyError(
                f"holdout={holdout} scans; expected 0 to {len(datasets) - 1} "
                f"(the suite has {len(datasets)})"
            )
        chosen = set(np.random.default_rng(seed).choice(datasets, holdout, replace=False))
    else:
        chosen = set(holdout)
        unknown = chosen - set(datasets)
        if unknown:
            raise StudyError(
                f"holdout scans {sorted(unknown)} are not in the suite; expected some of {datasets}"
            )
        if chosen == set(datasets):
            raise StudyError("holdout leaves no scan to train on; hold out fewer")
    train = [s for s in scenarios if s.dataset not in chosen]
    heldout = [s for s in scenarios if s.dataset in chosen]
    return Split(train=train, heldout=heldout)


def training_order(scenarios: Sequence[Scenario], seed: int) -> list[Scenario]:
    """A fixed shuffle, so each intermediate report covers a mix of scans."""
    order = np.random.default_rng(seed).permutation(len(scenarios))
    return [scenarios[i] for i in order]


# --- metrics ------------------------------------------------------------------


def trial_metrics(rows: pd.DataFrame, bounds_au: tuple[float, float]) -> dict[str, float]:
    """Score and summary metrics of one trial's runs under one regime."""
    solved = rows["success"].to_numpy(bool) & (rows["error"] == "").to_numpy()
    low, high = success_interval(solved) if len(rows) else (math.nan, math.nan)
    ok = rows[rows["error"] == ""]
    return {
        "score": score_runs(rows["time_au"].to_numpy(float), solved, *bounds_au),
        "success_rate": float(solved.mean()) if len(rows) else math.nan,
        "success_low": low,
        "success_high": high,
        "mean_time_s": float(ok["time_s"].mean()),
        "median_time_s": float(ok["time_s"].median()),
        "mean_time_au": float(ok["time_au"].mean()),
        "median_time_au": float(ok["time_au"].median()),
        "mean_steps": float(ok["steps"].mean()),
        "mean_accuracy": float(ok["accuracy"].mean()),
        "n_errors": int((rows["error"] != "").sum()),
    }


# --- the objective --------------------------------------------------------------


@dataclass
class Objective:
    """The trial function: suggest, run on training scenarios, report, score.

    Attributes:
        config: the study's settings.
        split: training and held-out scenarios.
        tracker: MLflow logger (None: no tracking).
        parent_run_id: the invocation's MLflow parent run.
    """

    config: StudyConfig
    split: Split
    tracker: Any = None
    parent_run_id: str | None = None

    def __post_init__(self) -> None:
        self._settings = EvaluationSettings(regimes=(self.config.regime,),
                                            compute=self.config.compute,
                                            physics=load_physics(self.config.physics))
        self._regimes = [get_regime(self.config.regime)]
        self._train = training_order(self.split.train, self.config.seed)
        self._provenance: dict[str, str] = {}
        if self.tracker is not None:
            from tuner.tracking import provenance

            self._provenance = provenance()  # git runs once per worker, not per trial

    def __call__(self, trial: optuna.Trial) -> float | tuple[float, float]:
        from search_spaces import suggest

        params = suggest(self.config.algorithm, trial)
        aligner = make_aligner(self.config.algorithm, params.model_dump())
        trial.set_user_attr("aligner_params", params.model_dump(mode="json"))
        if "paper_default" not in trial.user_attrs:  # trial 0 is enqueued with it set
            trial.set_user_attr("paper_default", False)
        state = "FAIL"
        done: list[dict[str, Any]] = []  # filled as scenarios finish: a pruned trial keeps them
        try:
            rows = self._run_training(trial, aligner, done)
            metrics = trial_metrics(rows, self.config.bounds_au)
            metrics.update(self._heldout_metrics(aligner))
            for key, value in metrics.items():
                trial.set_user_attr("train_score" if key == "score" else key, _jsonable(value))
            state = "COMPLETE"
            return self._objective_values(metrics)
        except optuna.TrialPruned:
            state = "PRUNED"
            raise
        finally:
            self._log(trial, pd.DataFrame(done), state, params.model_dump(mode="json"))

    def _run_training(self, trial: optuna.Trial, aligner: Any,
                      rows: list[dict[str, Any]]) -> pd.DataFrame:
        """Run the training scenarios in order, appending to ``rows``; report and prune."""
        seeds = range(self.config.seeds) if aligner.stochastic else range(1)
        single = len(self.config.objectives) == 1
        for index, scenario in enumerate(self._train, start=1):
            for seed in seeds:
                rows += run_one(aligner, scenario, seed, self._settings, self._regimes).rows
            if single and index % self.config.report_every == 0 and index < len(self._train):
                partial = pd.DataFrame(rows)
                solved = partial["success"].to_numpy(bool)
                trial.report(score_runs(partial["time_au"].to_numpy(float), solved,
                                        *self.config.bounds_au), step=index)
                if trial.should_prune():
                    raise optuna.TrialPruned(f"pruned after {index} scenarios")
        return pd.DataFrame(rows)

    def _heldout_metrics(self, aligner: Any) -> dict[str, float]:
        if not self.split.heldout:
            return {"heldout_score": None, "heldout_success_rate": None,
                    "heldout_median_time_s": None}
        seeds = range(self.config.seeds) if aligner.stochastic else range(1)
        rows = [
            row
            for scenario in self.split.heldout
            for seed in seeds
            for row in run_one(aligner, scenario, seed, self._settings, self._regimes).rows
        ]
        metrics = trial_metrics(pd.DataFrame(rows), self.config.bounds_au)
        return {
            "heldout_score": metrics["score"],
            "heldout_success_rate": metrics["success_rate"],
            "heldout_median_time_s": metrics["median_time_s"],
        }

    def _objective_values(self, metrics: dict[str, float]) -> float | tuple[float, float]:
        if tuple(self.config.objectives) == ("score",):
            return metrics["score"]
        return metrics["success_rate"], metrics["median_time_s"]

    def _log(self, trial: optuna.Trial, rows: pd.DataFrame, state: str,
             params: dict[str, Any]) -> None:
        if self.tracker is None or self.parent_run_id is None:
            return
        metrics = {
            key: value for key, value in trial.user_attrs.items()
            if isinstance(value, (int, float)) and not isinstance(value, bool)
        }
        if "train_score" in metrics:
            metrics["objective"] = metrics["train_score"]
        run_id = self.tracker.log_trial_run(
            self.parent_run_id, trial.number, params, metrics, self._tags(trial, state), state,
            results=rows if len(rows) else None,
        )
        trial.set_user_attr("mlflow_run_id", run_id)

    def log_stale(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        """Record a trial whose worker died (failed by the heartbeat) as a failed MLflow run.

        Optuna calls this, as the storage's ``heartbeat_stale_trial_callback``,
        in the one process that failed the trial; the run goes under that
        process's parent run, tagged ``aligntune.failure``.
        """
        if self.tracker is None or self.parent_run_id is None:
            return
        from tuner.tracking import FAILURE_TAG, TrackingError

        tags = {**self._tags(trial, "FAIL"), FAILURE_TAG: STALE_FAILURE}
        params = trial.user_attrs.get("aligner_params", trial.params)
        try:
            self.tracker.log_trial_run(self.parent_run_id, trial.number, params, {}, tags, "FAIL")
        except TrackingError as exc:  # the trial is FAIL already; do not stop the study for it
            warnings.warn(f"trial {trial.number} failed by the heartbeat has no MLflow run: {exc}",
                          stacklevel=2)

    def _tags(self, trial: optuna.Trial | optuna.trial.FrozenTrial, state: str) -> dict[str, str]:
        return {
            "aligntune.kind": "trial",
            "aligntune.trial_number": str(trial.number),
            "aligntune.paper_default": str(bool(trial.user_attrs.get("paper_default"))).lower(),
            "aligntune.algorithm": self.config.algorithm,
            "aligntune.regime": self.config.regime,
            "aligntune.study": self.config.name,
            "aligntune.sampler": self.config.sampler,
            "aligntune.state": state,
            **self._provenance,
        }


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def study_attrs(config: StudyConfig, split: Split, tracking_uri: str | None) -> dict[str, Any]:
    """The study's user attributes (see the module docstring)."""
    from dataclasses import asdict

    from tuner.tracking import mask_uri, provenance

    regime = get_regime(config.regime)
    return {
        "algorithm": config.algorithm,
        "regime": config.regime,
        "objectives": list(config.objectives),
        "holdout_datasets": split.heldout_datasets,
        "train_datasets": split.train_datasets,
        "scans_dir": str(config.scans_dir) if config.scans_dir else None,
        "seeds": config.seeds,
        "compute": config.compute,
        "regime_constants": {**asdict(regime), "seconds_per_au": SECONDS_PER_AU},
        "score_bounds_au": list(config.bounds_au),
        "aligntune_version": provenance()["aligntune.version"],
        "mlflow_experiment": config.name,
        "tracking_uri": mask_uri(tracking_uri) if tracking_uri else None,
        "physics": load_physics(config.physics).model_dump(mode="json"),
    }


def create_or_load(
    config: StudyConfig, split: Split, tracking_uri: str | None
) -> optuna.Study:
    """Open the study, creating it (with trial 0 = paper defaults) when new.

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
        return study
    try:
        _initialise(study, config, split, tracking_uri)
    except BaseException:  # e.g. Ctrl-C: leave no half-made study behind
        with contextlib.suppress(Exception):
            optuna.delete_study(study_name=config.name, storage=storage)
        raise
    return study


def _initialise(study: optuna.Study, config: StudyConfig, split: Split,
                tracking_uri: str | None) -> None:
    """Enqueue the paper-default trial 0, then the attributes, the marker last."""
    from search_spaces import paper_default_params

    study.enqueue_trial(paper_default_params(config.algorithm),
                        user_attrs={"paper_default": True})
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
                f"study {config.name!r} in {_masked(config.storage)!r} has no aligntune "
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
    }
    for key, expected in expected_attrs.items():
        if attrs.get(key, expected) != expected:
            raise StudyError(
                f"study {config.name!r} in {_masked(config.storage)!r} was made for {key}="
                f"{attrs[key]!r}, not {expected!r}; resume it with the same settings or "
                "pick another --study-name"
            )


def _masked(url: str) -> str:
    from tuner.uris import mask_uri

    return mask_uri(url)


def resumed_split(study: optuna.Study, scenarios: Sequence[Scenario]) -> Split:
    """The split the study was created with (resumes keep their hold-out)."""
    heldout = study.user_attrs.get("holdout_datasets", [])
    return split_scenarios(scenarios, tuple(heldout), seed=0) if heldout else Split(
        list(scenarios), []
    )


def load_scenarios(config: StudyConfig) -> list[Scenario]:
    """The suite the study tunes on."""
    scenarios = build_suite(config.scans_dir)
    if not scenarios:
        raise ConfigError(f"no scenarios in {config.scans_dir}")
    return scenarios
