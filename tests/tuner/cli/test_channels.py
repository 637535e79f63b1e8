"""``benchmark --channels`` and ``tune --channels``: the fiber-array path of the CLI (issue 18)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from algorithms.errors import AligntuneError
from tuner.cli.main import main
from tuner.eval.arrays import ARRAY_COLUMNS, ArrayProblem
from tuner.optimize.config import StudyConfig, load_scenarios, split_scenarios


def test_single_stage_aligner_with_channels_is_refused(capsys: pytest.CaptureFixture) -> None:
    code = main(["benchmark", "--channels", "8", "--algorithms", "fix_grad", "--no-tracking"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "--channels 8" in err and "'fix_grad'" in err and "array_peak_fit" in err


def test_array_aligner_without_channels_is_refused(capsys: pytest.CaptureFixture) -> None:
    assert main(["benchmark", "--algorithms", "array_bo", "--no-tracking"]) == 2
    assert "'array_bo'" in capsys.readouterr().err


def test_bad_dies_range_is_a_usage_error(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["benchmark", "--channels", "2", "--dies", "5-2", "--no-tracking"])
    assert exit_info.value.code == 2 and "'5-2'" in capsys.readouterr().err


@pytest.mark.parametrize("args, needle", [
    (["--die-rotation-mrad", "20"], "--die-rotation-mrad 20"),
    (["--scans", "."], "--scans"),
])
def test_bad_array_options(args: list[str], needle: str, capsys: pytest.CaptureFixture) -> None:
    assert main(["benchmark", "--channels", "2", *args, "--no-tracking", "--out", "x"]) == 2
    assert needle in capsys.readouterr().err


def test_benchmark_channels_writes_the_array_columns(tmp_path: Path) -> None:
    out = tmp_path / "out"
    code = main(["benchmark", "--channels", "2", "--dies", "1", "--algorithms",
                 "array_fix_grad,array_peak_fit", "--regimes", "HS-NH", "--jobs", "1",
                 "--compute", "excluded", "--no-tracking", "--quiet", "--save-paths",
                 "--out", str(out)])
    assert code == 0
    results = pd.read_csv(out / "results.csv")
    assert set(ARRAY_COLUMNS) <= set(results.columns)
    assert list(results["channels"]) == [2, 2]
    assert (results["accuracy"] == results["min_accuracy"]).all()
    summary = (out / "summary.md").read_text()
    assert "array_fix_grad †" in summary and "(75.6)" not in summary  # no paper column
    for name in ("data_profiles_steps.png", "data_profiles_time.png", "search_paths.png"):
        assert (out / name).stat().st_size > 0
    first = (out / "paths.jsonl").read_text().splitlines()[0]
    assert first.count("[") > 2 and "die_0000" in first


def test_array_study_trains_and_holds_out_die_ranges() -> None:
    config = StudyConfig(algorithm="array_peak_fit", regime="HS-NH", storage="sqlite://",
                         channels=2, train_dies=(0, 2), heldout_dies=(10, 11))
    config.validate()
    problems = load_scenarios(config)
    assert all(isinstance(p, ArrayProblem) for p in problems)
    split = split_scenarios(problems, config.holdout, config.seed)
    assert [p.die_seed for p in split.train] == [0, 1, 2]
    assert split.heldout_datasets == ["die_0010", "die_0011"]


@pytest.mark.parametrize("fields, needle", [
    ({"algorithm": "fix_grad", "channels": 8}, "--channels 8"),
    ({"algorithm": "array_bo"}, "--channels N"),
    ({"algorithm": "array_bo", "channels": 8, "train_dies": (0, 10), "heldout_dies": (5, 20)},
     "overlap"),
    ({"algorithm": "array_bo", "channels": 8, "physics": "realistic"}, "ideal physics only"),
])
def test_array_study_refuses_bad_settings(fields: dict, needle: str) -> None:
    config = StudyConfig(regime="HS-NH", storage="sqlite://", **fields)
    with pytest.raises(AligntuneError, match=needle):
        config.validate()


def test_tune_channels_refuses_a_single_stage_aligner(capsys: pytest.CaptureFixture,
                                                      tmp_path: Path) -> None:
    code = main(["tune", "--algorithm", "var_grad", "--regime", "HS-NH", "--channels", "4",
                 "--trials", "1", "--storage", f"sqlite:///{tmp_path / 'o.db'}",
                 "--no-tracking"])
    assert code == 2 and "--channels 4" in capsys.readouterr().err
    assert not (tmp_path / "o.db").exists()
