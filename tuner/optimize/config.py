"""What a study is asked to do: :class:`StudyConfig`, and the training / held-out split.

A study is one aligner x one regime. The split holds out whole scans (the nine
windows of one scan are correlated), chosen with the study's seed or by name.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from algorithms.errors import ConfigError
from tuner.errors import StudyError
from tuner.eval.profiles import DEFAULT_SCORE_BOUNDS_AU
from tuner.eval.regimes import ComputeMode, get_regime
from tuner.optimize.samplers import PRUNERS, SAMPLERS, check_choice
from tuner.optimize.storage import default_heartbeat_s
from tuner.sim.scenarios import Scenario, build_suite
from tuner.sim.physics import load_physics


OBJECTIVES = {("score",): ["maximize"], ("success", "time"): ["maximize", "minimize"]}


@dataclass(frozen=True)
class StudyConfig:
    """Everything one ``aligntune tune`` invocation needs.

    Attributes:
        algorithm: registered aligner name.
        regime: regime name (``HS-H`` ...).
        storage: Optuna storage URL or ``journal:PATH``.
        study_name: defaults to ``<algorithm>-<regime>``.
        sampler: one of :data:`SAMPLERS`.
        seed: seed of the sampler and of the hold-out choice.
        scans_dir: folder of scan CSVs (None: the bundled scans).
        holdout: number of whole scans to hold out (chosen with ``seed``), or their names.
        seeds: runs per scenario for stochastic aligners (seeds 0..n-1).
        objectives: ``("score",)`` or ``("success", "time")``.
        pruner: one of :data:`PRUNERS` (single objective only).
        compute: how compute time enters alignment time (see :func:`tuner.eval.regimes.time_trace`).
        report_every: scenarios between intermediate reports to the pruner.
        score_bounds_au: ``(low, high)`` of the score; default per regime.
        heartbeat_s: RDB heartbeat interval (s); a trial silent for twice this is
            stale. Default :func:`default_heartbeat_s`.
        physics: piezo physics of the simulated card: ``ideal`` (the paper's),
            ``realistic`` or a YAML file (:func:`tuner.sim.physics.load_physics`).
        channels: fiber array of this many channels (issue 18; None: single fibre,
            the scan suite). With it the problems are seeded dies of the array card:
            ``train_dies`` to train on, ``heldout_dies`` held out (the hold-out is
            those dies, whatever ``holdout`` says).
        die_rotation_mrad: with ``channels``: die rotation range (+- mrad).
        loopback: with ``channels``: ``per_channel`` or ``pairs`` readings.
        train_dies: with ``channels``: die seeds ``(first, last)``, inclusive.
        heldout_dies: with ``channels``: held-out die seeds ``(first, last)``, inclusive.
    """

    algorithm: str
    regime: str
    storage: str
    study_name: str | None = None
    sampler: str = "tpe"
    seed: int = 0
    scans_dir: Path | None = None
    holdout: int | tuple[str, ...] = 2
    seeds: int = 1
    objectives: tuple[str, ...] = ("score",)
    pruner: str = "median"
    compute: ComputeMode = "measured"
    report_every: int = 9
    score_bounds_au: tuple[float, float] | None = None
    heartbeat_s: int = field(default_factory=default_heartbeat_s)
    physics: str = "ideal"
    channels: int | None = None
    die_rotation_mrad: float = 5.0
    loopback: str = "per_channel"
    train_dies: tuple[int, int] = (0, 35)
    heldout_dies: tuple[int, int] = (1000, 1035)

    def __post_init__(self) -> None:
        if self.channels is not None:  # the held-out dies are the hold-out
            first, last = self.heldout_dies
            object.__setattr__(
                self, "holdout", tuple(f"die_{seed:04d}" for seed in range(first, last + 1))
            )

    def array_spec(self) -> object:
        """The :class:`~tuner.sim.array_card.ArrayDieSpec` of an array study."""
        from tuner.sim.array_card import ArrayDieSpec

        return ArrayDieSpec(channels=self.channels, max_rotation_mrad=self.die_rotation_mrad,
                            loopback=self.loopback)

    @property
    def name(self) -> str:
        return self.study_name or f"{self.algorithm}-{self.regime}"

    @property
    def bounds_au(self) -> tuple[float, float]:
        return self.score_bounds_au or DEFAULT_SCORE_BOUNDS_AU[self.regime]

    def validate(self) -> None:
        """Raise a one-line error for the first bad value."""
        from algorithms import REGISTRY

        REGISTRY[self.algorithm]
        get_regime(self.regime)
        check_choice("sampler", self.sampler, SAMPLERS)
        check_choice("pruner", self.pruner, PRUNERS)
        if tuple(self.objectives) not in OBJECTIVES:
            raise StudyError(
                f"objectives {','.join(self.objectives)!r} are not supported; "
                "expected 'score' or 'success,time'"
            )
        if self.seeds < 1:
            raise StudyError(f"seeds={self.seeds}; expected an integer >= 1")
        if self.heartbeat_s < 1:
            raise StudyError(f"heartbeat_s={self.heartbeat_s}; expected an integer >= 1")
        load_physics(self.physics)  # PhysicsConfigError names the value
        self._validate_array()

    def _validate_array(self) -> None:
        from algorithms import REGISTRY

        kind = REGISTRY[self.algorithm].stage_kind
        if self.channels is None:
            if kind == "array":
                raise StudyError(f"aligner {self.algorithm!r} drives a fiber array; "
                                 "give --channels N (N >= 1)")
            return
        if self.channels > 1 and kind != "array":
            raise StudyError(f"--channels {self.channels}: aligner {self.algorithm!r} is "
                             f"single-stage; expected an array aligner "
                             f"({', '.join(REGISTRY.of_kind('array'))})")
        if not load_physics(self.physics).is_ideal:
            raise StudyError(f"physics {self.physics!r} with --channels {self.channels}: the "
                             "array card has ideal physics only; expected 'ideal'")
        for label, (first, last) in (("train", self.train_dies), ("held-out", self.heldout_dies)):
            if not 0 <= first <= last:
                raise StudyError(f"{label} dies {first}-{last}; expected a seed range A-B "
                                 "with 0 <= A <= B")
        if max(self.train_dies[0], self.heldout_dies[0]) <= min(self.train_dies[1],
                                                                 self.heldout_dies[1]):
            raise StudyError(f"train dies {self.train_dies[0]}-{self.train_dies[1]} overlap "
                             f"held-out dies {self.heldout_dies[0]}-{self.heldout_dies[1]}; "
                             "expected disjoint ranges")
        from pydantic import ValidationError

        try:
            self.array_spec()
        except ValidationError as exc:
            raise StudyError(f"array options (channels {self.channels}, die rotation "
                             f"{self.die_rotation_mrad} mrad, loopback {self.loopback!r}): "
                             f"{exc.errors()[0]['msg']}") from None


@dataclass(frozen=True)
class Split:
    """Training and held-out scenarios, split by whole scans."""

    train: list[Scenario]
    heldout: list[Scenario]

    @property
    def train_datasets(self) -> list[str]:
        return sorted({s.dataset for s in self.train})

    @property
    def heldout_datasets(self) -> list[str]:
        return sorted({s.dataset for s in self.heldout})


def split_scenarios(
    scenarios: Sequence[Scenario], holdout: int | Sequence[str], seed: int
) -> Split:
    """Hold out whole scans: ``holdout`` of them chosen with ``seed``, or by name."""
    datasets = sorted({s.dataset for s in scenarios})
    if isinstance(holdout, int):
        if not 0 <= holdout < len(datasets):
            raise StudyError(
                f"holdout={holdout} scans; expected 0 to {len(datasets) - 1} "
                f"(the suite has {len(datasets)})"
            )
        chosen = set(np.random.default_rng(seed).choice(datasets, holdout, replace=False))
    else:
        chosen = set(holdout)
        unknown = chosen - set(datasets)
        if unknown:
            raise StudyError(
                f"holdout scans {sorted(unknown)} are not in the suite; expected some of {datasets}"
            )
        if chosen == set(datasets):
            raise StudyError("holdout leaves no scan to train on; hold out fewer")
    train = [s for s in scenarios if s.dataset not in chosen]
    heldout = [s for s in scenarios if s.dataset in chosen]
    return Split(train=train, heldout=heldout)


def training_order(scenarios: Sequence[Scenario], seed: int) -> list[Scenario]:
    """A fixed shuffle, so each intermediate report covers a mix of scans."""
    order = np.random.default_rng(seed).permutation(len(scenarios))
    return [scenarios[i] for i in order]


def load_scenarios(config: StudyConfig) -> list[Scenario]:
    """The suite the study tunes on (an array study: its training and held-out dies)."""
    if config.channels is not None:
        from tuner.eval.arrays import array_problems

        seeds = [seed for first, last in (config.train_dies, config.heldout_dies)
                 for seed in range(first, last + 1)]
        return array_problems(seeds, config.array_spec())  # type: ignore[return-value]
    scenarios = build_suite(config.scans_dir)
    if not scenarios:
        raise ConfigError(f"no scenarios in {config.scans_dir}")
    return scenarios
