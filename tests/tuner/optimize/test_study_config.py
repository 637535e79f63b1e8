"""``StudyConfig`` as a pydantic model: one problem-set field, one builder, one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from tuner.errors import StudyError
from tuner.optimize.config import (
    ArrayDies,
    ScanSuite,
    StudyConfig,
    WaferSet,
    build_study_config,
    load_scenarios,
)

BASE = {"algorithm": "fix_grad", "regime": "HS-NH", "storage": "sqlite://"}


def test_the_flat_keywords_fold_into_one_problem_set() -> None:
    scans = StudyConfig(**BASE, scans_dir="s", holdout=["a", "b"], channels=None)
    assert scans.problems == ScanSuite(scans_dir=Path("s"), holdout=("a", "b"))
    arrays = StudyConfig(**{**BASE, "algorithm": "array_bo"}, channels=4, train_dies=(0, 3),
                         heldout_dies=(9, 10), holdout=5, scans_dir="ignored")
    assert arrays.problems == ArrayDies(channels=4, train_dies=(0, 3), heldout_dies=(9, 10))
    assert arrays.holdout == ("die_0009", "die_0010") and arrays.scans_dir is None
    wafers = StudyConfig(**BASE, wafer=True, wafer_dies=8, prior="gp", channels=None)
    assert wafers.problems == WaferSet(dies=8, prior="gp")
    assert wafers.objectives == ("expected_s_per_wafer",)  # the wafer kind's default
    assert scans.objectives == arrays.objectives == ("score",)


def test_the_problem_set_is_discriminated_by_kind() -> None:
    config = StudyConfig(**BASE, problems={"kind": "wafers", "dies": 3})
    assert isinstance(config.problems, WaferSet) and config.wafer_settings() == {
        "dies": 3, "train_wafers": 2, "heldout_wafers": 1, "prior": "affine",
        "campaign_seed": 0}
    again = StudyConfig.model_validate(config.model_dump())
    assert again == config
    assert StudyConfig(**BASE).wafer_settings() is None
    with pytest.raises(StudyError, match=r"^problems=.*'kind'.*'scans', 'arrays', 'wafers'"):
        StudyConfig(**BASE, problems={"kind": "moons"})


@pytest.mark.parametrize("fields, needle", [
    ({"seeds": "two"}, "seeds='two': Input should be a valid integer"),
    ({"noise": (0.1, 0.2, 0.3)}, "noise=(0.1, 0.2, 0.3)"),
    ({"compute": "sometimes"}, "compute='sometimes': Input should be 'measured'"),
    ({"channels": "x"}, "problems.arrays.channels='x'"),
    ({"wafer": True, "channels": 2}, "--wafer with --channels 2"),
    ({"colour": "red"}, "colour='red': Extra inputs are not permitted"),
])
def test_bad_types_are_one_line_study_errors(fields: dict, needle: str) -> None:
    with pytest.raises(StudyError) as info:
        StudyConfig(**BASE, **fields)
    message = str(info.value)
    assert needle in message and "\n" not in message


@pytest.mark.parametrize("fields, needle", [
    ({"seeds": 0}, "seeds=0; expected an integer >= 1"),
    ({"report_every": 0}, "report_every=0"),
    ({"failure_cost_s": float("nan")}, "failure_cost_s=nan"),
    ({"noise": (-0.1, 0.0)}, "noise=(-0.1, 0.0)"),
    ({"min_success": 1.5}, "min_success=1.5"),
    ({"sampler": "cmaes", "objectives": ("success", "time")}, "'cmaes' is single-objective"),
    ({"sampler": "annealing"}, "unknown sampler 'annealing'"),
    ({"objectives": ("expected_s_per_wafer",)}, "needs a wafer study"),
    ({"wafer": True, "objectives": ("score",)}, "--wafer with objective 'score'"),
    ({"wafer": True, "train_wafers": 0}, "--wafers 0"),
])
def test_values_are_checked_by_validate(fields: dict, needle: str) -> None:
    config = StudyConfig(**BASE, **fields)  # types are fine: building succeeds
    with pytest.raises(StudyError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        config.validate()
    with pytest.raises(StudyError):
        build_study_config(**BASE, **fields)  # the builder checks them


def test_builder_applies_the_approach_margin_and_production_defaults() -> None:
    config = build_study_config("fix_grad", "HS-A", "sqlite://", margin_v=24.0)
    assert config.regime == "HS-A@24" and config.name == "fix_grad-HS-A@24"
    assert build_study_config("fix_grad", "HS-NH", "sqlite://", margin_v=24.0).regime == "HS-NH"
    tuned = build_study_config("fix_grad", "HS-NH", "sqlite://", production=True, seeds=3)
    assert (tuned.objectives, tuned.noise, tuned.seeds) == (("expected_s",), (0.01, 1e-9), 3)
    assert tuned.holdout_families == 2 and tuned.scans_dir is not None
    wafer = build_study_config("fix_grad", "HS-NH", "sqlite://", production=True, wafer=True)
    assert wafer.objectives == ("expected_s_per_wafer",) and wafer.scans_dir is None


def test_the_cli_builds_what_the_builder_builds() -> None:
    from tuner.cli.main import build_parser
    from tuner.cli.tune import study_config

    args = build_parser().parse_args(["tune", "--algorithm", "fix_grad", "--regime", "HS-H",
                                      "--trials", "1", "--storage", "sqlite://", "--seed", "3"])
    assert study_config(args, "fix_grad", "HS-H", None) == build_study_config(
        "fix_grad", "HS-H", "sqlite://", production=True, seed=3)
    args = build_parser().parse_args(["tune", "--algorithm", "fix_grad", "--regime", "HS-H",
                                      "--trials", "1", "--wafer", "--wafer-dies", "6"])
    assert study_config(args, "fix_grad", "HS-H", None).problems == WaferSet(dies=6)


def test_each_problem_kind_loads_and_splits_its_own_problems() -> None:
    arrays = build_study_config("array_peak_fit", "HS-NH", "sqlite://", channels=2,
                                train_dies=(0, 1), heldout_dies=(5, 5))
    split = arrays.fresh_split(load_scenarios(arrays))
    assert [p.die_seed for p in split.train] == [0, 1] and split.heldout_datasets == ["die_0005"]
    wafers = build_study_config("fix_grad", "HS-NH", "sqlite://", wafer=True)
    assert load_scenarios(wafers) == [] and wafers.fresh_split([]).train == []
    with pytest.raises(StudyError, match="expected an array study"):
        wafers.array_spec()
