"""What a study tunes on: one of three problem sets, told apart by their ``kind``.

- :class:`ScanSuite` (``scans``): the scan scenarios of a folder (or the bundled
  eight), split by whole scans and whole families.
- :class:`ArrayDies` (``arrays``): seeded dies of the simulated fiber-array card,
  a training and a held-out seed range.
- :class:`WaferSet` (``wafers``): simulated wafers of a campaign; training wafers
  ``0..train_wafers-1``, held-out wafers from :data:`HELDOUT_WAFER_BASE`.

Each knows its own checks (:meth:`check`, given the study), how to load its
problems (:meth:`load`) and how to split them (:meth:`split`); a study
dispatches on its problem set instead of carrying mode flags. The flat
keyword form of earlier versions (``channels=8``, ``wafer=True``, ...) is folded
into one problem set by :func:`problem_set`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

from tuner.errors import StudyError
from tuner.optimize.split import Split, split_scenarios

#: First wafer number of the held-out wafers (training wafers count from 0).
HELDOUT_WAFER_BASE = 1000

_FROZEN = ConfigDict(frozen=True, extra="forbid")


def check_stage_kinds(names: Sequence[str], channels: int | None) -> None:
    """Refuse a single-stage aligner on an array of ``channels`` > 1, and an array
    aligner without ``--channels`` (one line naming the value).

    Raises:
        StudyError: the first aligner that cannot drive the requested card.
    """
    from algorithms import REGISTRY

    for name in names:
        kind = REGISTRY[name].stage_kind
        if channels is not None and channels > 1 and kind != "array":
            raise StudyError(f"--channels {channels}: aligner {name!r} is single-stage; "
                             f"expected an array aligner ({', '.join(REGISTRY.of_kind('array'))})")
        if channels is None and kind == "array":
            raise StudyError(f"aligner {name!r} drives a fiber array; give --channels N (N >= 1)")


class ScanSuite(BaseModel):
    """Scan scenarios, split by whole scans (and whole families on a suite with a manifest).

    Attributes:
        scans_dir: folder of scan CSVs (None: the bundled scans).
        holdout: number of whole scans to hold out (chosen with the study's seed), or names.
        holdout_families: on a suite with a manifest, families held out whole: a count
            (chosen with the seed among the generated families) or names. Ignored (count)
            or refused (names) on a folder without a manifest.
        truth: ground truth of a generated world, ``generator`` or ``scan``
            (:func:`tuner.sim.scenarios.build_suite`).
    """

    model_config = _FROZEN
    kind: Literal["scans"] = "scans"
    scans_dir: Path | None = None
    holdout: int | tuple[str, ...] = 2
    holdout_families: int | tuple[str, ...] = 0
    truth: str = "generator"

    #: The problems are scenario runs (profiled in the parent run).
    scenario_runs: ClassVar[bool] = True

    def check(self, config: Any) -> None:
        """Refuse an array aligner and the wafer objective."""
        _refuse_wafer_objective(config.objectives)
        check_stage_kinds([config.algorithm], None)

    def load(self) -> list[Any]:
        """The suite (the default tuning suite is written on first use)."""
        from algorithms.errors import ConfigError
        from tuner.sim.scenarios import build_suite
        from tuner.sim.world_files import default_suite_dir, ensure_tuning_suite

        if self.scans_dir is not None and Path(self.scans_dir) == default_suite_dir():
            ensure_tuning_suite()
        scenarios = build_suite(self.scans_dir, truth=self.truth)
        if not scenarios:
            raise ConfigError(f"no scenarios in {self.scans_dir}")
        return scenarios

    def split(self, problems: Sequence[Any], seed: int) -> Split:
        return split_scenarios(problems, self.holdout, seed, self.holdout_families,
                               self.scans_dir)

    def wafer_settings(self, seed: int) -> None:
        return None


class ArrayCard(BaseModel):
    """The simulated fiber-array card: channels, die rotation range, loopback readings."""

    model_config = _FROZEN
    channels: int
    die_rotation_mrad: float = 5.0
    loopback: str = "per_channel"

    def spec(self) -> Any:
        """The :class:`~tuner.sim.array_card.ArrayDieSpec` (one-line StudyError if invalid)."""
        from pydantic import ValidationError

        from tuner.sim.array_card import ArrayDieSpec

        try:
            return ArrayDieSpec(channels=self.channels, max_rotation_mrad=self.die_rotation_mrad,
                                loopback=self.loopback)
        except ValidationError as exc:
            raise StudyError(f"array options (--channels {self.channels}, --die-rotation-mrad "
                             f"{self.die_rotation_mrad}, --loopback {self.loopback}): "
                             f"{exc.errors()[0]['msg']}") from None

    def check_card(self, algorithms: Sequence[str], physics: str) -> None:
        """Aligners that drive this card, ideal physics, valid array options."""
        from tuner.sim.physics import load_physics

        check_stage_kinds(algorithms, self.channels)
        if not load_physics(physics).is_ideal:
            raise StudyError(f"--physics {physics!r} with --channels {self.channels}: the array "
                             "card has ideal physics only; expected --physics ideal")
        self.spec()


class ArrayDies(ArrayCard):
    """Seeded dies of the array card: ``train_dies`` to train on, ``heldout_dies`` held out.

    Attributes:
        channels: fibres in the array.
        die_rotation_mrad: die rotation range (+- mrad).
        loopback: ``per_channel`` or ``pairs`` readings.
        train_dies: training die seeds ``(first, last)``, inclusive.
        heldout_dies: held-out die seeds ``(first, last)``, inclusive (the hold-out).
    """

    kind: Literal["arrays"] = "arrays"
    train_dies: tuple[int, int] = (0, 35)
    heldout_dies: tuple[int, int] = (1000, 1035)

    scenario_runs: ClassVar[bool] = True

    @property
    def holdout(self) -> tuple[str, ...]:
        """The held-out dies' names (the hold-out of an array study)."""
        first, last = self.heldout_dies
        return tuple(f"die_{seed:04d}" for seed in range(first, last + 1))

    def check(self, config: Any) -> None:
        """Die ranges, the aligner, physics and array options."""
        _refuse_wafer_objective(config.objectives)
        self.check_card([config.algorithm], config.physics)
        for label, (first, last) in (("train", self.train_dies), ("held-out", self.heldout_dies)):
            if not 0 <= first <= last:
                raise StudyError(f"{label} dies {first}-{last}; expected a seed range A-B "
                                 "with 0 <= A <= B")
        (a, b), (c, d) = self.train_dies, self.heldout_dies
        if max(a, c) <= min(b, d):
            raise StudyError(f"train dies {a}-{b} overlap held-out dies {c}-{d}; "
                             "expected disjoint ranges")

    def load(self) -> list[Any]:
        """The training and held-out dies."""
        from tuner.eval.arrays import array_problems

        seeds = [seed for first, last in (self.train_dies, self.heldout_dies)
                 for seed in range(first, last + 1)]
        return array_problems(seeds, self.spec())

    def split(self, problems: Sequence[Any], seed: int) -> Split:
        return split_scenarios(problems, self.holdout, seed)

    def wafer_settings(self, seed: int) -> None:
        return None


class WaferSet(BaseModel):
    """Simulated wafers (:func:`tuner.wafer.campaign.run_wafer`, campaign seed = the study's).

    The objective is expected seconds per wafer; the wafer's own die noise applies
    (the study's ``noise`` and ``seeds`` are not used).

    Attributes:
        dies: dies per wafer (the first of the probe order).
        train_wafers: training wafers ``0..train_wafers-1``.
        heldout_wafers: held-out wafers (scored, never optimised).
        prior: the spatial prior, ``none``, ``affine`` or ``gp``.
    """

    model_config = _FROZEN
    kind: Literal["wafers"] = "wafers"
    dies: int = 50
    train_wafers: int = 2
    heldout_wafers: int = 1
    prior: str = "affine"

    #: Die rows of wafers are not scenario runs to profile.
    scenario_runs: ClassVar[bool] = False
    holdout: ClassVar[tuple[str, ...]] = ()

    def check(self, config: Any) -> None:
        """The wafer objective, no success constraint, a single-stage aligner, sizes, prior."""
        from algorithms import REGISTRY
        from tuner.sim.wafer import WaferParams, die_map
        from tuner.wafer.predictor import PRIORS

        if tuple(config.objectives) != ("expected_s_per_wafer",):
            raise StudyError(f"--wafer with objective {','.join(config.objectives)!r}: a wafer "
                             "study minimises expected seconds per wafer (expected_s_per_wafer); "
                             "expected no --objective/--objectives")
        if config.min_success is not None:
            raise StudyError(f"--min-success {config.min_success:g} with --wafer: a wafer study "
                             "charges failures through --failure-cost-s; expected no --min-success")
        kind = REGISTRY[config.algorithm].stage_kind
        if kind != "single":
            raise StudyError(f"--wafer: aligner {config.algorithm!r} drives a {kind!r} stage; "
                             f"expected one of {', '.join(REGISTRY.of_kind('single'))}")
        available = len(die_map(WaferParams()))
        if not 1 <= self.dies <= available:
            raise StudyError(f"--wafer-dies {self.dies}; expected 1-{available} (the wafer's dies)")
        if not 1 <= self.train_wafers < HELDOUT_WAFER_BASE:
            raise StudyError(f"--wafers {self.train_wafers}; expected 1-999 training wafers")
        if self.heldout_wafers < 0:
            raise StudyError(f"--heldout-wafers {self.heldout_wafers}; expected an integer >= 0")
        if self.prior not in PRIORS:
            raise StudyError(f"--prior {self.prior!r}; expected one of {', '.join(PRIORS)}")

    def load(self) -> list[Any]:
        """No scenarios: the problems are wafers (:mod:`tuner.optimize.wafer_objective`)."""
        return []

    def split(self, problems: Sequence[Any], seed: int) -> Split:
        return Split([], [])

    def wafer_settings(self, seed: int) -> dict[str, Any]:
        """What the study's trials depend on (stored in the study)."""
        return {"dies": self.dies, "train_wafers": self.train_wafers,
                "heldout_wafers": self.heldout_wafers, "prior": self.prior,
                "campaign_seed": seed}


#: A study's problem set, discriminated by ``kind``.
ProblemSet = Annotated[ScanSuite | ArrayDies | WaferSet, Field(discriminator="kind")]

#: The objectives a study tunes when none are given, by problem kind.
DEFAULT_OBJECTIVES = {"scans": ("score",), "arrays": ("score",),
                      "wafers": ("expected_s_per_wafer",)}

_SCAN_FIELDS = ("scans_dir", "holdout", "holdout_families", "truth")
_ARRAY_FIELDS = ("channels", "die_rotation_mrad", "loopback", "train_dies", "heldout_dies")
_WAFER_FIELDS = {"wafer_dies": "dies", "train_wafers": "train_wafers",
                 "heldout_wafers": "heldout_wafers", "prior": "prior"}
#: Keywords :func:`problem_set` folds (besides ``wafer``).
FLAT_FIELDS = (*_SCAN_FIELDS, *_ARRAY_FIELDS, *_WAFER_FIELDS)


def problem_set(wafer: bool = False, **flat: Any) -> dict[str, Any]:
    """The problem set (as data for :data:`ProblemSet`) of the flat keyword form.

    ``wafer=True``: a :class:`WaferSet` of ``wafer_dies``, ``train_wafers``,
    ``heldout_wafers``, ``prior``; else ``channels`` (not None): :class:`ArrayDies`;
    else a :class:`ScanSuite`. Keywords of the other kinds are ignored.

    Raises:
        StudyError: ``wafer`` with ``channels`` (wafer runs are single-fibre).
    """
    channels = flat.get("channels")
    if wafer:
        if channels is not None:
            raise StudyError(f"--wafer with --channels {channels}: wafer runs are "
                             "single-fibre; expected no --channels")
        return {"kind": "wafers", **{_WAFER_FIELDS[k]: v for k, v in flat.items()
                                     if k in _WAFER_FIELDS}}
    if channels is not None:
        return {"kind": "arrays", **{k: v for k, v in flat.items() if k in _ARRAY_FIELDS}}
    return {"kind": "scans", **{k: v for k, v in flat.items() if k in _SCAN_FIELDS}}


def _refuse_wafer_objective(objectives: Sequence[str]) -> None:
    if tuple(objectives) == ("expected_s_per_wafer",):
        raise StudyError("objective 'expected_s_per_wafer' needs a wafer study (--wafer)")
