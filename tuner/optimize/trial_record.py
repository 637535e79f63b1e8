"""What a trial records about itself: the one schema of a trial's Optuna user attributes.

:class:`TrialRecord` is written by the objectives (:mod:`tuner.optimize.objective`,
:mod:`tuner.optimize.wafer_objective`) and by the study's creator (trial 0, the
paper default), and read back by export, the tune report and tracking, so no
module spells an attribute name as a string of its own. Metric names are the
public ones of :mod:`tuner.tracking.names`; :meth:`TrialRecord.metric` also finds a
metric under an older name (:data:`tuner.tracking.names.RENAMED`).

Every attribute stays short (optuna-dashboard shows them in its trials table):
the aligner's full parameter set is not one. It is the sampler's
``trial.params`` run through the aligner's search space again
(:func:`aligner_params`), and the trial's MLflow run holds it as params and as
the artifact ``aligner_params.json``. Studies written before still carry an
``aligner_params`` attribute, which :func:`aligner_params` prefers.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from tuner.tracking.names import read_metric

#: The longest user attribute a trial writes (characters of its JSON text).
MAX_ATTR_CHARS = 300

ALIGNER_PARAMS = "aligner_params"
PAPER_DEFAULT = "paper_default"
MLFLOW_RUN_ID = "mlflow_run_id"
MIN_SUCCESS_VIOLATION = "min_success_violation"
_NAMED = (ALIGNER_PARAMS, PAPER_DEFAULT, MLFLOW_RUN_ID, MIN_SUCCESS_VIOLATION)


class _HasUserAttrs(Protocol):
    @property
    def user_attrs(self) -> dict[str, Any]: ...


class _SetsUserAttrs(Protocol):
    def set_user_attr(self, key: str, value: Any) -> None: ...


@dataclass(frozen=True)
class TrialRecord:
    """A trial's user attributes, typed. A field left None is not written.

    Attributes:
        aligner_params: the aligner's full params, read from a study written before
            they left the user attributes (never written: see :func:`aligner_params`).
        paper_default: the trial runs the paper's defaults (trial 0 of every study).
        mlflow_run_id: the trial's MLflow run.
        min_success_violation: ``--min-success`` minus the success lower bound (<= 0 feasible).
        metrics: public metric name -> value (None: not measured, e.g. no hold-out).
    """

    aligner_params: Mapping[str, Any] | None = None
    paper_default: bool | None = None
    mlflow_run_id: str | None = None
    min_success_violation: float | None = None
    metrics: Mapping[str, Any] = field(default_factory=dict)

    def to_user_attrs(self) -> dict[str, Any]:
        """The Optuna user attributes of the fields that are set, metrics last."""
        attrs: dict[str, Any] = {}
        if self.paper_default is not None:
            attrs[PAPER_DEFAULT] = bool(self.paper_default)
        if self.mlflow_run_id is not None:
            attrs[MLFLOW_RUN_ID] = self.mlflow_run_id
        if self.min_success_violation is not None:
            attrs[MIN_SUCCESS_VIOLATION] = float(self.min_success_violation)
        attrs.update(self.metrics)
        return attrs

    def write(self, trial: _SetsUserAttrs) -> None:
        """Set every attribute of :meth:`to_user_attrs` on a running trial."""
        for key, value in self.to_user_attrs().items():
            trial.set_user_attr(key, value)

    @classmethod
    def from_trial(cls, trial: _HasUserAttrs) -> TrialRecord:
        """The record of a trial (running or frozen); a missing flag reads as not set."""
        attrs = trial.user_attrs
        params = attrs.get(ALIGNER_PARAMS)
        run_id = attrs.get(MLFLOW_RUN_ID)
        violation = attrs.get(MIN_SUCCESS_VIOLATION)
        return cls(
            aligner_params=params if isinstance(params, Mapping) else None,
            paper_default=bool(attrs[PAPER_DEFAULT]) if PAPER_DEFAULT in attrs else None,
            mlflow_run_id=str(run_id) if run_id else None,
            min_success_violation=float(violation) if violation is not None else None,
            metrics={k: v for k, v in attrs.items() if k not in _NAMED},
        )

    @property
    def is_paper_default(self) -> bool:
        """True for the paper-default trial."""
        return bool(self.paper_default)

    def metric(self, name: str, default: Any = None) -> Any:
        """A metric by its public name, or an older name of it, else ``default``."""
        return read_metric(self.metrics, name, default)

    def numeric_metrics(self) -> dict[str, float]:
        """The numeric attributes (what MLflow logs): the metrics and the constraint."""
        numbers = {k: v for k, v in self.metrics.items()
                   if isinstance(v, (int, float)) and not isinstance(v, bool)}
        if self.min_success_violation is not None:
            numbers[MIN_SUCCESS_VIOLATION] = self.min_success_violation
        return numbers


def aligner_params(algorithm: str, trial: Any) -> dict[str, Any]:
    """The full aligner params a trial ran (JSON-ready), from its sampled ``trial.params``.

    The aligner's search space is asked again with the trial's own values
    (:class:`optuna.trial.FixedTrial`), so derived names map back as they did
    (``seed_points_per_axis`` to ``seed_grid_v``). A trial of a study written
    before carries them as the ``aligner_params`` attribute, which wins. A trial
    that did not sample the whole space (a study written by another tool) gives
    its params as they are, for the aligner's defaults to fill.
    """
    import optuna

    from search_spaces import suggest

    recorded = TrialRecord.from_trial(trial).aligner_params
    if recorded is not None:
        return dict(recorded)
    try:
        params = suggest(algorithm, optuna.trial.FixedTrial(dict(trial.params)))
    except ValueError:  # FixedTrial: a name the space asks for is not among the params
        return dict(trial.params)
    return _with_run_caps(params.model_dump(mode="json"), trial)


#: The user attribute in which the objective records the budget fields the run caps lowered
#: (``tuner.optimize.speed.CAPS_ATTR``): ``{field: [suggested, capped]}``.
RUN_CAPS_ATTR = "run_caps_cut"


def _with_run_caps(params: dict[str, Any], trial: Any) -> dict[str, Any]:
    """``params`` with the fields the run caps lowered at the value the trial ran."""
    cuts = (getattr(trial, "user_attrs", None) or {}).get(RUN_CAPS_ATTR) or {}
    for name, (_, capped) in cuts.items():
        if name in params and capped >= 0:
            params[name] = capped
    return params
