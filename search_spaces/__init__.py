"""Optuna search spaces over the aligners' hyperparameters, one module per family.

Each family module has one ``suggest_<aligner>(trial)`` per aligner, asking
``trial.suggest_*`` under the Params field names (or a declared derived name,
see :data:`DERIVED_PARAMS`) and returning the validated Params model; fields
it does not suggest keep their paper defaults.

Example:
    >>> study.enqueue_trial(paper_default_params("fix_grad"))  # trial 0 = paper
    >>> params = suggest("fix_grad", trial)                    # FixGrad.Params
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import optuna

from algorithms import REGISTRY, AlignerParams
from algorithms.bayesian import GlobalBO, LocalBO
from algorithms.cost_aware_bo import CostAwareBO
from algorithms.cross import Cross
from algorithms.errors import ConfigError
from algorithms.gradient import FixGrad, VarGrad
from algorithms.peak_fit import PeakFit
from algorithms.raster import RefCoarse, RefCoarseFine
from algorithms.robust_fit import RobustFit
from search_spaces import (
    arrays,
    bayesian,
    cost_aware_bo,
    cross,
    gradient,
    peak_fit,
    raster,
    robust_fit,
)
from search_spaces.cross import DERIVED_PARAMS, DerivedParam

SearchSpace = Callable[[optuna.trial.BaseTrial], AlignerParams]

#: The search space of every aligner, by registry name.
SEARCH_SPACES: dict[str, SearchSpace] = {
    RefCoarse.name: raster.suggest_ref_coarse,
    RefCoarseFine.name: raster.suggest_ref_coarse_fine,
    Cross.name: cross.suggest_cross,
    LocalBO.name: bayesian.suggest_local_bo,
    GlobalBO.name: bayesian.suggest_global_bo,
    VarGrad.name: gradient.suggest_var_grad,
    FixGrad.name: gradient.suggest_fix_grad,
    PeakFit.name: peak_fit.suggest_peak_fit,  # beyond the paper
    CostAwareBO.name: cost_aware_bo.suggest_cost_aware_bo,  # beyond the paper
    RobustFit.name: robust_fit.suggest_robust_fit,  # beyond the paper
    "array_peak_fit": arrays.suggest_array_peak_fit,
    "array_bo": arrays.suggest_array_bo,
    "array_fix_grad": arrays.suggest_array_fix_grad,
}


def _space(name: str) -> SearchSpace:
    try:
        return SEARCH_SPACES[name]
    except KeyError:
        raise ConfigError(
            f"no search space for aligner {name!r}; expected one of {', '.join(SEARCH_SPACES)}"
        ) from None


def suggest(name: str, trial: optuna.trial.BaseTrial) -> AlignerParams:
    """Suggest the hyperparameters of aligner ``name`` from ``trial``.

    Raises:
        ConfigError: ``name`` has no search space (the message lists the known ones).
    """
    return _space(name)(trial)


def derived_params(name: str) -> dict[str, DerivedParam]:
    """The derived names aligner ``name``'s space may suggest (all their fields exist)."""
    _space(name)  # unknown names fail here, listing the known spaces
    fields = REGISTRY[name].Params.model_fields
    return {d.name: d for d in DERIVED_PARAMS.values() if set(d.fields) <= set(fields)}


class _PaperDefaultsTrial:
    """A trial stand-in answering every ``suggest_*`` with the paper default.

    Records what was asked, so the keys are exactly the names the space
    suggests on the paper's path (conditional names included only when the
    defaults enable them).
    """

    def __init__(self, defaults: AlignerParams, derived: dict[str, DerivedParam]) -> None:
        self._defaults = defaults
        self._derived = derived
        self.params: dict[str, Any] = {}

    def _default(self, name: str) -> Any:
        if name in self._derived:
            value = self._derived[name].from_params(self._defaults)
        elif name in type(self._defaults).model_fields:
            value = getattr(self._defaults, name)
        else:
            raise ConfigError(
                f"search space suggests {name!r}, which is neither a field of "
                f"{type(self._defaults).__qualname__} nor a derived name"
            )
        self.params[name] = value
        return value

    def suggest_float(self, name: str, low: float, high: float, **_: Any) -> float:
        return self._default(name)

    def suggest_int(self, name: str, low: int, high: int, **_: Any) -> int:
        return self._default(name)

    def suggest_categorical(self, name: str, choices: Sequence[Any]) -> Any:
        return self._default(name)


def paper_default_params(name: str) -> dict[str, Any]:
    """The values to ``study.enqueue_trial`` so a trial runs exactly the paper defaults.

    Keys are the names :func:`suggest` asks for (derived names mapped back
    from the default fields), values the paper's section 3.4 defaults.
    """
    space = _space(name)
    recorder = _PaperDefaultsTrial(REGISTRY[name].Params(), derived_params(name))
    space(recorder)  # type: ignore[arg-type]
    return recorder.params


__all__ = [
    "DERIVED_PARAMS",
    "SEARCH_SPACES",
    "DerivedParam",
    "SearchSpace",
    "derived_params",
    "paper_default_params",
    "suggest",
]
