"""Aligner base class, parameter models and the registry of aligners by name.

An aligner is a small class with a frozen pydantic model of its
hyperparameters. Defaults are the paper's section 3.4 values and live only in
the model, so nothing else can drift from them. :meth:`Aligner.run` drives any
:class:`~algorithms.stage.Stage` and returns the :class:`~algorithms.stage.Trace`.
"""

from __future__ import annotations

import importlib
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from algorithms.errors import ConfigError
from algorithms.hints import SearchHint
from algorithms.motion import MotionModel
from algorithms.stage import Stage, Trace, TracingStage
from algorithms.verdict import assess


class AlignerParams(BaseModel):
    """Base of every aligner's hyperparameter model: frozen, no unknown keys."""

    model_config = ConfigDict(frozen=True, extra="forbid")


#: Longest value a validation message quotes (a whole document would bury the reason).
_MAX_VALUE_CHARS = 60


def validation_message(error: ValidationError) -> str:
    """Condense a pydantic error into one line naming each field and value."""
    parts = []
    for item in error.errors():
        field = ".".join(str(p) for p in item["loc"]) or "<root>"
        if item["type"] == "missing":  # the input is the enclosing mapping: not worth a dump
            parts.append(f"{field}: missing (a required field)")
            continue
        value = repr(item.get("input"))
        if len(value) > _MAX_VALUE_CHARS:
            value = value[:_MAX_VALUE_CHARS - 3] + "..."
        parts.append(f"{field}={value}: {item['msg']}")
    return "; ".join(parts)


class Aligner(ABC):
    """One alignment routine.

    Subclasses set :attr:`name`, :attr:`Params` and implement :meth:`_search`,
    which reads like the paper's pseudo-code: plain calls to ``stage.move_to``
    and ``stage.measure``, ending with a move to the chosen position.

    Attributes:
        name: registry name (a stable contract, e.g. ``"fix_grad"``).
        Params: the frozen pydantic model of the hyperparameters.
        stochastic: whether the result depends on the seed.
        expensive: whether one run costs much more compute than the others.
        regime_aware: whether the search plans with :attr:`motion` (the cost of
            moves), so its trace depends on the regime; regime-blind aligners
            ignore the motion model and one run serves every regime.
        display_name: the name tables and figures show (the paper's, for its seven).
        paper_order: rank in the paper's Tables 2-5 (0 first); None beyond the paper.
        stage_kind: the stage contract :meth:`run` drives: ``"single"`` (a
            :class:`~algorithms.stage.Stage`) or ``"array"`` (an
            :class:`~algorithms.array_stage.ArrayStage`, returning an
            :class:`~algorithms.array_stage.ArrayTrace`).
    """

    name: ClassVar[str]
    Params: ClassVar[type[AlignerParams]]
    stochastic: ClassVar[bool] = False
    #: Runs cost far more compute than motion (BO): schedulers start them first.
    expensive: ClassVar[bool] = False
    regime_aware: ClassVar[bool] = False
    display_name: ClassVar[str]
    paper_order: ClassVar[int | None] = None
    stage_kind: ClassVar[str] = "single"
    #: Whether :meth:`_search` takes a ``hint`` (others ignore hints: raster, arrays).
    uses_hint: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "name" in cls.__dict__:  # a new aligner: nothing inherited from its base class
            cls.display_name = cls.__dict__.get("display_name", cls.name)
            cls.paper_order = cls.__dict__.get("paper_order")

    def __init__(
        self,
        params: AlignerParams | Mapping[str, Any] | None = None,
        motion: MotionModel | None = None,
    ) -> None:
        if params is None:
            params = {}
        if isinstance(params, Mapping):
            try:
                params = self.Params(**params)
            except ValidationError as error:
                raise ConfigError(
                    f"invalid parameters for {self.name}: {validation_message(error)}"
                ) from None
        if not isinstance(params, self.Params):
            raise ConfigError(
                f"{self.name} expects {self.Params.__name__}, got {type(params).__name__}"
            )
        self.params = params
        #: The card's motion model, for regime-aware aligners (``None``: unknown).
        self.motion = motion

    def run(self, stage: Stage, seed: int | None = 0, hint: SearchHint | None = None) -> Trace:
        """Align on ``stage`` and return what was done.

        Args:
            stage: the probe card (simulated or real).
            seed: seed of the aligner's random generator (stochastic aligners).
            hint: a predicted optimum and its uncertainty (:mod:`algorithms.hints`);
                ``None`` (default): today's search, trace for trace. Aligners
                without :attr:`uses_hint` ignore it.

        Returns:
            The trace: every move (the final one included), every measurement,
            the CPU time spent deciding and the verdict (the aligner's own, else
            :func:`algorithms.verdict.assess` of its readings).
        """
        tracing = TracingStage(stage)
        try:
            rng = np.random.default_rng(seed)
            if hint is not None and self.uses_hint:
                self._search(tracing, rng, hint=hint)  # type: ignore[call-arg]
            else:
                self._search(tracing, rng)
        except Exception as exc:
            # Keep what was done so far: the harness reports partial steps.
            exc.partial_trace = tracing.finish()  # type: ignore[attr-defined]
            raise
        trace = tracing.finish()
        if trace.verdict is None:  # the aligner gave none: judge its readings
            started_s = time.process_time()
            trace.verdict = assess(trace, tracing.bounds_v)
            trace.tail_compute_s += time.process_time() - started_s
        return trace

    @abstractmethod
    def _search(self, stage: Stage, rng: np.random.Generator) -> None:
        """The routine itself; must end with a move to the chosen position."""

    @abstractmethod
    def max_steps(self) -> int:
        """Upper bound on the measurements one run can take with these params."""

    def hint_steps(self) -> int:
        """Measurements a hint can add to :meth:`max_steps` (its pattern, when it misses)."""
        return 0

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"


#: Every aligner by name -> the module that defines and registers it, in the
#: order tables list them (the paper's seven first). A module is imported only
#: when one of its aligners is asked for, so a controller running a gradient or
#: fit config never loads torch. Adding an aligner is one line here.
ALIGNER_MODULES: dict[str, str] = {
    "ref_coarse": "algorithms.raster",
    "ref_coarse_fine": "algorithms.raster",
    "cross": "algorithms.cross",
    "local_bo": "algorithms.bayesian",
    "global_bo": "algorithms.bayesian",
    "var_grad": "algorithms.gradient",
    "fix_grad": "algorithms.gradient",
    "cost_aware_bo": "algorithms.cost_aware_bo",
    "peak_fit": "algorithms.peak_fit",
    "robust_fit": "algorithms.robust_fit",
    "array_peak_fit": "algorithms.array_aligners",
    "array_fix_grad": "algorithms.array_aligners",
    "array_bo": "algorithms.array_bo",
}


class Registry(Mapping[str, type[Aligner]]):
    """Aligner classes by name, imported on first use; refuses a second class under a name.

    Args:
        modules: name -> defining module of the known aligners, in listing order.
    """

    def __init__(self, modules: Mapping[str, str] | None = None) -> None:
        self._modules: dict[str, str] = dict(modules or {})
        self._classes: dict[str, type[Aligner]] = {}

    def register(self, cls: type[Aligner]) -> type[Aligner]:
        """Class decorator adding ``cls`` under ``cls.name``."""
        if cls.name in self._classes:
            raise ValueError(
                f"aligner name {cls.name!r} is already registered to "
                f"{self._classes[cls.name].__qualname__}"
            )
        module = self._modules.get(cls.name)
        if module is not None and cls.__module__ != module:
            raise ValueError(
                f"aligner name {cls.name!r} is reserved for {module}, "
                f"got {cls.__module__}.{cls.__qualname__}"
            )
        self._classes[cls.name] = cls
        return cls

    def __getitem__(self, name: str) -> type[Aligner]:
        if name not in self._classes and name in self._modules:
            self._load(name)
        try:
            return self._classes[name]
        except KeyError:
            raise ConfigError(
                f"unknown aligner {name!r}; expected one of {', '.join(self)}"
            ) from None

    def _load(self, name: str) -> None:
        """Import the module of ``name`` (it registers its aligners)."""
        module = self._modules[name]
        try:
            importlib.import_module(module)
        except ImportError as error:
            raise ConfigError(
                f"aligner {name!r} needs {module}, which cannot be imported ({error}); "
                "expected the packages of aligntune's base install"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self._modules or name in self._classes

    def __iter__(self) -> Iterator[str]:
        """Every name without importing anything: the table's, then any registered beyond it."""
        yield from self._modules
        yield from (name for name in self._classes if name not in self._modules)

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def of_kind(self, stage_kind: str = "single") -> list[str]:
        """Names of the aligners that drive a ``stage_kind`` stage, in listing order.

        Imports every aligner module (the tuner's view; a controller asks by name).
        """
        return [name for name in self if self[name].stage_kind == stage_kind]


REGISTRY = Registry(ALIGNER_MODULES)
register = REGISTRY.register


def make_aligner(
    name: str,
    params: Mapping[str, Any] | None = None,
    motion: MotionModel | None = None,
) -> Aligner:
    """Build the registered aligner ``name`` with ``params`` over its defaults.

    Args:
        name: registry name.
        params: overrides of the paper defaults.
        motion: the card's motion model (used by regime-aware aligners only).
    """
    return REGISTRY[name](params, motion=motion)
