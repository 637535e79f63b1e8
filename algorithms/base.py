"""Aligner base class, parameter models and the registry of aligners by name.

An aligner is a small class with a frozen pydantic model of its
hyperparameters. Defaults are the paper's section 3.4 values and live only in
the model, so nothing else can drift from them. :meth:`Aligner.run` drives any
:class:`~algorithms.stage.Stage` and returns the :class:`~algorithms.stage.Trace`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from algorithms.errors import ConfigError
from algorithms.hints import SearchHint
from algorithms.motion import MotionModel
from algorithms.stage import Stage, Trace, TracingStage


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
            The trace: every move (the final one included), every measurement
            and the CPU time spent deciding.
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
        return tracing.finish()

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


class Registry(Mapping[str, type[Aligner]]):
    """Aligner classes by name; refuses a second class under the same name."""

    def __init__(self) -> None:
        self._classes: dict[str, type[Aligner]] = {}

    def register(self, cls: type[Aligner]) -> type[Aligner]:
        """Class decorator adding ``cls`` under ``cls.name``."""
        if cls.name in self._classes:
            raise ValueError(
                f"aligner name {cls.name!r} is already registered to "
                f"{self._classes[cls.name].__qualname__}"
            )
        self._classes[cls.name] = cls
        return cls

    def __getitem__(self, name: str) -> type[Aligner]:
        try:
            return self._classes[name]
        except KeyError:
            raise ConfigError(
                f"unknown aligner {name!r}; expected one of {', '.join(self._classes)}"
            ) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._classes)

    def __len__(self) -> int:
        return len(self._classes)

    def of_kind(self, stage_kind: str = "single") -> list[str]:
        """Names of the aligners that drive a ``stage_kind`` stage, in registration order."""
        return [name for name, cls in self._classes.items() if cls.stage_kind == stage_kind]


REGISTRY = Registry()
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
