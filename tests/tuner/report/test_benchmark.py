"""`aligntune benchmark` end to end on a small suite: every output file, in the contract's shape."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from tuner.cli.main import main
from tuner.eval.evaluate import RESULT_COLUMNS
from tuner.eval.runs import VERDICT_COLUMNS
from tuner.sim.scans import bundled_scans_dir
from tuner.tracking.benchmark_run import DECIMALS


@pytest.fixture(scope="module")
def one_scan_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    scans = tmp_path_factory.mktemp("scans")
    (scans / "die7.csv").write_bytes((bundled_scans_dir() / "scan_07.csv").read_bytes())
    out = tmp_path_factory.mktemp("bench") / "out"
    code = main([
        "benchmark", "--scans", str(scans), "--algorithms", "cross,fix_grad,var_grad",
        "--jobs", "1", "--out", str(out), "--save-paths", "--quiet",
        "--compute", "fixed", "--compute-s-per-move", "0.001",
        "--tracking-uri", f"sqlite:///{out.parent / 'mlflow.db'}",
    ])
    assert code == 0
    return out


def test_the_run_is_logged_to_mlflow_with_its_tables_and_figures(one_scan_run: Path) -> None:
    from mlflow import MlflowClient

    client = MlflowClient(f"sqlite:///{one_scan_run.parent / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("benchmark")
    runs = client.search_runs([experiment.experiment_id])
    (run,) = [r for r in runs if r.data.tags["aligntune.kind"] == "benchmark"]
    assert run.data.params["algorithms"] == "cross,fix_grad,var_grad"
    # One run per aligner under it, four headline statistics per regime, nothing else
    # (no run or error counts): one chart per statistic and regime, a bar per aligner.
    children = {r.info.run_name: r for r in runs
                if r.data.tags.get("mlflow.parentRunId") == run.info.run_id}
    assert set(children) == {"cross", "fix_grad", "var_grad"}
    summary = pd.read_csv(one_scan_run / "summary.csv")
    for algorithm, child in children.items():
        expected = {
            f"{statistic}/{row.regime}"
            for row in summary[summary["algorithm"] == algorithm].itertuples()
            for statistic in ("success_pct", "mean_time_au", "expected_s_per_die", "score")
            if not (statistic == "score" and pd.isna(row.score))
        }
        assert set(child.data.metrics) == expected and len(expected) == 4 * 4
    assert run.data.metrics == {}
    assert children["fix_grad"].data.metrics["success_pct/HS-H"] == pytest.approx(
        summary.set_index(["algorithm", "regime"]).loc[("fix_grad", "HS-H"), "success_pct"],
        abs=0.005)
    # The run spans the work: started before results.csv was written, ended after.
    written_ms = (one_scan_run / "results.csv").stat().st_mtime * 1000
    assert run.info.start_time <= written_ms <= run.info.end_time
    assert run.info.status == "FINISHED"
    tables = {a.path for a in client.list_artifacts(run.info.run_id, "tables")}
    assert tables == {"tables/headline.json", "tables/summary.json", "tables/expected_cost.json"}
    names = {a.path.rsplit("/", 1)[-1] for a in client.list_artifacts(run.info.run_id)}
    names |= {a.path.rsplit("/", 1)[-1] for f in client.list_artifacts(run.info.run_id)
              if f.is_dir for a in client.list_artifacts(run.info.run_id, f.path)}
    assert {"results.csv", "summary.md", "data_profiles_time.png"} <= names


def test_writes_every_file(one_scan_run: Path) -> None:
    for name in ("results.csv", "paths.jsonl", "summary.csv", "summary.md",
                 "data_profiles_steps.png", "data_profiles_time.png", "search_paths.png"):
        assert (one_scan_run / name).stat().st_size > 0, name
    assert not list(one_scan_run.glob(".*.tmp"))


def test_results_follow_the_contract(one_scan_run: Path) -> None:
    results = pd.read_csv(one_scan_run / "results.csv", keep_default_na=False)
    assert list(results.columns) == RESULT_COLUMNS + VERDICT_COLUMNS
    assert len(results) == 3 * 9 * 4
    assert set(results["regime"]) == {"HS-H", "HS-NH", "LS-H", "LS-NH"}
    assert set(results["scenario_id"].str.slice(0, 5)) == {"die7_"}
    assert (results["error"] == "").all()


def test_paths_hold_every_move_and_end_at_the_final_position(one_scan_run: Path) -> None:
    lines = (one_scan_run / "paths.jsonl").read_text().splitlines()
    paths = [json.loads(line) for line in lines]
    assert len(paths) == 3 * 9
    results = pd.read_csv(one_scan_run / "results.csv")
    for path in paths:
        assert set(path) == {"algorithm", "scenario_id", "seed", "moves"}
        row = results[(results["algorithm"] == path["algorithm"])
                      & (results["scenario_id"] == path["scenario_id"])].iloc[0]
        assert path["moves"][-1] == [row["final_x"], row["final_y"]]
        assert len(path["moves"]) == row["steps"] + 1  # a move before each measurement + final


def test_summary_has_the_paper_tables(one_scan_run: Path) -> None:
    text = (one_scan_run / "summary.md").read_text()
    for table in ("Table 2", "Table 3", "Table 4", "Table 5"):
        assert table in text
    summary = pd.read_csv(one_scan_run / "summary.csv")
    assert len(summary) == 3 * 4
    assert {"mean_steps", "success_pct", "success_low_pct", "success_high_pct", "score"} <= set(
        summary.columns
    )


def test_figure_paths_pick_one_regime_of_a_regime_aware_aligner() -> None:
    from tuner.report.benchmark import figure_paths

    paths = [
        {"algorithm": "peak_fit", "scenario_id": "s", "seed": 0, "regime": "HS-NH",
         "moves": [[1.0, 1.0]]},
        {"algorithm": "peak_fit", "scenario_id": "s", "seed": 0, "regime": "HS-H",
         "moves": [[2.0, 2.0]]},
        {"algorithm": "cross", "scenario_id": "s", "seed": 1, "moves": [[4.0, 4.0]]},
        {"algorithm": "cross", "scenario_id": "s", "seed": 0, "moves": [[3.0, 3.0]]},
        {"algorithm": "cross", "scenario_id": "other", "seed": 0, "moves": [[9.0, 9.0]]},
    ]
    assert figure_paths(paths, "s") == {"peak_fit": [(2.0, 2.0)], "cross": [(3.0, 3.0)]}
    # a run without HS-H: the regime-aware aligner's first path
    assert figure_paths(paths[:1], "s", regime="HS-H") == {"peak_fit": [(1.0, 1.0)]}


def _hand_summary(results: pd.DataFrame) -> dict[tuple[str, str], dict[str, float]]:
    """Per (algorithm, regime) figures recomputed from results.csv with plain Python."""
    import math

    bounds = {"HS-H": (0.5, 50.0), "HS-NH": (0.25, 25.0), "LS-H": (5.0, 500.0),
              "LS-NH": (2.5, 250.0)}
    out = {}
    for (algorithm, regime), group in results.groupby(["algorithm", "regime"]):
        ok = group[group["error"] == ""]
        solved = [str(s) == "True" and e == "" for s, e in zip(group["success"], group["error"])]
        low, high = bounds[regime]
        per = [min(max(math.log(high / max(t, low)) / math.log(high / low), 0.0), 1.0) if s else 0.0
               for t, s in zip(group["time_au"], solved)]
        out[(algorithm, regime)] = {
            "n_runs": len(group),
            "mean_steps": sum(ok["steps"]) / len(ok),
            "mean_time_au": sum(ok["time_au"]) / len(ok),
            "mean_time_s": sum(ok["time_s"]) / len(ok),
            "median_time_s": float(sorted(ok["time_s"])[len(ok) // 2]),  # 9 runs: odd
            "mean_accuracy_pct": 100.0 * sum(ok["accuracy"]) / len(ok),
            "success_pct": 100.0 * sum(solved) / len(solved),
            "score": sum(per) / len(per),
        }
    return out


def test_summary_csv_and_mlflow_metrics_equal_their_source(one_scan_run: Path) -> None:
    from mlflow import MlflowClient

    results = pd.read_csv(one_scan_run / "results.csv", keep_default_na=False)
    summary = pd.read_csv(one_scan_run / "summary.csv")
    hand = _hand_summary(results)
    assert {(a, r) for a, r in zip(summary["algorithm"], summary["regime"])} == set(hand)
    client = MlflowClient(f"sqlite:///{one_scan_run.parent / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("benchmark").experiment_id])
    by_aligner = {r.info.run_name: r for r in runs
                  if r.data.tags["aligntune.kind"] == "benchmark_aligner"}
    for row in summary.to_dict("records"):
        expected = hand[(row["algorithm"], row["regime"])]
        for column, value in expected.items():
            assert row[column] == pytest.approx(value, rel=1e-9), (row["algorithm"], column)
        for column in ("success_pct", "mean_time_au", "score"):  # the headline metrics, rounded
            metric = by_aligner[row["algorithm"]].data.metrics[f"{column}/{row['regime']}"]
            assert metric == pytest.approx(expected[column], abs=0.5 * 10.0 ** -DECIMALS[column]
                                           + 1e-9), (row["algorithm"], column)
        assert row["success_low_pct"] <= row["success_pct"] <= row["success_high_pct"]
