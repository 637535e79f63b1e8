"""What a study is asked to do: :class:`StudyConfig`, and the training / held-out split.

A study is one aligner x one regime. The split holds out whole scans (the nine
windows of one scan are correlated), chosen with the study's seed or by name;
on a suite with a ``manifest.yaml`` (:mod:`tuner.sim.world`) it first holds out
whole *families* of dies (:func:`tuner.sim.world_files.split_by_family`), so the
held-out figure measures kinds of die the tuner never saw.

The dataclass defaults are the paper-faithful study (score objective, noiseless
card, the bundled eight scans); ``aligntune tune``'s defaults are the production
ones (:mod:`tuner.cli.tune`: expected seconds per die, 1 % + 1 nW noise, two
seeds, the default tuning suite with two families held out).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from algorithms.errors import ConfigError
from tuner.errors import StudyError
from tuner.eval.cost import DEFAULT_ESCAPE_COST_S, DEFAULT_FAILURE_COST_S
from tuner.eval.profiles import regime_score_bounds_au
from tuner.eval.regimes import ComputeMode, get_regime, regime_label
from tuner.optimize.samplers import PRUNERS, SAMPLERS, check_choice
from tuner.optimize.speed import SpeedSettings
from tuner.optimize.storage import default_heartbeat_s
from tuner.sim.physics import load_physics
from tuner.sim.probe_card import MeterNoise
from tuner.sim.scenarios import Scenario, build_suite

OBJECTIVES = {
    ("score",): ["maximize"],
    ("expected_s",): ["minimize"],
    ("expected_s_per_wafer",): ["minimize"],  # wafer studies only (``wafer=True``)
    ("success", "time"): ["maximize", "minimize"],
}
#: Samplers that use Optuna's constraints (``Trial.set_constraint``; ``constraints_func``
#: is deprecated since Optuna 5.0) to steer the search away from infeasible configs.
CONSTRAINED_SAMPLERS = ("tpe", "nsga2", "gp")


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
        seeds: runs per scenario (seeds 0..n-1) for stochastic aligners, and for every
            aligner under meter noise (:attr:`noise`).
        objectives: ``("score",)`` or ``("success", "time")``.
        pruner: one of :data:`PRUNERS` (single objective only).
        compute: how compute time enters alignment time (see :func:`tuner.eval.regimes.time_trace`).
        report_every: scenarios between intermediate reports to the pruner.
        score_bounds_au: ``(low, high)`` of the score; default per regime.
        heartbeat_s: RDB heartbeat interval (s); a trial silent for twice this is
            stale. Default :func:`default_heartbeat_s`.
        physics: piezo physics of the simulated card: ``ideal`` (the paper's),
            ``realistic`` or a YAML file (:func:`tuner.sim.physics.load_physics`).
        channels: fiber array of this many channels (None: single fibre,
            the scan suite). With it the problems are seeded dies of the array card:
            ``train_dies`` to train on, ``heldout_dies`` held out (the hold-out is
            those dies, whatever ``holdout`` says).
        die_rotation_mrad: with ``channels``: die rotation range (+- mrad).
        loopback: with ``channels``: ``per_channel`` or ``pairs`` readings.
        train_dies: with ``channels``: die seeds ``(first, last)``, inclusive.
        heldout_dies: with ``channels``: held-out die seeds ``(first, last)``, inclusive.
        failure_cost_s: seconds charged per detected failed alignment in the
            expected seconds per die (:mod:`tuner.eval.cost`).
        escape_cost_s: seconds charged per undetected failed alignment (the
            aligner said ``ok``: the die is measured misaligned).
        min_success: when set, configs whose success lower bound (95 %) is below
            this fraction are infeasible (samplers of :data:`CONSTRAINED_SAMPLERS`).
        noise: meter noise ``(relative, absolute_w)`` on every measurement
            (:class:`tuner.sim.probe_card.MeterNoise`); ``(0, 0)`` is noiseless.
            Under noise every aligner runs ``seeds`` seeds (deterministic ones too).
        holdout_families: on a suite with a manifest, families held out whole:
            a count (chosen with ``seed`` among the generated families) or names.
            Ignored (count) or refused (names) on a folder without a manifest.
        truth: ground truth of a generated world, ``generator`` or ``scan``
            (:func:`tuner.sim.scenarios.build_suite`).
        wafer: tune for wafer runs: the problems are simulated wafers
            (:func:`tuner.wafer.campaign.run_wafer`, campaign seed ``seed``),
            training wafers ``0..train_wafers-1``, held-out wafers
            ``1000..1000+heldout_wafers-1``; the objective is expected seconds per
            wafer (``objectives=("expected_s_per_wafer",)``). The wafer's own die
            noise applies (``noise`` and ``seeds`` are not used).
        wafer_dies: with ``wafer``: dies per wafer (the first of the probe order).
        train_wafers: with ``wafer``: training wafers.
        heldout_wafers: with ``wafer``: held-out wafers (scored, never optimised).
        prior: with ``wafer``: the spatial prior, ``none``, ``affine`` or ``gp``.
        speed: bound pruning, run caps and held-out policy
            (:class:`tuner.optimize.speed.SpeedSettings`; off by default).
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
    failure_cost_s: float = DEFAULT_FAILURE_COST_S
    escape_cost_s: float = DEFAULT_ESCAPE_COST_S
    min_success: float | None = None
    noise: tuple[float, float] = (0.0, 0.0)
    holdout_families: int | tuple[str, ...] = 0
    truth: str = "generator"
    wafer: bool = False
    wafer_dies: int = 50
    train_wafers: int = 2
    heldout_wafers: int = 1
    prior: str = "affine"
    speed: SpeedSettings = field(default_factory=SpeedSettings)

    def wafer_settings(self) -> dict[str, Any] | None:
        """What a wafer study's trials depend on (stored in the study; None: not a wafer study)."""
        if not self.wafer:
            return None
        return {"dies": self.wafer_dies, "train_wafers": self.train_wafers,
                "heldout_wafers": self.heldout_wafers, "prior": self.prior,
                "campaign_seed": self.seed}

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

    def validate(self) -> None:
        """Raise a one-line error for the first bad value."""
        from algorithms import REGISTRY

        REGISTRY[self.algorithm]
        get_regime(self.regime)
        check_choice("sampler", self.sampler, SAMPLERS)
        check_choice("pruner", self.pruner, PRUNERS)
        if self.wafer:
            self._validate_wafer()
        elif tuple(self.objectives) == ("expected_s_per_wafer",):
            raise StudyError("objective 'expected_s_per_wafer' needs a wafer study (--wafer)")
        if tuple(self.objectives) not in OBJECTIVES:
            raise StudyError(
                f"objectives {','.join(self.objectives)!r} are not supported; "
                "expected 'expected_s', 'score' or 'success,time'"
            )
        if self.seeds < 1:
            raise StudyError(f"seeds={self.seeds}; expected an integer >= 1")
        if self.heartbeat_s < 1:
            raise StudyError(f"heartbeat_s={self.heartbeat_s}; expected an integer >= 1")
        load_physics(self.physics)  # PhysicsConfigError names the value
        if not (math.isfinite(self.failure_cost_s) and self.failure_cost_s >= 0.0):
            raise StudyError(f"failure_cost_s={self.failure_cost_s!r}; expected seconds >= 0")
        if not (math.isfinite(self.escape_cost_s) and self.escape_cost_s >= 0.0):
            raise StudyError(f"escape_cost_s={self.escape_cost_s!r}; expected seconds >= 0")
        if len(self.noise) != 2 or not all(math.isfinite(v) and v >= 0.0 for v in self.noise):
            raise StudyError(f"noise={self.noise!r}; expected REL,ABS_W, both >= 0")
        if self.min_success is not None:
            if not (math.isfinite(self.min_success) and 0.0 <= self.min_success <= 1.0):
                raise StudyError(f"min_success={self.min_success!r}; expected a fraction in [0, 1]")
            if self.sampler not in CONSTRAINED_SAMPLERS:
                raise StudyError(
                    f"--min-success needs a sampler that handles constraints; sampler "
                    f"{self.sampler!r} does not, expected one of {', '.join(CONSTRAINED_SAMPLERS)}"
                )
        self._validate_array()

    def _validate_wafer(self) -> None:
        from algorithms import REGISTRY
        from tuner.sim.wafer import WaferParams, die_map
        from tuner.wafer.predictor import PRIORS

        if tuple(self.objectives) != ("expected_s_per_wafer",):
            raise StudyError(f"objectives {','.join(self.objectives)!r} with --wafer; a wafer "
                             "study minimises expected seconds per wafer (expected_s_per_wafer)")
        if self.min_success is not None:
            raise StudyError(f"--min-success {self.min_success:g} with --wafer: a wafer study "
                             "charges failures through --failure-cost-s; expected no --min-success")
        if self.channels is not None:
            raise StudyError(f"--wafer with --channels {self.channels}: wafer runs are "
                             "single-fibre; expected no --channels")
        kind = REGISTRY[self.algorithm].stage_kind
        if kind != "single":
            raise StudyError(f"--wafer: aligner {self.algorithm!r} drives a {kind!r} stage; "
                             f"expected one of {', '.join(REGISTRY.of_kind('single'))}")
        available = len(die_map(WaferParams()))
        if not 1 <= self.wafer_dies <= available:
            raise StudyError(f"--wafer-dies {self.wafer_dies}; expected 1-{available} "
                             "(the wafer's dies)")
        if not 1 <= self.train_wafers < 1000:
            raise StudyError(f"--wafers {self.train_wafers}; expected 1-999 training wafers")
        if self.heldout_wafers < 0:
            raise StudyError(f"--heldout-wafers {self.heldout_wafers}; expected an integer >= 0")
        if self.prior not in PRIORS:
            raise StudyError(f"--prior {self.prior!r}; expected one of {', '.join(PRIORS)}")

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
    """Training and held-out scenarios, split by whole scans (and whole families)."""

    train: list[Scenario]
    heldout: list[Scenario]
    heldout_families: list[str] = field(default_factory=list)

    @property
    def train_datasets(self) -> list[str]:
        return sorted({s.dataset for s in self.train})

    @property
    def heldout_datasets(self) -> list[str]:
        return sorted({s.dataset for s in self.heldout})


def split_scenarios(
    scenarios: Sequence[Scenario], holdout: int | Sequence[str], seed: int,
    holdout_families: int | Sequence[str] = 0, scans_dir: Path | None = None,
) -> Split:
    """Hold out whole families (suites with a manifest), then whole scans.

    Args:
        scenarios: the suite.
        holdout: scans to hold out besides the families: a count chosen with
            ``seed``, or dataset names.
        seed: seed of both choices.
        holdout_families: families held out whole: a count chosen with ``seed``
            among the generated families (never ``bundled``), or names. Needs
            ``scans_dir`` with a ``manifest.yaml``; without one a count is ignored
            (today's scan split) and names are refused.
        scans_dir: the suite's folder (None: the bundled scans, no manifest).
    """
    manifest = _manifest(scans_dir)
    if manifest is None:
        if not isinstance(holdout_families, int) and holdout_families:
            raise StudyError(
                f"--holdout-families {','.join(holdout_families)}: "
                f"{scans_dir or 'the bundled scans'}"
                " has no manifest.yaml naming families; expected a folder written by "
                "'aligntune scans generate' (or the default tuning suite)"
            )
        return _split_scans(scenarios, holdout, seed)
    return _split_families(scenarios, manifest, holdout, seed, holdout_families)


def _manifest(scans_dir: Path | None) -> list[dict[str, Any]] | None:
    from tuner.sim.world_files import MANIFEST_NAME, read_manifest

    if scans_dir is None or not (Path(scans_dir) / MANIFEST_NAME).is_file():
        return None
    return read_manifest(scans_dir)


def _split_families(scenarios: Sequence[Scenario], manifest: list[dict[str, Any]],
                    holdout: int | Sequence[str], seed: int,
                    holdout_families: int | Sequence[str]) -> Split:
    from tuner.sim.world import WorldError
    from tuner.sim.world_files import split_by_family

    present = {s.dataset for s in scenarios}
    rows = [r for r in manifest if str(r["dataset"]) in present]
    if isinstance(holdout_families, int):
        generated = sorted({str(r["family"]) for r in rows} - {"bundled"})
        if not 0 <= holdout_families < max(len(generated), 1):
            raise StudyError(
                f"holdout_families={holdout_families}; expected 0 to {max(len(generated) - 1, 0)} "
                f"(the suite has {len(generated)} generated families)"
            )
        families = sorted(np.random.default_rng([seed, 7]).choice(
            generated, holdout_families, replace=False)) if holdout_families else []
    else:
        families = list(holdout_families)
    try:
        split = split_by_family(rows, families, holdout, seed)
    except WorldError as exc:
        raise StudyError(str(exc)) from None
    chosen = set(split.heldout)
    return Split(train=[s for s in scenarios if s.dataset not in chosen],
                 heldout=[s for s in scenarios if s.dataset in chosen],
                 heldout_families=[str(f) for f in split.heldout_families])


def _split_scans(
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
    """The suite the study tunes on (the default tuning suite is written on first use)."""
    from tuner.sim.world_files import default_suite_dir, ensure_tuning_suite

    if config.scans_dir is not None and Path(config.scans_dir) == default_suite_dir():
        ensure_tuning_suite()
    """The suite the study tunes on (an array study: its training and held-out dies)."""
    if config.wafer:  # the problems are wafers (tuner.optimize.wafer_objective)
        return []
    if config.channels is not None:
        from tuner.eval.arrays import array_problems

        seeds = [seed for first, last in (config.train_dies, config.heldout_dies)
                 for seed in range(first, last + 1)]
        return array_problems(seeds, config.array_spec())  # type: ignore[return-value]
    scenarios = build_suite(config.scans_dir, truth=config.truth)
    if not scenarios:
        raise ConfigError(f"no scenarios in {config.scans_dir}")
    return scenarios
