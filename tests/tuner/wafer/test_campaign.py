"""Wafer campaigns end to end: run_wafer's rows, and ``aligntune wafer``'s files and errors."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from tuner.cli.main import main
from tuner.wafer.campaign import DIE_COLUMNS, WaferRun, expected_seconds_per_wafer, run_wafer

CONTRACT_COLUMNS = ["wafer", "die", "col", "row", "order", "algorithm", "regime", "steps",
                    "time_s", "time_au", "accuracy", "success", "pred_x", "pred_y",
                    "found_x", "found_y"]


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exit_:  # argparse exits on its own errors
        code = int(exit_.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def test_run_wafer_is_reproducible_and_the_prior_cuts_steps() -> None:
    spec = WaferRun("fix_grad", regime="HS-NH", prior="affine", dies=24, compute="excluded")
    rows = run_wafer(spec)
    assert [r["order"] for r in rows] == list(range(24))
    assert set(DIE_COLUMNS) == set(rows[0])
    again = run_wafer(spec)
    assert [(r["steps"], r["found_x"], r["time_au"]) for r in rows] == [
        (r["steps"], r["found_x"], r["time_au"]) for r in again]
    plain = run_wafer(WaferRun("fix_grad", regime="HS-NH", prior="none", dies=24,
                               compute="excluded"))
    assert all(not r["hinted"] for r in plain)
    assert sum(r["hinted"] for r in rows) == 22  # the first two dies have no hint
    late = slice(8, None)
    assert sum(r["steps"] for r in rows[late]) < sum(r["steps"] for r in plain[late])
    assert all(r["success"] for r in rows)


def test_expected_seconds_per_wafer_charges_failures_by_hand() -> None:
    rows = [{"wafer": 0, "time_s": 1.0, "success": True},
            {"wafer": 0, "time_s": 2.0, "success": False},
            {"wafer": 1, "time_s": 3.0, "success": True}]
    # wafer 0: 1 + 2 + 60 = 63 s; wafer 1: 3 s; mean 33 s.
    assert expected_seconds_per_wafer(rows) == pytest.approx(33.0)
    assert expected_seconds_per_wafer(rows, failure_cost_s=10.0) == pytest.approx(8.0)
    with pytest.raises(ValueError, match="no die rows"):
        expected_seconds_per_wafer([])


def test_wafer_cli_writes_dies_summary_and_maps(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "w"
    code, stdout, _ = _run(capsys, "wafer", "--algorithm", "peak_fit", "--regime", "HS-H",
                           "--wafers", "2", "--dies", "10", "--seed", "3", "--prior", "affine",
                           "--out", str(out), "--no-tracking", "--compute", "excluded")
    assert code == 0
    dies = pd.read_csv(out / "dies.csv")
    assert list(dies.columns[: len(DIE_COLUMNS)]) == list(DIE_COLUMNS)
    assert set(CONTRACT_COLUMNS) <= set(dies.columns)
    assert len(dies) == 20 and sorted(dies["wafer"].unique()) == [0, 1]
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == 2
    assert summary["total_time_au"].tolist() == pytest.approx(
        dies.groupby("wafer")["time_au"].sum().tolist())
    assert {"total_time_s", "failures", "p50_time_au", "p90_time_au"} <= set(summary.columns)
    for wafer in (0, 1):
        assert (out / f"wafer_map_w{wafer}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in stdout


@pytest.mark.parametrize(("argv", "needle"), [
    (["--algorithm", "nope"], "'nope'"),
    (["--algorithm", "array_bo"], "'array_bo'"),
    (["--algorithm", "fix_grad", "--regime", "XX"], "'XX'"),
    (["--algorithm", "fix_grad", "--dies", "0"], "--dies"),
    (["--algorithm", "fix_grad", "--dies", "999"], "999"),
    (["--algorithm", "fix_grad", "--prior", "spline"], "spline"),
    (["--algorithm", "fix_grad", "--config", "missing.yaml"], "missing.yaml"),
])
def test_bad_wafer_input_is_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    argv: list[str], needle: str,
) -> None:
    monkeypatch.chdir(tmp_path)
    code, _, err = _run(capsys, "wafer", *argv, "--no-tracking")
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_wafer_cli_with_tracking_logs_one_finished_run(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    from mlflow import MlflowClient

    out, uri = tmp_path / "w", f"sqlite:///{tmp_path / 'm.db'}"
    code, stdout, err = _run(capsys, "wafer", "--algorithm", "peak_fit", "--regime", "HS-H",
                             "--wafers", "1", "--dies", "5", "--out", str(out),
                             "--tracking-uri", uri, "--compute", "excluded", "--quiet")
    assert code == 0, err
    assert "Traceback" not in err and "MLflow run" in stdout
    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name("benchmark")
    [run] = client.search_runs([experiment.experiment_id])
    assert run.info.status == "FINISHED"
    assert run.data.tags["aligntune.wafer"] == "true"
    assert run.data.metrics["total_time_s/peak_fit/HS-H"] > 0
    logged = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"dies.csv", "summary.csv"} <= logged
