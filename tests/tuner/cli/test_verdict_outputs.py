"""The verdict columns where an operator or a script reads them: align JSON, align --bench,
the benchmark's summary counts, and --escape-cost-s on the command lines."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from algorithms.config import write_config
from algorithms.verdict import VERDICT_LABELS
from tuner.cli.main import build_parser, main
from tuner.eval.runs import VERDICT_COLUMNS, EvaluationSettings
from tuner.report.benchmark import run_benchmark
from tuner.sim.scenarios import Scenario, get_scenario

SCENARIO = "scan_01_x060_y060"
VERDICT_KEYS = [c for c in VERDICT_COLUMNS if c != "window_class"]


def _cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("config") / "fix_grad-HS-H.yaml"
    return write_config(path, "fix_grad", regime="HS-H", provenance={"study": "test"})


def test_align_json_carries_the_verdict_and_the_window_class(config: Path) -> None:
    code, out, err = _cli("align", "--config", str(config), "--scenario", SCENARIO)
    assert code == 0, err
    summary = json.loads(out)
    assert set(VERDICT_COLUMNS) <= set(summary)
    assert summary["verdict"] in VERDICT_LABELS and summary["window_class"] == "lit"
    assert isinstance(summary["at_stroke_edge"], bool)


def test_align_on_the_bench_prints_the_same_verdict_as_the_simulation(
    config: Path, tmp_path: Path
) -> None:
    import yaml

    from tuner.sim.emulator import CardEmulator

    code, out, err = _cli("align", "--config", str(config), "--scenario", SCENARIO)
    assert code == 0, err
    simulated = json.loads(out)
    root = Path(__file__).resolve().parents[3]
    data = yaml.safe_load((root / "docs/benches/emulator.yaml").read_text())
    with CardEmulator(get_scenario(SCENARIO)) as emulator:
        for role in ("piezo", "meter"):
            data[role]["resource"] = emulator.resource
            data[role]["timeout_ms"] = 300
        bench = tmp_path / "bench.yaml"
        bench.write_text(yaml.safe_dump(data))
        code, out, err = _cli("align", "--config", str(config), "--bench", str(bench))
    assert code == 0, err
    on_bench = json.loads(out)
    assert "window_class" not in on_bench  # no ground truth on a bench
    assert {key: on_bench[key] for key in VERDICT_KEYS} == {
        key: simulated[key] for key in VERDICT_KEYS}


def _window(name: str, max_w: float) -> Scenario:
    axis = np.arange(121.0)
    x, y = np.meshgrid(axis, axis, indexing="ij")
    grid = max_w * np.exp(-((x - 70.0) ** 2 + (y - 40.0) ** 2) / (2 * 15.0**2))
    return Scenario(f"{name}_x000_y000", name, 0, 0, grid, float(grid.max()), 70.0, 40.0,
                    scan_peak_w=5e-5, scan_floor_w=1e-9)


def test_summary_counts_windows_and_failures(tmp_path: Path) -> None:
    scenarios = [_window("lit", 5e-5), _window("dark", 2e-9), _window("grey", 4e-6)]
    run_benchmark({"fix_grad": {}}, scenarios, tmp_path,
                  EvaluationSettings(regimes=("HS-H",), compute="excluded"), progress=False,
                  failure_cost_s=60.0, escape_cost_s=500.0)
    summary = pd.read_csv(tmp_path / "summary.csv").iloc[0]
    assert (summary["n_lit"], summary["n_dark"], summary["n_ambiguous"]) == (1, 1, 1)
    assert summary["escape_cost_s"] == 500.0
    results = pd.read_csv(tmp_path / "results.csv", keep_default_na=False)
    by_class = {row["window_class"]: row for _, row in results.iterrows()}
    failed = {"lit": not by_class["lit"]["success"],
              "dark": by_class["dark"]["verdict"] != "no_light"}  # the grey one is not priced
    detected = sum(failed[c] and by_class[c]["verdict"] != "ok" for c in failed)
    undetected = sum(failed[c] and by_class[c]["verdict"] == "ok" for c in failed)
    assert (summary["n_detected"], summary["n_undetected"]) == (detected, undetected)
    assert summary["n_runs"] == 1  # Tables 2-5 on the lit window only
    markdown = (tmp_path / "summary.md").read_text()
    assert "500 s per undetected" in markdown and "windows lit / dark / ambiguous" in markdown


#: The least each command needs to parse.
REQUIRED = {"benchmark": [], "tune": ["--algorithm", "fix_grad", "--regime", "HS-H",
                                      "--trials", "2"]}


@pytest.mark.parametrize("command", ["benchmark", "tune"])
def test_escape_cost_is_an_option_with_the_600_s_default(command: str) -> None:
    parser = build_parser()
    args = parser.parse_args([command, *REQUIRED[command], "--escape-cost-s", "120"])
    assert args.escape_cost_s == 120.0
    assert parser.parse_args([command, *REQUIRED[command]]).escape_cost_s == 600.0


def test_a_negative_escape_cost_is_one_line_exit_2() -> None:
    with pytest.raises(SystemExit) as exc:
        _cli("benchmark", "--escape-cost-s", "-1")
    assert exc.value.code == 2
