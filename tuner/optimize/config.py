"""What a study is asked to do: :class:`StudyConfig`, and :func:`build_study_config`.

A study is one aligner x one regime x one problem set (:mod:`tuner.optimize.problems`:
a scan suite, array dies or wafers). :class:`StudyConfig` is a pydantic model:
building one checks the types (a bad one is a one-line :class:`StudyError`);
:meth:`StudyConfig.validate` checks the values, against the registry, the
regimes, the physics and each other: the one place a study's settings are
checked. :func:`build_study_config` is what the CLI and ``bench/`` call: the
approach-margin rule, then the model, then the checks.

The model's defaults are the paper-faithful study (score objective, noiseless
card, the bundled eight scans); ``aligntune tune``'s defaults are the production
ones (:mod:`tuner.cli.tune`: expected seconds per die, 1 % + 1 nW noise, two
seeds, the default tuning suite with two families held out).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from algorithms.errors import AligntuneError
from tuner.errors import StudyError
from tuner.eval.cost import DEFAULT_ESCAPE_COST_S, DEFAULT_FAILURE_COST_S
from tuner.eval.profiles import regime_score_bounds_au
from tuner.eval.regimes import ComputeMode, get_regime, regime_label
from tuner.optimize.problems import (
    DEFAULT_OBJECTIVES,
    FLAT_FIELDS,
    ArrayDies,
    ProblemSet,
    ScanSuite,
    WaferSet,
    problem_set,
)
from tuner.optimize.samplers import PRUNERS, SAMPLERS, check_choice, check_sampler
from tuner.optimize.split import Split, split_scenarios, training_order
from tuner.optimize.storage import default_heartbeat_s
from tuner.sim.physics import load_physics
from tuner.sim.probe_card import MeterNoise
from tuner.sim.scenarios import Scenario

__all__ = ["CONSTRAINED_SAMPLERS", "OBJECTIVES", "PRUNERS", "SAMPLERS", "ArrayDies",
           "ScanSuite", "Split", "StudyConfig", "WaferSet", "build_study_config",
           "load_scenarios", "split_scenarios", "training_order"]

OBJECTIVES = {
    ("score",): ["maximize"],
    ("expected_s",): ["minimize"],
    ("expected_s_per_wafer",): ["minimize"],  # wafer studies only
    ("success", "time"): ["maximize", "minimize"],
}
#: Samplers that use Optuna's constraints (``Trial.set_constraint``; ``constraints_func``
#: is deprecated since Optuna 5.0) to steer the search away from infeasible configs.
CONSTRAINED_SAMPLERS = ("tpe", "nsga2", "gp")


def _one_line(exc: ValidationError) -> AligntuneError:
    """The first problem of a :class:`ValidationError` as one line naming the value."""
    error = exc.errors()[0]
    cause = (error.get("ctx") or {}).get("error")
    if isinstance(cause, AligntuneError):  # raised by a validator: already one line
        return cause
    where = ".".join(str(part) for part in error["loc"]) or "study settings"
    return StudyError(f"{where}={error.get('input')!r}: {error['msg']}")


class StudyConfig(BaseModel):
    """Everything one ``aligntune tune`` invocation needs.

    The problem fields of earlier versions are accepted flat (``channels=8,
    train_dies=...``; ``wafer=True, wafer_dies=...``; ``scans_dir=..., holdout=...``)
    and folded into :attr:`problems` (:func:`tuner.optimize.problems.problem_set`).

    Attributes:
        algorithm: registered aligner name.
        regime: regime name (``HS-H`` ...).
        storage: Optuna storage URL or ``journal:PATH``.
        study_name: defaults to ``<algorithm>-<regime>``.
        sampler: one of :data:`SAMPLERS`.
        seed: seed of the sampler, of the hold-out choice and of a wafer campaign.
        problems: what the study tunes on: :class:`ScanSuite`, :class:`ArrayDies`
            or :class:`WaferSet` (discriminated by ``kind``).
        seeds: runs per scenario (seeds 0..n-1) for stochastic aligners, and for every
            aligner under meter noise (:attr:`noise`).
        objectives: ``("score",)``, ``("expected_s",)``, ``("success", "time")`` or,
            for wafers, ``("expected_s_per_wafer",)``; default per problem kind.
        pruner: one of :data:`PRUNERS` (single objective only).
        compute: how compute time enters alignment time (see :func:`tuner.eval.regimes.time_trace`).
        report_every: scenarios between intermediate reports to the pruner.
        score_bounds_au: ``(low, high)`` of the score; default per regime.
        heartbeat_s: RDB heartbeat interval (s); a trial silent for twice this is
            stale. Default :func:`default_heartbeat_s`.
        physics: piezo physics of the simulated card: ``ideal`` (the paper's),
            ``realistic`` or a YAML file (:func:`tuner.sim.physics.load_physics`).
        failure_cost_s: seconds charged per detected failed alignment in the
            expected seconds per die (:mod:`tuner.eval.cost`).
        escape_cost_s: seconds charged per undetected failed alignment (the
            aligner said ``ok``: the die is measured misaligned).
        min_success: when set, configs whose success lower bound (95 %) is below
            this fraction are infeasible (samplers of :data:`CONSTRAINED_SAMPLERS`).
        noise: meter noise ``(relative, absolute_w)`` on every measurement
            (:class:`tuner.sim.probe_card.MeterNoise`); ``(0, 0)`` is noiseless.
            Under noise every aligner runs ``seeds`` seeds (deterministic ones too).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    algorithm: str
    regime: str
    storage: str
    study_name: str | None = None
    sampler: str = "tpe"
    seed: int = 0
    problems: ProblemSet = Field(default_factory=ScanSuite)
    seeds: int = 1
    objectives: tuple[str, ...] = ("score",)
    pruner: str = "median"
    compute: ComputeMode = "measured"
    report_every: int = 9
    score_bounds_au: tuple[float, float] | None = None
    heartbeat_s: int = Field(default_factory=default_heartbeat_s)
    physics: str = "ideal"
    failure_cost_s: float = DEFAULT_FAILURE_COST_S
    escape_cost_s: float = DEFAULT_ESCAPE_COST_S
    min_success: float | None = None
    noise: tuple[float, float] = (0.0, 0.0)

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise _one_line(exc) from None

    @model_validator(mode="before")
    @classmethod
    def _fold_flat_fields(cls, data: Any) -> Any:
        """The flat problem keywords -> ``problems``; the problem kind's default objectives."""
        if not isinstance(data, dict):
            return data
        data = dict(data)
        flat = {key: data.pop(key) for key in (*FLAT_FIELDS, "wafer") if key in data}
        if "problems" not in data:
            data["problems"] = problem_set(**flat)
        if data.get("objectives") is None:
            problems = data["problems"]
            kind = problems.get("kind") if isinstance(problems, dict) else problems.kind
            data["objectives"] = DEFAULT_OBJECTIVES.get(kind or "scans", ("score",))
        return data

    # -- what the study's problems are -----------------------------------------------

    @property
    def scans_dir(self) -> Path | None:
        """The scan suite's folder (None: bundled scans, or not a scan study)."""
        return getattr(self.problems, "scans_dir", None)

    @property
    def truth(self) -> str:
        """The scan suite's ground truth (``generator`` for arrays and wafers)."""
        return getattr(self.problems, "truth", "generator")

    @property
    def holdout(self) -> int | tuple[str, ...]:
        """Scans (a count or names) or dies (names) held out; none for wafers."""
        return self.problems.holdout

    @property
    def holdout_families(self) -> int | tuple[str, ...]:
        return getattr(self.problems, "holdout_families", 0)

    def array_spec(self) -> Any:
        """The :class:`~tuner.sim.array_card.ArrayDieSpec` of an array study."""
        if not isinstance(self.problems, ArrayDies):
            raise StudyError(f"study {self.name!r} tunes on {self.problems.kind}; "
                             "expected an array study (--channels)")
        return self.problems.spec()

    def wafer_settings(self) -> dict[str, Any] | None:
        """What a wafer study's trials depend on (stored in the study; None: not a wafer study)."""
        return self.problems.wafer_settings(self.seed)

    def fresh_split(self, problems: list[Any]) -> Split:
        """The training / held-out split of a new study's problems."""
        return self.problems.split(problems, self.seed)

    # -- derived values --------------------------------------------------------------

    @property
    def noisy(self) -> bool:
        """True when the meter adds noise to measurements."""
        return any(v > 0.0 for v in self.noise)

    def meter_noise(self) -> MeterNoise | None:
        """The stage's :class:`MeterNoise` (None when noiseless)."""
        return MeterNoise(*self.noise) if self.noisy else None

    def run_seeds(self, stochastic: bool) -> range:
        """Seeds each scenario runs: all ``seeds`` when stochastic or noisy, else seed 0."""
        return range(self.seeds) if (stochastic or self.noisy) else range(1)

    @property
    def name(self) -> str:
        return self.study_name or f"{self.algorithm}-{regime_label(self.regime)}"

    @property
    def bounds_au(self) -> tuple[float, float]:
        return self.score_bounds_au or regime_score_bounds_au(get_regime(self.regime))

    # -- the checks ------------------------------------------------------------------

    def validate(self) -> None:  # type: ignore[override]  # BaseModel.validate is deprecated
        """Raise a one-line error for the first bad value (the one place they are checked)."""
        from algorithms import REGISTRY

        REGISTRY[self.algorithm]
        get_regime(self.regime)
        check_choice("pruner", self.pruner, PRUNERS)
        check_sampler(self.sampler, len(self.objectives) > 1)
        self.problems.check(self)
        if tuple(self.objectives) not in OBJECTIVES:
            raise StudyError(
                f"objectives {','.join(self.objectives)!r} are not supported; "
                "expected 'expected_s', 'score' or 'success,time'"
            )
        self._check_numbers()
        load_physics(self.physics)  # PhysicsConfigError names the value
        if self.min_success is not None and self.sampler not in CONSTRAINED_SAMPLERS:
            raise StudyError(
                f"--min-success needs a sampler that handles constraints; sampler "
                f"{self.sampler!r} does not, expected one of {', '.join(CONSTRAINED_SAMPLERS)}"
            )

    def _check_numbers(self) -> None:
        if self.seeds < 1:
            raise StudyError(f"seeds={self.seeds}; expected an integer >= 1")
        if self.heartbeat_s < 1:
            raise StudyError(f"heartbeat_s={self.heartbeat_s}; expected an integer >= 1")
        if self.report_every < 1:
            raise StudyError(f"report_every={self.report_every}; expected an integer >= 1")
        for label, cost in (("failure_cost_s", self.failure_cost_s),
                            ("escape_cost_s", self.escape_cost_s)):
            if not (math.isfinite(cost) and cost >= 0.0):
                raise StudyError(f"{label}={cost!r}; expected seconds >= 0")
        if not all(math.isfinite(v) and v >= 0.0 for v in self.noise):
            raise StudyError(f"noise={self.noise!r}; expected REL,ABS_W, both >= 0")
        if self.min_success is not None and not (
                math.isfinite(self.min_success) and 0.0 <= self.min_success <= 1.0):
            raise StudyError(f"min_success={self.min_success!r}; expected a fraction in [0, 1]")


def build_study_config(algorithm: str, regime: str, storage: str, *,
                       margin_v: float | None = None, production: bool = False,
                       check: bool = True, **fields: Any) -> StudyConfig:
    """A checked :class:`StudyConfig`: what ``aligntune tune`` and ``bench/`` build.

    Args:
        algorithm: registered aligner name.
        regime: regime name; ``HS-A@M`` (or ``margin_v``) sets an approach margin.
        storage: Optuna storage URL or ``journal:PATH``.
        margin_v: approach margin (V) for an approach regime (ignored for the others):
            the regime becomes e.g. ``HS-A@24``, scored with the base regime's bounds.
        production: start from ``aligntune tune``'s defaults (:func:`tune_defaults`)
            instead of the model's paper-faithful ones; ``fields`` override them.
        check: run :meth:`StudyConfig.validate` (the default).
        **fields: any other :class:`StudyConfig` field, or the flat problem keywords.

    Raises:
        AligntuneError: the first bad value, in one line.
    """
    from tuner.eval.profiles import DEFAULT_SCORE_BOUNDS_AU
    from tuner.eval.regimes import base_regime_name, with_margin

    if production:
        fields = {**tune_defaults(wafer=bool(fields.get("wafer"))), **fields}
    if margin_v is not None and get_regime(regime).hysteresis == "approach":
        regime = with_margin(regime, margin_v)
    base = base_regime_name(regime)
    if base != regime:  # an approach margin override: score with the base regime's bounds
        regime = get_regime(regime).name
        fields["score_bounds_au"] = DEFAULT_SCORE_BOUNDS_AU.get(base)
    config = StudyConfig(algorithm=algorithm, regime=regime, storage=storage, **fields)
    if check:
        config.validate()
    return config


def tune_defaults(wafer: bool = False) -> dict[str, Any]:
    """``aligntune tune``'s defaults as fields (:mod:`tuner.optimize.defaults`).

    Expected seconds per die (a wafer study: its own objective), 1 % + 1 nW meter
    noise, two seeds, the default tuning suite with two generated families held out.
    """
    from tuner.optimize import defaults as d
    from tuner.sim.world_files import default_suite_dir

    fields: dict[str, Any] = {"noise": d.DEFAULT_TUNE_NOISE, "seeds": d.DEFAULT_TUNE_SEEDS,
                              "holdout_families": d.DEFAULT_HOLDOUT_FAMILIES,
                              "scans_dir": default_suite_dir()}
    if not wafer:
        fields["objectives"] = (d.DEFAULT_TUNE_OBJECTIVE,)
    return fields


def load_scenarios(config: StudyConfig) -> list[Scenario]:
    """The problems the study tunes on (scenarios, array dies, or none for wafers)."""
    return config.problems.load()
