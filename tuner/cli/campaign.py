"""``aligntune tune-all`` as a campaign: many studies, one time budget each, resumable as a whole.

A campaign is a list of studies (aligners x regimes) run one after the other,
each until it holds ``--trials`` finished (complete or pruned) trials or has
spent ``--timeout-s`` seconds over all invocations. After each study the
campaign writes its summary file atomically (JSON, plus the same table in
markdown beside it): per study its state, trials, seconds spent, the paper
default's and the best trial's expected s/die (train and held-out) and the
export gate's verdict on the best trial (:func:`tuner.optimize.gate.run_gate`).
Re-running the same command skips the finished studies and resumes the others
with what is left of their trials and time. Progress is logged (one line per
finished trial, at most every :data:`PROGRESS_EVERY_S` seconds, with the time
left estimated from the seconds per trial measured so far).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

logger = logging.getLogger("tuner.campaign")

#: Seconds between two progress lines (a line per trial when trials are slower).
PROGRESS_EVERY_S = 10.0
#: Summary file format.
SUMMARY_VERSION = 1
#: The summary table's columns.
COLUMNS = ("study", "state", "trials", "wall_s", "default_s_per_die", "best_trial",
           "best_s_per_die", "heldout_default_s_per_die", "heldout_best_s_per_die", "gate")


@dataclass
class StudyEntry:
    """One study of the campaign, as the summary file records it.

    Attributes:
        study: the study's name; state: ``pending``, ``running`` or ``done``.
        trials: finished trials in the storage; wall_s: seconds spent over all runs.
        stopped: why a done study stopped (``trials`` or ``timeout``).
        default_s_per_die, best_s_per_die: training expected s/die (NaN: none).
        heldout_default_s_per_die, heldout_best_s_per_die: the same on the held-out scans.
        best_trial: the best trial's number (-1: none); gate: the gate's verdict on it.
        gate_difference_s: tuned minus paper default, s/die, on the gate's scenarios.
    """

    study: str
    state: str = "pending"
    trials: int = 0
    wall_s: float = 0.0
    stopped: str = ""
    default_s_per_die: float = math.nan
    best_trial: int = -1
    best_s_per_die: float = math.nan
    heldout_default_s_per_die: float = math.nan
    heldout_best_s_per_die: float = math.nan
    gate: str = "-"
    gate_difference_s: float = math.nan


def read_summary(path: Path) -> dict[str, StudyEntry]:
    """The entries of an existing summary file (empty when there is none)."""
    if not path.is_file():
        return {}
    data = json.loads(path.read_text())
    return {row["study"]: StudyEntry(**{k: _number(v) for k, v in row.items()})
            for row in data.get("studies", [])}


def _number(value: Any) -> Any:
    return math.nan if value is None else value


def write_summary(path: Path, entries: list[StudyEntry], settings: dict[str, Any]) -> None:
    """The summary as JSON at ``path`` and markdown beside it, both written atomically."""
    from algorithms.files import atomic_write_text

    def plain(value: Any) -> Any:
        return None if isinstance(value, float) and not math.isfinite(value) else value

    rows = [{k: plain(v) for k, v in asdict(e).items()} for e in entries]
    payload = {"version": SUMMARY_VERSION, **settings, "studies": rows}
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(payload, indent=2) + "\n")
    atomic_write_text(path.with_suffix(".md"), summary_table(entries) + "\n")


def _fmt(value: Any, spec: str = ".2f") -> str:
    if isinstance(value, float):
        return format(value, spec) if math.isfinite(value) else "-"
    return str(value)


def summary_table(entries: list[StudyEntry]) -> str:
    """The campaign's markdown table: best vs paper default per study, and the gate."""
    lines = ["| study | state | trials | wall s | paper default s/die | best trial | best s/die "
             "| held-out default s/die | held-out best s/die | gate (best - default s/die) |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for e in entries:
        state = f"{e.state} ({e.stopped})" if e.stopped else e.state
        gate = e.gate if not math.isfinite(e.gate_difference_s) else (
            f"{e.gate} ({e.gate_difference_s:+.2f})")
        best = str(e.best_trial) if e.best_trial >= 0 else "-"
        lines.append(
            f"| {e.study} | {state} | {e.trials} | {e.wall_s:.0f} | {_fmt(e.default_s_per_die)} "
            f"| {best} | {_fmt(e.best_s_per_die)} | {_fmt(e.heldout_default_s_per_die)} "
            f"| {_fmt(e.heldout_best_s_per_die)} | {gate} |")
    return "\n".join(lines)


def finished_trials(study: Any) -> int:
    """Complete and pruned trials (what counts towards a study's ``--trials``)."""
    import optuna

    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    return len(study.get_trials(deepcopy=False, states=states))


class Progress:
    """Logs the campaign's progress and an estimate of the time left.

    The estimate: each unfinished study needs its remaining trials at the seconds
    per trial measured so far in this campaign, earlier runs of it included (the
    current study's own rate once it has one), capped by its remaining time budget.
    """

    def __init__(self, entries: list[StudyEntry], target: int, timeout_s: float | None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.entries, self.target, self.timeout_s = entries, target, timeout_s
        self._clock = clock
        self._last = -math.inf

    def left_s(self, current: StudyEntry, current_done: int, current_s: float) -> float:
        """Estimated seconds until the campaign ends (NaN before any trial is timed)."""
        trials = sum(e.trials for e in self.entries) + current_done
        if trials == 0:
            return math.nan
        rate = (sum(e.wall_s for e in self.entries) + current_s) / trials
        own = current_s / current_done if current_done else rate
        total = 0.0
        for entry in self.entries:
            if entry.state == "done":
                continue
            if entry is current:
                need = (self.target - entry.trials - current_done) * own
                budget = self._budget(entry) - current_s
            else:
                need = (self.target - entry.trials) * rate
                budget = self._budget(entry)
            total += max(0.0, min(need, budget))
        return total

    def _budget(self, entry: StudyEntry) -> float:
        return math.inf if self.timeout_s is None else max(0.0, self.timeout_s - entry.wall_s)

    def trial(self, current: StudyEntry, current_done: int, current_s: float,
              force: bool = False) -> None:
        """One trial of ``current`` finished; log at most every :data:`PROGRESS_EVERY_S`."""
        now = self._clock()
        if not force and now - self._last < PROGRESS_EVERY_S:
            return
        self._last = now
        index = self.entries.index(current) + 1
        left = self.left_s(current, current_done, current_s)
        logger.info("study %d/%d %s: trial %d/%d, %.0f s in this study; campaign: %s left",
                       index, len(self.entries), current.study, current.trials + current_done,
                       self.target, current.wall_s + current_s, _duration(left))


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "unknown"
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min" if hours else f"{minutes} min {secs:02d} s"


def is_done(entry: StudyEntry, target: int, timeout_s: float | None) -> bool:
    """A study is done when it holds ``target`` finished trials or has spent its time."""
    spent = timeout_s is not None and entry.wall_s >= timeout_s
    return entry.trials >= target or (entry.state == "done" and spent)


def load_study_or_none(config: Any) -> Any:
    """The study of ``config`` if its storage holds it, else None (nothing is created)."""
    import optuna

    from tuner.optimize.storage import open_storage

    try:
        return optuna.load_study(study_name=config.name,
                                 storage=open_storage(config.storage, config.heartbeat_s))
    except KeyError:
        return None


def summarise(entry: StudyEntry, study: Any, gate: bool = True) -> None:
    """Fill ``entry``'s figures from its study: paper default, best trial and the gate on it."""
    from tuner.optimize.study import best_trial, paper_default_trial
    from tuner.optimize.trial_record import TrialRecord

    entry.trials = finished_trials(study)
    default, best = paper_default_trial(study), best_trial(study)
    if default is not None:
        record = TrialRecord.from_trial(default)
        entry.default_s_per_die = _float(record.metric("expected_s_per_die"))
        entry.heldout_default_s_per_die = _float(record.metric("heldout_expected_s_per_die"))
    if best is None:
        return
    record = TrialRecord.from_trial(best)
    entry.best_trial = best.number
    entry.best_s_per_die = _float(record.metric("expected_s_per_die"))
    entry.heldout_best_s_per_die = _float(record.metric("heldout_expected_s_per_die"))
    attrs = study.user_attrs
    if gate and attrs.get("holdout_datasets") and not attrs.get("wafer"):
        from tuner.optimize.gate import run_gate
        from tuner.optimize.trial_record import aligner_params

        result = run_gate(study, attrs["algorithm"], aligner_params(attrs["algorithm"], best))
        entry.gate = result.verdict
        entry.gate_difference_s = float(result.difference.difference_s_per_die)


def _float(value: Any) -> float:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else (
        math.nan)


@dataclass
class Campaign:
    """The studies of one ``tune-all`` and how each is run.

    Attributes:
        configs: one :class:`~tuner.optimize.config.StudyConfig` per study, in order.
        target: finished trials each study should hold.
        timeout_s: seconds each study may spend over all invocations (None: no limit).
        summary: the summary file (JSON; its markdown table beside it).
        run: runs one study: ``run(config, n_trials, timeout_s, progress)`` returning the study.
        gate: run the export gate on each study's best trial for the summary.
    """

    configs: list[Any]
    target: int
    timeout_s: float | None
    summary: Path
    run: Callable[..., Any]
    gate: bool = True

    def settings(self) -> dict[str, Any]:
        return {"trials": self.target, "timeout_s": self.timeout_s}

    def execute(self) -> list[StudyEntry]:
        """Run every unfinished study, writing the summary after each; return the entries."""
        previous = read_summary(self.summary)
        entries = [previous.get(c.name) or StudyEntry(c.name) for c in self.configs]
        progress = Progress(entries, self.target, self.timeout_s)
        for config, entry in zip(self.configs, entries):
            self._one(config, entry, progress, entries)
        return entries

    def _one(self, config: Any, entry: StudyEntry, progress: Progress,
             entries: list[StudyEntry]) -> None:
        study = load_study_or_none(config)
        entry.trials = finished_trials(study) if study is not None else 0
        if is_done(entry, self.target, self.timeout_s):
            logger.info("%s: done (%d trials, %.0f s), skipped", entry.study, entry.trials,
                        entry.wall_s)
            if entry.state != "done" and study is not None:
                entry.state, entry.stopped = "done", "trials"
                summarise(entry, study, self.gate)
                write_summary(self.summary, entries, self.settings())
            return
        budget = None if self.timeout_s is None else self.timeout_s - entry.wall_s
        entry.state = "running"
        write_summary(self.summary, entries, self.settings())
        started = time.monotonic()

        def on_trial(done: int, asked: int) -> None:
            progress.trial(entry, done, time.monotonic() - started)

        try:
            study = self.run(config, self.target - entry.trials, budget, on_trial)
        finally:
            entry.wall_s += time.monotonic() - started
            write_summary(self.summary, entries, self.settings())
        entry.trials = finished_trials(study)
        entry.state = "done"
        entry.stopped = "trials" if entry.trials >= self.target else "timeout"
        summarise(entry, study, self.gate)
        write_summary(self.summary, entries, self.settings())
        logger.info("%s: %s after %d trials, %.0f s", entry.study, entry.stopped, entry.trials,
                    entry.wall_s)


def run_campaign(args: Any, configs: list[Any], report: Callable[[Any], str]) -> int:
    """``tune-all``: run the studies as a :class:`Campaign`; print each report and the table."""
    import optuna

    from tuner.optimize.run import drop_interrupt_tracebacks, resolve_workers, run_study

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    drop_interrupt_tracebacks()
    if not args.quiet:  # progress lines, whatever --log-level says of the other loggers
        logger.setLevel(logging.INFO)

    def run(config: Any, n_trials: int, timeout_s: float | None, progress: Any) -> Any:
        outcome = run_study(config, n_trials, resolve_workers(args.n_workers, n_trials),
                            args.tracking_uri, tracking=not args.no_tracking,
                            progress=progress, timeout_s=timeout_s)
        print(report(outcome), flush=True)
        return outcome.study

    campaign = Campaign(configs, args.trials, args.timeout_s, args.summary, run,
                        gate=not args.no_gate)
    started = time.monotonic()
    try:
        entries = campaign.execute()
    except KeyboardInterrupt:
        raise KeyboardInterrupt("interrupted; finished studies and completed trials are kept "
                                f"({args.summary}), rerun the same command to resume") from None
    print(summary_table(entries))
    print(f"campaign: {len(entries)} studies, {time.monotonic() - started:.0f} s in this run; "
          f"summary {args.summary} (and {args.summary.with_suffix('.md')})")
    return 0
