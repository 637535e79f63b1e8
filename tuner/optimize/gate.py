"""The export gate: a tuned config must not cost more seconds per die than the paper default.

``aligntune export`` runs the chosen trial's params and the paper defaults side
by side on scenarios the study did not train on: its held-out scans and
families (``holdout_datasets`` of the study), or every scan of ``--against DIR``,
under the study's regime, compute mode, physics, meter noise and seeds. Each
gets its success rate (95 % bootstrap interval), mean time and expected seconds
per die (:func:`tuner.eval.cost.expected_cost` with the study's failure cost).
The tuned config passes when its expected seconds per die is no larger than the
default's; otherwise :func:`check_gate` raises :class:`GateError` (exit 2, one
line naming both figures) unless ``allow_regression``.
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
from tuner.eval.cost import DEFAULT_ESCAPE_COST_S, DEFAULT_FAILURE_COST_S, expected_cost
from tuner.sim.scenarios import Scenario

#: Rows of the gate table, in order.
LABELS = ("tuned", "paper default")


@dataclass
class GateResult:
    """What the gate measured.

    Attributes:
        source: where the scenarios came from (``study hold-out`` or the folder).
        datasets: the scans evaluated.
        n_scenarios: scenarios (windows) evaluated.
        figures: label (:data:`LABELS`) -> :func:`expected_cost` of its runs.
        failure_cost_s: seconds per failed die.
        notes: e.g. datasets of ``--against`` that the study trained on.
    """

    source: str
    datasets: list[str]
    n_scenarios: int
    figures: dict[str, dict[str, float]]
    failure_cost_s: float
    notes: list[str] = field(default_factory=list)

    @property
    def tuned_s(self) -> float:
        return self.figures["tuned"]["expected_s_per_die"]

    @property
    def default_s(self) -> float:
        return self.figures["paper default"]["expected_s_per_die"]

    @property
    def passed(self) -> bool:
        """True when the tuned config's expected seconds per die is no worse than the default's."""
        return self.tuned_s <= self.default_s

    def table(self) -> str:
        """The side-by-side markdown table."""
        lines = [
            f"export gate on {self.n_scenarios} held-out scenarios ({self.source}: "
            f"{len(self.datasets)} scans), failure cost {self.failure_cost_s:g} s:",
            "| config | success % [95 % CI] | mean time (s) | expected s/die [95 % CI] | "
            "expected a.u./die |",
            "| --- | ---: | ---: | ---: | ---: |",
        ]
        for label in LABELS:
            f = self.figures[label]
            lines.append(
                f"| {label} | {100 * (1 - f['failure_rate']):.1f} [{100 * f['success_low']:.1f}, "
                f"{100 * f['success_high']:.1f}] | {f['mean_time_s']:.3f} | "
                f"{f['expected_s_per_die']:.3f} [{f['expected_s_low']:.3f}, "
                f"{f['expected_s_high']:.3f}] | {f['expected_au_per_die']:.3f} |"
            )
        verdict = "pass" if self.passed else "REGRESSION"
        lines.append(f"gate: {verdict} (tuned {self.tuned_s:.3f} s/die vs paper default "
                     f"{self.default_s:.3f} s/die)")
        return "\n".join(lines)

    def record(self) -> dict[str, Any]:
        """Plain data for the config's provenance (``gate``)."""
        return {
            "source": self.source,
            "datasets": list(self.datasets),
            "n_scenarios": self.n_scenarios,
            "failure_cost_s": self.failure_cost_s,
            "passed": self.passed,
            **{label.replace(" ", "_"): {k: _plain(v) for k, v in self.figures[label].items()}
               for label in LABELS},
        }

    def metrics(self) -> dict[str, float]:
        """MLflow metrics for the trial's run (``gate_tuned_*``, ``gate_default_*``)."""
        out: dict[str, float] = {}
        for label, prefix in zip(LABELS, ("gate_tuned", "gate_default")):
            f = self.figures[label]
            for key in ("expected_s_per_die", "expected_s_low", "expected_s_high",
                        "expected_au_per_die", "mean_time_s", "failure_rate", "success_low",
                        "success_high"):
                if math.isfinite(f[key]):
                    out[f"{prefix}_{key}"] = float(f[key])
        out["gate_passed"] = float(self.passed)
        return out


def _plain(value: Any) -> Any:
    return int(value) if isinstance(value, int) else float(value)


def gate_scenarios(
    study: optuna.Study, against: str | Path | None = None
) -> tuple[list[Scenario], str, list[str]]:
    """The scenarios the gate runs on, where they come from, and notes.

    Raises:
        ExportError: the study held nothing out and no ``against`` was given,
            or ``against`` holds no scan.
    """
    from tuner.sim.scenarios import build_suite

    attrs = study.user_attrs
    train = set(attrs.get("train_datasets") or [])
    if against is not None:
        scenarios = build_suite(against)
        if not scenarios:
            raise ExportError(f"--against {str(against)!r} holds no scan CSV; expected a folder")
        leaked = sorted({s.dataset for s in scenarios} & train)
        notes = [f"--against shares {len(leaked)} scans with the training set "
                 f"({', '.join(leaked[:3])}{', ...' if len(leaked) > 3 else ''})"] if leaked else []
        return scenarios, str(against), notes
    heldout = set(attrs.get("holdout_datasets") or [])
    if not heldout:
        raise ExportError(
            f"study {study.study_name!r} held no scans out; pass --against DIR to gate the "
            "export on scans it did not train on"
        )
    from tuner.sim.world_files import default_suite_dir, ensure_tuning_suite

    scans_dir = attrs.get("scans_dir")
    if scans_dir and Path(scans_dir) == default_suite_dir():
        ensure_tuning_suite()
    scenarios = [s for s in build_suite(scans_dir) if s.dataset in heldout]
    missing = sorted(heldout - {s.dataset for s in scenarios})
    if missing:
        raise ExportError(f"the study's held-out scans {missing} are not in "
                          f"{scans_dir or 'the bundled scans'}; pass --against DIR")
    return scenarios, "study hold-out", []


def study_settings(study: optuna.Study) -> tuple[Any, list[int], float]:
    """The study's evaluation settings, its seeds and its failure cost."""
    from tuner.eval.evaluate import EvaluationSettings
    from tuner.sim.physics import PhysicsConfig
    from tuner.sim.probe_card import MeterNoise

    attrs = study.user_attrs
    regime = attrs.get("regime")
    if not regime:
        raise ExportError(f"study {study.study_name!r} names no regime; cannot run the gate")
    noise = [float(v) for v in attrs.get("noise") or (0.0, 0.0)]
    physics = attrs.get("physics")
    settings = EvaluationSettings(
        regimes=(regime,), compute=attrs.get("compute", "measured"),
        noise=MeterNoise(*noise) if any(v > 0.0 for v in noise) else None,
        physics=PhysicsConfig.model_validate(physics) if isinstance(physics, dict) else None,
    )
    failure_cost_s = float(attrs.get("failure_cost_s", DEFAULT_FAILURE_COST_S))
    return settings, list(range(int(attrs.get("seeds", 1)))), failure_cost_s


def run_gate(
    study: optuna.Study,
    algorithm: str,
    params: dict[str, Any],
    against: str | Path | None = None,
    jobs: int = 1,
) -> GateResult:
    """Evaluate ``params`` and the paper defaults on held-out scenarios, side by side."""
    from tuner.eval.evaluate import evaluate

    scenarios, source, notes = gate_scenarios(study, against)
    settings, seeds, failure_cost_s = study_settings(study)
    from algorithms import make_aligner

    figures = {}
    default = make_aligner(algorithm, {}).params.model_dump(mode="json")
    for label, config in zip(LABELS, (params, {})):
        if label == "paper default" and make_aligner(algorithm, params).params.model_dump(
                mode="json") == default:
            figures[label] = dict(figures["tuned"])  # the same config: the same figures
            continue  # (measured compute time would otherwise make it differ from itself)
        results = evaluate({algorithm: config}, scenarios, settings, seeds=seeds, jobs=jobs).results
        figures[label] = expected_cost(results, failure_cost_s, escape_cost_s=float(
            study.user_attrs.get("escape_cost_s", DEFAULT_ESCAPE_COST_S)))
    return GateResult(source, sorted({s.dataset for s in scenarios}), len(scenarios), figures,
                      failure_cost_s, notes)


def check_gate(result: GateResult, allow_regression: bool) -> None:
    """Refuse a regression (one line naming both figures) unless ``allow_regression``.

    Raises:
        GateError: the tuned config's expected seconds per die exceeds the default's.
    """
    if result.passed or allow_regression:
        return
    error = GateError(
        f"export refused: the tuned config costs {result.tuned_s:.3f} s/die on "
        f"{result.n_scenarios} held-out scenarios ({result.source}), worse than the paper "
        f"default's {result.default_s:.3f} s/die; pass --allow-regression to export it anyway"
    )
    error.table = result.table()  # the CLI prints it before the one-line error
    raise error


def log_gate(run_id: str, result: GateResult, tracking_uri: str) -> None:
    """The gate's metrics, verdict tag and table on the trial's MLflow run."""
    from tuner.tracking.tracker import open_client

    client = open_client(tracking_uri)
    for key, value in result.metrics().items():
        client.log_metric(run_id, key, value)
    client.set_tag(run_id, "aligntune.gate", "pass" if result.passed else "regression")
    client.log_text(run_id, result.table() + "\n", "export/gate.md")


def gate_trial(study: optuna.Study, trial: optuna.trial.FrozenTrial, algorithm: str,
               params: dict[str, Any], against: str | Path | None, allow_regression: bool,
               tracking_uri: Callable[[], str], notes: list[str]) -> GateResult | None:
    """Run, log and check the gate for one export (None, with a note, when nothing is held out).

    Args:
        tracking_uri: called for the MLflow URI when the trial has a run.
        notes: gets what the user should know (skipped gate, MLflow trouble).

    Raises:
        GateError: a regression without ``allow_regression``.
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
    if not gate.passed and allow_regression:
        notes.append("the tuned config regresses on held-out dies; exported with "
                     "--allow-regression")
    check_gate(gate, allow_regression)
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
        notes.append(f"wafer gate: pass (tuned {tuned_s:.2f} s/wafer vs paper default "
                     f"{default_s:.2f} s/wafer on {count} held-out wafers)")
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
