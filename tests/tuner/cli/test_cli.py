"""The command line: outputs, and bad input as one line on stderr with exit status 2."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from tuner.cli.main import main
from tuner.sim.scans import bundled_scans_dir


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exit_:  # argparse exits on its own errors
        code = int(exit_.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def test_regimes_json_has_the_contract_keys(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(capsys, "regimes", "--format", "json")
    payload = json.loads(out)
    assert code == 0
    assert set(payload["regimes"]) == {"HS-H", "HS-NH", "LS-H", "LS-NH", "HS-A", "LS-A"}
    assert payload["seconds_per_au"] > 0
    for regime in payload["regimes"].values():
        assert {"slew_v_per_s", "settle_s", "hysteresis"} <= set(regime)


def test_scenarios_lists_72_bundled(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(capsys, "scenarios", "--format", "csv")
    from io import StringIO

    table = pd.read_csv(StringIO(out))
    assert code == 0
    assert len(table) == 72
    assert list(table.columns) == [
        "scenario_id", "dataset", "offset_x", "offset_y", "max_power_w", "peak_x", "peak_y",
    ]
    assert table["dataset"].nunique() == 8
    assert set(table["offset_x"]) == {0, 60, 120}


def test_scenarios_from_a_user_folder_gives_nine_per_csv(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    for name in ("scan_01.csv", "scan_02.csv"):
        (tmp_path / f"die_{name}").write_bytes((bundled_scans_dir() / name).read_bytes())
    code, out, _ = _run(capsys, "scenarios", "--scans", str(tmp_path))
    assert code == 0
    lines = [line for line in out.splitlines()[1:] if line.strip()]
    assert len(lines) == 18
    assert all(line.split()[1].startswith("die_scan_0") for line in lines)


def test_malformed_csv_is_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    (tmp_path / "bad.csv").write_text("x,y,power\n0,0,1e-6\n4,0,oops\n")
    code, out, err = _run(capsys, "scenarios", "--scans", str(tmp_path))
    assert code == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1
    assert "bad.csv" in err and "oops" in err and "line 3" in err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["benchmark", "--algorithms", "simplex"], "'simplex'"),
        (["benchmark", "--regimes", "XS-H"], "'XS-H'"),
        (["benchmark", "--seeds", "0"], "expected an integer >= 1"),
        (["benchmark", "--jobs", "-2"], "expected an integer >= 1"),
        (["benchmark", "--algorithms", "cross", "--tracking-uri", "http://u:pw@127.0.0.1:9"],
         "http://u:***@127.0.0.1:9"),
        (["scenarios", "--format", "xml"], "'xml'"),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str], argv: list[str], needle: str, tmp_path: Path
) -> None:
    out_option = ["--out", str(tmp_path / "o")] if argv[0] == "benchmark" else []
    code, out, err = _run(capsys, *argv, *out_option)
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert needle in err
    assert not (tmp_path / "o").exists()


def test_empty_scans_folder_is_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = _run(capsys, "scenarios", "--scans", str(tmp_path))
    assert code == 2
    assert str(tmp_path) in err and len(err.strip().splitlines()) == 1


def test_benchmark_config_that_fails_validation(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    config = tmp_path / "bad.yaml"
    config.write_text("fix_grad:\n  initial_step_v: -4\n")
    code, _, err = _run(
        capsys, "benchmark", "--algorithms", "fix_grad", "--config", str(config),
        "--out", str(tmp_path / "o"),
    )
    assert code == 2
    assert "initial_step_v" in err and "-4" in err
    assert not (tmp_path / "o").exists()
