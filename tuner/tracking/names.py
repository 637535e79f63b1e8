"""The names a person reads in MLflow, optuna-dashboard and the exported configs.

One name per quantity, the same in every client: a trial's training score is
``train_score`` as an Optuna user attribute, as an MLflow metric and as the
study's metric name in optuna-dashboard. The keys computed by
:func:`tuner.optimize.objective.trial_metrics` pass through :func:`attr_name`
on their way out; :data:`RENAMED` lists every public name that changed, so
readers (``aligntune compare``, ``aligntune export``) still find the old name
in runs and studies written before.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

#: Internal metric key -> the public name (Optuna user attr, MLflow metric).
_PUBLIC = {
    "score": "train_score",
    "success_low": "success_ci95_low",
    "success_high": "success_ci95_high",
}

#: Objective name (``StudyConfig.objectives``) -> the metric it optimises, as shown to users.
#: A new objective adds its line here (an unknown name is shown as itself).
OBJECTIVE_METRICS: dict[str, str] = {
    "score": "train_score",
    "success": "success_rate",
    "time": "median_time_s",
    "expected_s": "expected_s_per_die",
}

#: New public name -> old names that runs and studies written before may still hold.
RENAMED: Mapping[str, tuple[str, ...]] = {
    "train_score": ("objective",),  # MLflow trial metric (a duplicate of train_score)
    "success_ci95_low": ("success_low",),  # MLflow metric and Optuna user attr
    "success_ci95_high": ("success_high",),
}


def attr_name(key: str) -> str:
    """The public name of a :func:`~tuner.optimize.objective.trial_metrics` key."""
    return _PUBLIC.get(key, key)


def objective_metric_names(objectives: Sequence[str]) -> list[str]:
    """Display names of a study's objective(s), in order, for ``study.set_metric_names``.

    Args:
        objectives: ``StudyConfig.objectives``, e.g. ``("score",)`` or ``("success", "time")``.
    """
    return [OBJECTIVE_METRICS.get(name, name) for name in objectives]


def intermediate_metric_name(objectives: Sequence[str]) -> str:
    """The MLflow step metric holding a trial's intermediate values (pruner reports).

    Args:
        objectives: the study's objective(s); only single-objective studies report.
    """
    return f"intermediate_{objective_metric_names(objectives)[0]}"


def read_metric(values: Mapping[str, Any], name: str, default: Any = None) -> Any:
    """``values[name]``, else the value under an old name of it (:data:`RENAMED`), else default."""
    for key in (name, *RENAMED.get(name, ())):
        if key in values:
            return values[key]
    return default
