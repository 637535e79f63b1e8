"""Run a study: in this process or in N worker processes on one storage.

:func:`run_study` is what ``aligntune tune`` calls. It validates everything
before writing anything (an unknown aligner, an unreachable storage or
tracking server fails with one line and leaves no study or run behind), opens
or creates the study, starts the MLflow parent run, runs ``n_trials`` new
trials (split over ``n_workers`` processes), and closes the parent run with
the best trial, the tuned-vs-paper data profile, the best trial's per-scenario
results and Optuna's history and importance plots.
"""

from __future__ import annotations

import logging
import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import optuna
import pandas as pd

from tuner.errors import StudyError, TrackingError
from tuner.eval.regimes import regime_label, regime_params
from tuner.optimize.config import Split, StudyConfig, load_scenarios
from tuner.optimize.objective import Objective
from tuner.optimize.optuna_rdb import rdb_backend
from tuner.optimize.samplers import make_pruner, make_sampler, process_seed
from tuner.optimize.storage import check_storage, open_storage, parse_storage_url
from tuner.optimize.study import (
    best_trial,
    discard_unstarted,
    open_study,
    paper_default_trial,
    resumed_split,
)
from tuner.optimize.wafer_objective import make_objective
from tuner.tracking import tags as T
from tuner.tracking.names import objective_metric_names
from tuner.tracking.uris import check_tracking_uri, resolve_tracking_uri

logger = logging.getLogger(__name__)

#: ``--n-workers auto`` starts a worker per this many trials at most (a spawned worker
#: imports the stack again: a few seconds it must win back).
MIN_TRIALS_PER_WORKER = 5


def available_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def resolve_workers(n_workers: int | str, n_trials: int, cores: int | None = None) -> int:
    """Worker processes for ``n_workers`` (an int, or ``"auto"``) and ``n_trials`` trials.

    ``auto``: one per core, at most one per :data:`MIN_TRIALS_PER_WORKER` trials, at
    least one. Every storage ``run_study`` accepts is shared by processes (SQLite,
    journal files, database servers; in-memory SQLite is refused), so ``auto`` never
    has to fall back for the storage's sake. Several workers seed their samplers
    per process: a fresh study is reproducible with one worker only.
    """
    if n_workers != "auto":
        return int(n_workers)
    cores = available_cores() if cores is None else cores
    return max(1, min(cores, n_trials // MIN_TRIALS_PER_WORKER))


@dataclass
class StudyOutcome:
    """What one invocation did, for the CLI's report."""

    study: optuna.Study
    parent_run_id: str | None
    n_new_trials: int
    wall_s: float

    def trials(self, state: optuna.trial.TrialState) -> list[optuna.trial.FrozenTrial]:
        return self.study.get_trials(deepcopy=False, states=(state,))


def run_study(
    config: StudyConfig,
    n_trials: int,
    n_workers: int = 1,
    tracking_uri: str | None = None,
    tracking: bool = True,
    progress: Callable[[int, int], None] | None = None,
    timeout_s: float | None = None,
) -> StudyOutcome:
    """Add ``n_trials`` trials to the study of ``config``.

    Args:
        config: the study's settings.
        n_trials: new trials to run in this invocation (over all workers).
        n_workers: worker processes (1: this process).
        tracking_uri: MLflow tracking URI (None: ``sqlite:///runs/mlflow.db``).
        tracking: False disables MLflow logging.
        progress: called with (trials finished, trials asked) as they finish.
        timeout_s: stop starting trials after this many seconds (Optuna's ``timeout``,
            in each worker; None: run all ``n_trials``).

    Raises:
        StudyError: bad settings, storage or tracking.
        KeyboardInterrupt: after marking the running trial failed and closing
            the parent run; the same command resumes.
    """
    from tuner.tracking.tracker import Tracker

    if n_trials < 1 or n_workers < 1:
        raise StudyError(f"trials={n_trials}, workers={n_workers}; expected integers >= 1")
    # Check everything before writing anything: bad input leaves no study, no run.
    config.validate()
    scenarios = load_scenarios(config)
    fresh_split = config.fresh_split(scenarios)
    if tracking:
        tracking_uri = resolve_tracking_uri(tracking_uri)
        check_tracking_uri(tracking_uri)
    check_storage(config.storage)
    tracker = Tracker(tracking_uri, config.name) if tracking else None
    if tracker is not None:  # open the store before the study: a refusal leaves no study
        _ = tracker.experiment_id
        _close_abandoned_parent_runs(tracker)
    study, created = open_study(config, fresh_split, tracking_uri)
    try:
        split, parent_run_id = _start(study, config, scenarios, tracker, n_trials, n_workers)
    except BaseException:
        if created:
            discard_unstarted(study, config)  # no WAITING trial 0 left behind
        raise
    started = time.perf_counter()
    done = [0] * n_workers  # trials finished by this invocation, per worker
    status = "FINISHED"
    try:
        if n_workers == 1:
            objective = make_objective(config, split, tracker, parent_run_id)
            record_stale_trials(study, objective)
            callback = _counting_callback(done, 0, progress, n_trials)
            study.optimize(objective, n_trials=n_trials, timeout=timeout_s,
                           callbacks=[callback], catch=())
        else:
            _run_workers(config, n_trials, n_workers, tracking_uri if tracking else None,
                         parent_run_id, done, progress, timeout_s)
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    except Exception:
        status = "FAILED"  # e.g. a worker died: the parent run says so
        raise
    finally:
        wall_s = time.perf_counter() - started
        if tracker is not None and parent_run_id is not None:
            _close_parent(tracker, parent_run_id, study, split, config, status)
    return StudyOutcome(study, parent_run_id, sum(done), wall_s)


def _start(study: optuna.Study, config: StudyConfig, scenarios: Any, tracker: Any,
           n_trials: int, n_workers: int) -> tuple[Split, str | None]:
    """Name the metrics, read the split and start the parent run: (split, run id or None)."""
    name_metrics(study, config.objectives)
    split = resumed_split(study, scenarios)  # a resumed study keeps its own hold-out
    parent_run_id = None
    if tracker is not None:
        parent_run_id = tracker.start_parent_run(
            run_name=f"tune-{datetime.now(timezone.utc).strftime('%Y%m%d-%H%M%S')}",
            tags={
                T.KIND: "study",
                T.ALGORITHM: config.algorithm,
                T.REGIME: regime_label(config.regime),
                T.STUDY: config.name,
                T.SAMPLER: config.sampler,
                T.STORAGE: parse_storage_url(parse_storage_url(config.storage).absolute()).masked,
            },
            params={
                "n_trials": n_trials, "n_workers": n_workers, "sampler": config.sampler,
                "pruner": config.pruner, "sampler_seed": config.seed,
                "seeds_per_scenario": config.seeds,
                "objectives": ",".join(config.objectives),  # as given to --objectives
                "compute": config.compute, "physics": config.physics,
                "holdout_datasets": ",".join(split.heldout_datasets),
                "holdout_families": ",".join(split.heldout_families),
                "failure_cost_s": config.failure_cost_s,
                "escape_cost_s": config.escape_cost_s,
                "noise": ",".join(f"{v:g}" for v in config.noise),
                "min_success": config.min_success if config.min_success is not None else "none",
                **config.speed.as_params(),
                "train_datasets": ",".join(split.train_datasets),
                **_wafer_params(config), **regime_params([config.regime]),
            },
        )
    return split, parent_run_id


def _wafer_params(config: StudyConfig) -> dict[str, Any]:
    """The parent run's params of a wafer study (``wafer_*``; empty otherwise)."""
    settings = config.wafer_settings()
    return {f"wafer_{key}": value for key, value in settings.items()} if settings else {}


def name_metrics(study: optuna.Study, objectives: tuple[str, ...] | list[str]) -> None:
    """Name the study's objective(s) for Optuna's plots and optuna-dashboard.

    The names come from :func:`tuner.tracking.names.objective_metric_names`
    (``train_score``; ``success_rate``, ``median_time_s``): the same names as the
    MLflow metrics and the trial user attrs. Idempotent, so a resumed study
    written before names were set gets them too.
    """
    names = objective_metric_names(objectives)
    if study.metric_names == names:
        return
    with warnings.catch_warnings():  # experimental since Optuna 3.2
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        study.set_metric_names(names)


def drop_interrupt_tracebacks() -> None:
    """Keep Optuna from logging a Ctrl-C'd trial's traceback (the CLI says it in one line).

    Optuna logs a trial that raised ``KeyboardInterrupt`` as failed, with the
    whole traceback, before re-raising it. The filter sits on Optuna's handlers,
    which every ``optuna.*`` logger propagates to.
    """
    import logging

    def no_interrupt(record: logging.LogRecord) -> bool:
        return not (record.exc_info and isinstance(record.exc_info[1], KeyboardInterrupt))

    for handler in logging.getLogger("optuna").handlers:
        if no_interrupt not in handler.filters and not any(
                getattr(f, "__name__", "") == "no_interrupt" for f in handler.filters):
            handler.addFilter(no_interrupt)


def _close_abandoned_parent_runs(tracker: Any) -> None:
    """End the parent runs of this study's dead invocations; a tracking error only warns."""
    try:
        tracker.close_abandoned_parent_runs()
    except TrackingError as exc:
        logger.warning("could not close abandoned parent runs: %s", exc)


def record_stale_trials(study: optuna.Study, objective: Objective) -> None:
    """Have the storage log each trial this process fails by the heartbeat to MLflow.

    Optuna fails stale trials (their worker died) at the start of each new
    trial and calls the storage's ``heartbeat_stale_trial_callback`` for those
    it failed itself; here that is :meth:`Objective.log_stale`, so a killed
    worker's trial gets its failed MLflow run too. Journal storages have no
    heartbeat and are left alone.
    """
    backend = rdb_backend(study)
    if backend is not None:
        backend.heartbeat_stale_trial_callback = objective.log_stale


def _counting_callback(done: Any, slot: int, progress: Callable[[int, int], None] | None,
                       asked: int) -> Callable[[optuna.Study, optuna.trial.FrozenTrial], None]:
    """Counts this process's finished trials in ``done[slot]`` (other invocations' are not)."""
    def callback(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        done[slot] += 1
        if progress:
            progress(min(sum(done), asked), asked)

    return callback




def _worker_main(config: StudyConfig, n_trials: int, worker_index: int,
                 tracking_uri: str | None, parent_run_id: str | None, done: Any,
                 verbosity: int = optuna.logging.WARNING, parent_pid: int | None = None,
                 log_level: str | None = None, timeout_s: float | None = None) -> None:
    """One worker process: load the study and run its share of trials.

    ``done`` is a lock-free shared array; this worker writes only
    ``done[worker_index]``, so a worker killed at any point cannot block the parent.
    ``verbosity`` is the parent's Optuna log level and ``log_level`` its aligntune
    one (:func:`tuner.logs.inherited_level`; spawned processes start afresh).
    """
    import signal

    from tuner.eval.lifeline import die_with_parent
    from tuner.logs import inherit_logging

    die_with_parent(parent_pid)  # a SIGKILLed parent leaves no worker computing
    inherit_logging(log_level)
    logger.info("worker %d (pid %d): %d trials of study %r", worker_index, os.getpid(),
                n_trials, config.name)
    import torch

    from tuner.tracking.tracker import Tracker

    torch.set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    signal.signal(signal.SIGTERM, _interrupt)  # the parent's Ctrl-C: fail the running trial
    drop_interrupt_tracebacks()
    optuna.logging.set_verbosity(verbosity)
    multi = len(config.objectives) > 1
    study = optuna.load_study(
        study_name=config.name,
        storage=open_storage(config.storage, config.heartbeat_s),
        sampler=make_sampler(config.sampler, process_seed(config.seed, 1 + worker_index), multi),
        pruner=make_pruner("none" if multi else config.pruner),
    )
    split = resumed_split(study, load_scenarios(config))
    tracker = Tracker(tracking_uri, config.name) if tracking_uri else None
    objective = make_objective(config, split, tracker, parent_run_id)
    record_stale_trials(study, objective)
    try:
        study.optimize(objective, n_trials=n_trials, timeout=timeout_s,
                       callbacks=[_counting_callback(done, worker_index, None, n_trials)],
                       catch=())
    except KeyboardInterrupt:  # SIGTERM from the parent: Optuna failed the running trial
        return


def _interrupt(signum: int, frame: Any) -> None:
    """SIGTERM in a worker: raise KeyboardInterrupt, so Optuna fails the running trial."""
    raise KeyboardInterrupt


def _run_workers(config: StudyConfig, n_trials: int, n_workers: int, tracking_uri: str | None,
                 parent_run_id: str | None, done: list[int],
                 progress: Callable[[int, int], None] | None,
                 timeout_s: float | None = None) -> None:
    """Run ``n_trials`` over ``n_workers`` spawned processes; ``done`` gets their counts.

    Raises:
        StudyError: a worker exited non-zero or was killed (named with its exit code).
    """
    from tuner.logs import inherited_level

    shares = [n_trials // n_workers + (i < n_trials % n_workers) for i in range(n_workers)]
    context = get_context("spawn")
    shared = context.Array("i", n_workers, lock=False)
    workers = [
        context.Process(target=_worker_main, daemon=False, name=f"aligntune-worker-{i}",
                        args=(config, share, i, tracking_uri, parent_run_id, shared,
                              optuna.logging.get_verbosity(), os.getpid(), inherited_level(),
                              timeout_s))
        for i, share in enumerate(shares) if share
    ]
    for worker in workers:
        worker.start()
        logger.info("%s started (pid %s)", worker.name, worker.pid)
    try:
        while any(w.is_alive() for w in workers):
            time.sleep(0.5)
            done[:] = shared[:]
            if progress:
                progress(min(sum(done), n_trials), n_trials)
    except KeyboardInterrupt:
        for worker in workers:
            worker.terminate()  # SIGTERM: optuna marks nothing; the heartbeat does
        for worker in workers:
            worker.join()
        raise
    finally:
        done[:] = shared[:]
    for worker in workers:
        logger.info("%s ended: %s", worker.name, _exit_text(worker.exitcode))
    failed = [w for w in workers if w.exitcode != 0]
    if failed:
        codes = ", ".join(f"{w.name} {_exit_text(w.exitcode)}" for w in failed)
        raise StudyError(
            f"{len(failed)} of {len(workers)} worker(s) failed ({codes}); completed trials "
            "are kept, the same command resumes"
        )


def _exit_text(code: int | None) -> str:
    """``exit 1`` or, for a worker killed by a signal, ``exit -9 (SIGKILL)``."""
    import signal

    if code is not None and code < 0:
        try:
            return f"exit {code} ({signal.Signals(-code).name})"
        except ValueError:
            pass
    return f"exit {code}"




def _close_parent(tracker: Any, run_id: str, study: optuna.Study, split: Split,
                  config: StudyConfig, status: str) -> None:
    import tempfile

    best = best_trial(study)
    default = paper_default_trial(study)
    metrics: dict[str, float] = {}
    tags: dict[str, str] = {}
    artifacts: list[Path] = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if best is not None:
            tags[T.BEST_TRIAL] = str(best.number)
            tags[T.BEST_RUN_ID] = str(best.user_attrs.get("mlflow_run_id", ""))
            for key in ("train_score", "heldout_score", "success_rate", "median_time_s",
                        "mean_steps", "expected_s_per_die", "heldout_expected_s_per_die",
                        "expected_s_per_wafer", "heldout_expected_s_per_wafer"):
                value = best.user_attrs.get(key)
                if isinstance(value, (int, float)) and math.isfinite(value):
                    metrics[f"best_{key}"] = float(value)
            if config.problems.scenario_runs:  # not the die rows of wafers
                artifacts += _profile_artifacts(tracker, best, default, folder)
        if default is not None and isinstance(default.user_attrs.get("train_score"), float):
            metrics["paper_default_train_score"] = default.user_attrs["train_score"]
        for key in ("expected_s_per_wafer", "heldout_expected_s_per_wafer"):
            value = default.user_attrs.get(key) if default is not None else None
            if isinstance(value, float) and math.isfinite(value):
                metrics[f"paper_default_{key}"] = value
        artifacts += _optuna_plots(study, folder)
        tracker.finish_parent_run(run_id, metrics=metrics, tags=tags, artifacts=artifacts,
                                  status=status)


def _profile_artifacts(tracker: Any, best: optuna.trial.FrozenTrial,
                       default: optuna.trial.FrozenTrial | None, folder: Path) -> list[Path]:
    from tuner.report.plots import plot_data_profiles

    frames = []
    for trial, label in ((best, f"tuned (trial {best.number})"), (default, "paper default")):
        run_id = trial.user_attrs.get("mlflow_run_id") if trial is not None else None
        if not run_id:
            continue
        frame = tracker.trial_results(run_id)
        if trial is best:
            best_csv = folder / "best_trial_results.csv"
            frame.to_csv(best_csv, index=False)
        frames.append(frame.assign(algorithm=label))
    if not frames:
        return []
    profile = plot_data_profiles(pd.concat(frames, ignore_index=True),
                                 folder / "data_profile_best_vs_paper.png",
                                 title="Training scenarios: tuned vs paper default")
    return [p for p in (folder / "best_trial_results.csv", Path(profile)) if p.exists()]


def _optuna_plots(study: optuna.Study, folder: Path) -> list[Path]:
    """Optuna's history and importance plots; skipped when Optuna cannot draw them."""
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    out = []
    complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    names = study.metric_names or ["objective"]
    plots: dict[str, Callable[[optuna.Study], Any]] = {  # the objective named on the y axis
        "optimization_history.png": lambda s: ovm.plot_optimization_history(
            s, target_name=names[0])}
    if len(complete) >= 2 and len(study.directions) == 1:
        plots["param_importances.png"] = ovm.plot_param_importances
    for name, plot in plots.items():
        if len(study.directions) > 1:
            break
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                axes = plot(study)
            if name == "optimization_history.png":
                axes.set_title(f"Optimization history: {names[0]} "
                               f"({study.direction.name.lower()}d)")
            figure = axes.figure if hasattr(axes, "figure") else axes.flat[0].figure
            figure.savefig(folder / name, dpi=110, bbox_inches="tight")
            plt.close(figure)
            out.append(folder / name)
        except (ValueError, RuntimeError, ZeroDivisionError):
            continue  # e.g. importances of a study whose params never varied
    return out
