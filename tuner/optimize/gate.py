"""The export gate: a paired comparison of the tuned config against the paper default.

``aligntune export`` runs the chosen trial's params and the paper defaults on
the same scenarios the study did not train on: its held-out scans and families
(``holdout_datasets`` of the study), or every scan of ``--against DIR``, under
the study's regime, compute mode, physics, meter noise and seeds, so each
scenario x seed is run twice with the same noise draws. Each config gets its
success rate, mean time and expected seconds per die
(:func:`tuner.eval.cost.expected_cost` with the study's failure cost, intervals
of :mod:`tuner.eval.intervals`).

The gate's statistic is paired: the mean over scenario x seed of the tuned run's
cost minus the default run's (:func:`tuner.eval.cost.run_costs_s`), with a
95 % percentile-bootstrap interval that resamples scans with all their windows
and seeds (:func:`tuner.eval.intervals.mean_interval`, seeded, so the same export
gives the same gate). Its verdict (:data:`VERDICTS`): ``better`` when the whole
interval is below zero, ``worse`` when it is above zero, else ``no_evidence``
(also when there is one cluster only). :func:`check_gate` refuses ``worse``
(and, with ``require="better"``, ``no_evidence``) with :class:`GateError`
(exit 2, one line) unless ``allow_regression``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna
import pandas as pd

from tuner.errors import ExportError, GateError
from tuner.eval.cost import (
    DEFAULT_ESCAPE_COST_S,
    expected_cost,
    priced_costs_s,
    run_costs_s,
    run_status,
)
from tuner.optimize.gate_inputs import gate_scenarios, study_settings

__all__ = ["GATE_CONFIDENCE", "GATE_SEED", "LABELS", "REQUIREMENTS", "VERDICTS", "GateResult",
           "PairedDifference", "check_gate", "gate_figures", "gate_frame", "gate_scenarios",
           "gate_trial", "log_gate", "paired_difference", "run_gate", "study_settings",
           "wafer_gate"]

#: Rows of the gate table, in order.
LABELS = ("tuned", "paper default")
#: The gate's verdicts: the paired interval below zero, containing it, above it.
VERDICTS = ("better", "no_evidence", "worse")
#: What ``require`` may ask of the verdict (:func:`check_gate`).
REQUIREMENTS = ("no_evidence", "better")
#: Seed of the gate's bootstrap (the same export gives the same gate).
GATE_SEED = 0
#: Level of the gate's interval.
GATE_CONFIDENCE = 0.95


@dataclass
class PairedDifference:
    """Tuned minus paper default, per scenario x seed, and its cluster-bootstrap interval.

    Attributes:
        difference_s_per_die: mean paired difference in expected seconds per die.
        difference_ci95_low: lower end of its 95 % interval (s).
        difference_ci95_high: upper end of its 95 % interval (s).
        n_pairs: scenario x seed pairs.
        n_clusters: clusters resampled (scans, or windows of a single scan).
        cluster_by: the cluster column (``dataset``, ``scenario_id``) or ``run``.
        method: how the interval was computed, in words.
    """

    difference_s_per_die: float
    difference_ci95_low: float
    difference_ci95_high: float
    n_pairs: int
    n_clusters: int
    cluster_by: str
    method: str

    @property
    def verdict(self) -> str:
        """``better``, ``no_evidence`` or ``worse`` (:data:`VERDICTS`)."""
        if self.n_clusters >= 2 and self.difference_ci95_high < 0.0:
            return "better"
        if self.n_clusters >= 2 and self.difference_ci95_low > 0.0:
            return "worse"
        return "no_evidence"

    def record(self) -> dict[str, Any]:
        """Plain data for the provenance's ``gate``."""
        return {"difference_s_per_die": float(self.difference_s_per_die),
                "difference_ci95_low": float(self.difference_ci95_low),
                "difference_ci95_high": float(self.difference_ci95_high),
                "verdict": self.verdict, "n_pairs": int(self.n_pairs),
                "n_clusters": int(self.n_clusters), "cluster_by": self.cluster_by,
                "method": self.method}


def paired_difference(tuned: pd.DataFrame, default: pd.DataFrame,
                      failure_cost_s: float,
                      escape_cost_s: float = DEFAULT_ESCAPE_COST_S) -> PairedDifference:
    """The paired statistic of the gate: per-run cost differences, scans resampled.

    Args:
        tuned: the tuned config's result rows.
        default: the paper default's rows on the same scenarios and seeds.
        failure_cost_s: seconds per detected failed die.
        escape_cost_s: seconds per undetected failed die.

    Raises:
        ExportError: the two share no ``(regime, scenario_id, seed)``.
    """
    from tuner.eval.intervals import N_RESAMPLES, cluster_column, clusters_of, mean_interval

    keys = ["regime", "scenario_id", "seed"]
    tuned_rows, default_rows = (frame.set_index(keys).sort_index() for frame in (tuned, default))
    common = tuned_rows.index.intersection(default_rows.index)
    if common.empty:
        raise ExportError("the tuned and default runs share no scenario and seed to compare")
    pairs = tuned_rows.loc[common].reset_index()
    baseline = default_rows.loc[common].reset_index()
    # Both configs ran the same windows, so one mask of scored (lit or dark) runs serves both.
    scored = run_status(pairs).scored
    difference = (priced_costs_s(pairs, failure_cost_s, escape_cost_s)
                  - priced_costs_s(baseline, failure_cost_s, escape_cost_s))[scored]
    clusters = clusters_of(pairs)[scored]
    low, high = mean_interval(difference, GATE_CONFIDENCE, GATE_SEED, clusters)
    n_clusters = len(set(clusters))
    cluster_by = cluster_column(pairs) or "run"
    method = (f"paired percentile bootstrap of the mean difference, resampling {n_clusters} "
              f"clusters ({cluster_by}) with their runs; {N_RESAMPLES} resamples, seed "
              f"{GATE_SEED}")
    return PairedDifference(float(difference.mean()), low, high, len(pairs), n_clusters,
                            cluster_by, method)


@dataclass
class GateResult:
    """What the gate measured.

    Attributes:
        source: where the scenarios came from (``study hold-out`` or the folder).
        datasets: the scans evaluated.
        n_scenarios: scenarios (windows) evaluated.
        figures: label (:data:`LABELS`) -> :func:`expected_cost` of its runs.
        failure_cost_s: seconds per failed die.
        difference: the paired statistic and its verdict.
        notes: e.g. datasets of ``--against`` that the study trained on.
    """

    source: str
    datasets: list[str]
    n_scenarios: int
    figures: dict[str, dict[str, float]]
    failure_cost_s: float
    difference: PairedDifference
    notes: list[str] = field(default_factory=list)

    @property
    def tuned_s(self) -> float:
        return self.figures["tuned"]["expected_s_per_die"]

    @property
    def default_s(self) -> float:
        return self.figures["paper default"]["expected_s_per_die"]

    @property
    def verdict(self) -> str:
        """The paired verdict: ``better``, ``no_evidence`` or ``worse``."""
        return self.difference.verdict

    @property
    def passed(self) -> bool:
        """True unless the verdict is ``worse`` (what the default ``require`` lets through)."""
        return self.verdict != "worse"

    def verdict_line(self) -> str:
        """``gate: <verdict> (tuned - default = d s/die [low, high], n clusters)``."""
        d = self.difference
        return (f"gate: {d.verdict} (tuned - paper default = {d.difference_s_per_die:+.3f} s/die, "
                f"95 % CI [{d.difference_ci95_low:+.3f}, {d.difference_ci95_high:+.3f}] over "
                f"{d.n_pairs} paired runs, {d.n_clusters} clusters ({d.cluster_by}) resampled)")

    def table(self) -> str:
        """The side-by-side markdown table and the paired verdict."""
        lines = [
            f"export gate on {self.n_scenarios} held-out scenarios ({self.source}: "
            f"{len(self.datasets)} scans), failure cost {self.failure_cost_s:g} s:",
            "| config | success % [95 % CI] | mean time (s) [95 % CI] | "
            "expected s/die [95 % CI] | expected a.u./die |",
            "| --- | ---: | ---: | ---: | ---: |",
        ]
        for label in LABELS:
            f = self.figures[label]
            lines.append(
                f"| {label} | {100 * (1 - f['failure_rate']):.1f} [{100 * f['success_low']:.1f}, "
                f"{100 * f['success_high']:.1f}] | {f['mean_time_s']:.3f} "
                f"[{f['mean_time_s_low']:.3f}, {f['mean_time_s_high']:.3f}] | "
                f"{f['expected_s_per_die']:.3f} [{f['expected_s_low']:.3f}, "
                f"{f['expected_s_high']:.3f}] | {f['expected_au_per_die']:.3f} |"
            )
        lines.append(self.verdict_line())
        return "\n".join(lines)

    def record(self) -> dict[str, Any]:
        """Plain data for the config's provenance (``gate``)."""
        return {
            "source": self.source,
            "datasets": list(self.datasets),
            "n_scenarios": self.n_scenarios,
            "failure_cost_s": self.failure_cost_s,
            "passed": self.passed,
            **self.difference.record(),
            **{label.replace(" ", "_"): {k: _plain(v) for k, v in self.figures[label].items()}
               for label in LABELS},
        }

    def metrics(self) -> dict[str, float]:
        """MLflow metrics of the trial's run (``gate_tuned_*``, ``gate_default_*``, ``gate_*``)."""
        out: dict[str, float] = {}
        for label, prefix in zip(LABELS, ("gate_tuned", "gate_default")):
            f = self.figures[label]
            for key in ("expected_s_per_die", "expected_s_low", "expected_s_high",
                        "expected_au_per_die", "mean_time_s", "mean_time_s_low",
                        "mean_time_s_high", "failure_rate", "success_low", "success_high"):
                if math.isfinite(f[key]):
                    out[f"{prefix}_{key}"] = float(f[key])
        d = self.difference
        for key in ("difference_s_per_die", "difference_ci95_low", "difference_ci95_high"):
            if math.isfinite(getattr(d, key)):
                out[f"gate_{key}"] = float(getattr(d, key))
        out["gate_n_clusters"] = float(d.n_clusters)
        out["gate_passed"] = float(self.passed)
        return out


def _plain(value: Any) -> Any:
    return int(value) if isinstance(value, int) else float(value)


def gate_figures(rows: pd.DataFrame, failure_cost_s: float,
                 escape_cost_s: float = DEFAULT_ESCAPE_COST_S) -> dict[str, float]:
    """:func:`expected_cost` of one config's runs and its mean time's interval (scans resampled)."""
    from tuner.eval.intervals import clusters_of, mean_interval

    scored = run_status(rows).scored
    low, high = mean_interval(run_costs_s(rows, 0.0, 0.0), GATE_CONFIDENCE, GATE_SEED,
                              clusters_of(rows)[scored])
    return {**expected_cost(rows, failure_cost_s, escape_cost_s=escape_cost_s),
            "mean_time_s_low": low, "mean_time_s_high": high}


def run_gate(
    study: optuna.Study,
    algorithm: str,
    params: dict[str, Any],
    against: str | Path | None = None,
    jobs: int = 1,
) -> GateResult:
    """Run ``params`` and the paper defaults on the same held-out scenarios, seeds and noise.

    Args:
        study: the study (its hold-out, regime, compute mode, physics, noise, seeds).
        algorithm: the aligner.
        params: the tuned aligner params.
        against: a folder of scans to gate on instead of the study's hold-out.
        jobs: worker processes of the evaluation (the gate does not depend on it).

    Raises:
        ExportError: no scenarios to gate on (:func:`gate_scenarios`).
    """
    from algorithms import make_aligner
    from tuner.eval.evaluate import evaluate

    scenarios, source, notes = gate_scenarios(study, against)
    settings, seeds, failure_cost_s = study_settings(study)
    escape_cost_s = float(study.user_attrs.get("escape_cost_s", DEFAULT_ESCAPE_COST_S))
    tuned = evaluate({algorithm: params}, scenarios, settings, seeds=seeds, jobs=jobs).results
    same = (make_aligner(algorithm, params).params.model_dump(mode="json")
            == make_aligner(algorithm, {}).params.model_dump(mode="json"))
    # the same config: the same runs (measured compute time would make it differ from itself)
    default = tuned if same else evaluate({algorithm: {}}, scenarios, settings, seeds=seeds,
                                          jobs=jobs).results
    figures = {label: gate_figures(rows, failure_cost_s, escape_cost_s)
               for label, rows in zip(LABELS, (tuned, default))}
    difference = paired_difference(tuned, default, failure_cost_s, escape_cost_s)
    return GateResult(source, sorted({s.dataset for s in scenarios}), len(scenarios), figures,
                      failure_cost_s, difference, notes)


def _refusal(result: GateResult, why: str, override: str) -> GateError:
    d = result.difference
    error = GateError(
        f"export refused: {why}: tuned - paper default = {d.difference_s_per_die:+.3f} s/die "
        f"(tuned {result.tuned_s:.3f}, default {result.default_s:.3f}), 95 % CI "
        f"[{d.difference_ci95_low:+.3f}, {d.difference_ci95_high:+.3f}] over {d.n_clusters} "
        f"{d.cluster_by} clusters of {result.n_scenarios} held-out scenarios ({result.source}); "
        f"{override}"
    )
    error.table = result.table()  # the CLI prints it before the one-line error
    return error


def check_gate(result: GateResult, allow_regression: bool, require: str = "no_evidence") -> None:
    """Refuse ``worse`` (and ``no_evidence`` when ``require="better"``) unless ``allow_regression``.

    Args:
        result: the gate's measurement.
        allow_regression: export whatever the verdict.
        require: the weakest verdict exported (:data:`REQUIREMENTS`).

    Raises:
        GateError: the verdict is below ``require``, without ``allow_regression``.
        ExportError: ``require`` is not one of :data:`REQUIREMENTS`.
    """
    if require not in REQUIREMENTS:
        raise ExportError(f"require={require!r}; expected one of {', '.join(REQUIREMENTS)}")
    if allow_regression:
        return
    if result.verdict == "worse":
        raise _refusal(result, "the tuned config is worse than the paper default",
                       "pass --allow-regression to export it anyway")
    if result.verdict == "no_evidence" and require == "better":
        raise _refusal(result, "--require better, but the gate found no evidence that the "
                       "tuned config is better", "drop --require better (or pass "
                       "--allow-regression) to export it anyway")


def log_gate(run_id: str, result: GateResult, tracking_uri: str) -> None:
    """The gate's metrics, verdict tag and table on the trial's MLflow run."""
    from tuner.tracking.tracker import open_client

    client = open_client(tracking_uri)
    for key, value in result.metrics().items():
        client.log_metric(run_id, key, value)
    client.set_tag(run_id, "aligntune.gate", result.verdict)
    client.log_text(run_id, result.table() + "\n", "export/gate.md")


def gate_trial(study: optuna.Study, trial: optuna.trial.FrozenTrial, algorithm: str,
               params: dict[str, Any], against: str | Path | None, allow_regression: bool,
               tracking_uri: Callable[[], str], notes: list[str],
               require: str = "no_evidence") -> GateResult | None:
    """Run, log and check the gate for one export (None, with a note, when nothing is held out).

    Args:
        tracking_uri: called for the MLflow URI when the trial has a run.
        notes: gets what the user should know (skipped gate, ``no_evidence``, MLflow trouble).
        require: the weakest verdict exported (:func:`check_gate`).

    Raises:
        GateError: a verdict below ``require`` without ``allow_regression``.
    """
    from tuner.tracking.uris import first_line

    if study.user_attrs.get("wafer"):  # a wafer study: its hold-out is wafers, not scans
        if against is not None:
            notes.append(f"--against {str(against)!r} is for scan studies; a wafer study "
                         "gates on its held-out wafers")
        wafer_gate(study, trial, allow_regression, notes)
        return None
    if against is None and not study.user_attrs.get("holdout_datasets"):
        notes.append("the study held nothing out: the export gate did not run "
                     "(pass --against DIR to gate on other scans)")
        return None
    gate = run_gate(study, algorithm, params, against)
    notes += gate.notes
    run_id = trial.user_attrs.get("mlflow_run_id")
    if run_id:
        try:
            log_gate(run_id, gate, tracking_uri())
        except Exception as exc:  # noqa: BLE001 - the gate's verdict does not depend on MLflow
            notes.append(f"could not log the gate to MLflow run {run_id}: {first_line(exc)}")
    check_gate(gate, allow_regression, require)
    if gate.verdict == "worse":
        notes.append("the tuned config is worse than the paper default on held-out dies; "
                     "exported with --allow-regression")
    elif gate.verdict == "no_evidence":
        notes.append("warning: no evidence that the tuned config beats the paper default on "
                     "held-out dies (the paired interval contains 0; --require better refuses "
                     "this)")
    return gate


def wafer_gate(study: optuna.Study, trial: optuna.trial.FrozenTrial, allow_regression: bool,
               notes: list[str]) -> None:
    """The gate of a wafer study: held-out expected s/wafer, tuned vs paper default.

    Both figures were recorded by the study itself (``heldout_expected_s_per_wafer``
    of the trial and of the paper-default trial 0: the same held-out wafers, regime,
    compute mode, physics, prior and failure cost), so nothing is re-run. Skipped,
    with a note, when the study held no wafer out or trial 0 did not complete.

    Raises:
        GateError: the tuned config costs more per held-out wafer, without ``allow_regression``.
    """
    from tuner.optimize.study import paper_default_trial

    default = paper_default_trial(study)
    tuned_s = trial.user_attrs.get("heldout_expected_s_per_wafer")
    default_s = default.user_attrs.get("heldout_expected_s_per_wafer") if default else None
    if not (isinstance(tuned_s, (int, float)) and isinstance(default_s, (int, float))):
        notes.append("wafer study without held-out figures for this trial and the paper default "
                     "(no held-out wafers, or trial 0 incomplete): the export gate did not run")
        return
    count = study.user_attrs["wafer"]["heldout_wafers"]
    if tuned_s <= default_s:
        notes.append(f"wafer gate: pass on point estimates (tuned {tuned_s:.2f} s/wafer vs "
                     f"paper default {default_s:.2f} s/wafer on {count} held-out wafers; no "
                     "paired interval: the study records one figure per wafer set)")
        return
    if allow_regression:
        notes.append(f"the tuned config regresses on held-out wafers ({tuned_s:.2f} vs "
                     f"{default_s:.2f} s/wafer); exported with --allow-regression")
        return
    raise GateError(
        f"export refused: the tuned config costs {tuned_s:.2f} s/wafer on {count} held-out "
        f"wafers, worse than the paper default's {default_s:.2f} s/wafer; pass "
        "--allow-regression to export it anyway"
    )


def gate_frame(results: Sequence[GateResult]) -> pd.DataFrame:
    """Several gate results as one frame (``bench/generalisation.py``)."""
    rows = [{"source": r.source, "config": label, **r.figures[label]}
            for r in results for label in LABELS]
    return pd.DataFrame(rows)
