"""What the export gate runs on: the study's held-out scenarios and its evaluation settings.

:func:`gate_scenarios` rebuilds the scans the study did not train on (its
``holdout_datasets``, from its ``scans_dir`` and ``truth``), or takes every scan
of ``--against DIR``; :func:`study_settings` reads the regime, compute mode,
physics, meter noise, seeds and failure cost the study scored its trials with.
Both read only the study's user attributes (:mod:`tuner.optimize.study`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import optuna

from tuner.errors import ExportError
from tuner.eval.cost import DEFAULT_FAILURE_COST_S
from tuner.sim.scenarios import Scenario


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
    scenarios = [s for s in build_suite(scans_dir, truth=attrs.get("truth") or "generator")
                 if s.dataset in heldout]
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
