"""The paired export gate: better / no_evidence / worse, seeded, refused or written by export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import optuna
import pandas as pd
import pytest
import yaml

from tuner.errors import GateError
from tuner.optimize.gate import check_gate, paired_difference, run_gate

optuna.logging.set_verbosity(optuna.logging.WARNING)

#: A clear improvement of Fix-Grad in HS-H: it reuses readings and plans its moves.
BETTER = {"reuse_measurements": True, "plan_moves": True}
#: A deliberately bad Fix-Grad: one iteration, so most windows fail.
WORSE = {"max_iterations": 1}
STORAGE = "g.db"


def _study(tmp_path: Path) -> optuna.Study:
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / STORAGE}", study_name="g",
                                direction="minimize")
    attrs = {"algorithm": "fix_grad", "regime": "HS-H", "holdout_datasets": ["scan_02", "scan_05"],
             "train_datasets": ["scan_01"], "scans_dir": None, "seeds": 2,
             "compute": "excluded", "noise": [0.01, 1e-9], "failure_cost_s": 60.0}
    for key, value in attrs.items():
        study.set_user_attr(key, value)
    return study


def _rows(costs_s: list[float], datasets: list[str]) -> pd.DataFrame:
    return pd.DataFrame({"regime": "HS-H", "scenario_id": [f"w{i}" for i in range(len(costs_s))],
                         "seed": 0, "dataset": datasets, "time_s": costs_s, "success": True,
                         "error": ""})


def test_paired_difference_resamples_scans_and_reads_its_sign() -> None:
    scans = ["a"] * 3 + ["b"] * 3 + ["c"] * 3
    default = _rows([2.0] * 9, scans)
    faster = paired_difference(_rows([1.0, 1.2, 0.9, 1.1, 1.0, 1.3, 0.8, 1.0, 1.1], scans),
                               default, 60.0)
    assert faster.verdict == "better" and faster.n_clusters == 3 and faster.cluster_by == "dataset"
    assert faster.difference_s_per_die == pytest.approx(-0.9555555555555556)
    slower = paired_difference(_rows([2.5, 2.1, 3.0, 2.2, 2.4, 2.6, 2.9, 2.1, 2.3], scans),
                               default, 60.0)
    assert slower.verdict == "worse" and slower.difference_ci95_low > 0.0
    mixed = paired_difference(_rows([1.0, 1.0, 1.0, 3.0, 3.0, 3.0, 2.0, 2.0, 2.0], scans),
                              default, 60.0)
    assert mixed.verdict == "no_evidence"
    assert mixed.difference_ci95_low < 0.0 < mixed.difference_ci95_high


def test_a_failure_in_the_pair_costs_the_failure_fee() -> None:
    scans = ["a", "a", "b", "b"]
    default = _rows([1.0] * 4, scans)
    tuned = _rows([1.0] * 4, scans).assign(success=[True, False, True, True])
    pair = paired_difference(tuned, default, 60.0)
    assert pair.difference_s_per_die == pytest.approx(15.0)
    assert pair.verdict == "no_evidence"  # one scan failed once, the other never: 2 clusters


def test_one_cluster_is_no_evidence_whatever_the_sign() -> None:
    pair = paired_difference(_rows([1.0], ["a"]), _rows([5.0], ["a"]), 60.0)
    assert pair.n_clusters == 1 and pair.verdict == "no_evidence"


def test_a_clear_improvement_is_better(tmp_path: Path) -> None:
    gate = run_gate(_study(tmp_path), "fix_grad", BETTER)
    assert gate.verdict == "better" and gate.passed
    record = gate.record()
    assert record["difference_ci95_high"] < 0.0 and record["verdict"] == "better"
    assert record["n_clusters"] == 2 and record["cluster_by"] == "dataset"
    assert record["difference_s_per_die"] == pytest.approx(gate.tuned_s - gate.default_s)
    assert "bootstrap" in record["method"]
    check_gate(gate, allow_regression=False, require="better")


def test_the_default_itself_is_no_evidence_and_require_better_refuses_it(tmp_path: Path) -> None:
    gate = run_gate(_study(tmp_path), "fix_grad", {})
    assert gate.verdict == "no_evidence"
    assert (gate.difference.difference_ci95_low, gate.difference.difference_ci95_high) == (0, 0)
    check_gate(gate, allow_regression=False)
    with pytest.raises(GateError, match="no evidence"):
        check_gate(gate, allow_regression=False, require="better")


def test_a_bad_trial_is_worse_and_refused(tmp_path: Path) -> None:
    gate = run_gate(_study(tmp_path), "fix_grad", WORSE)
    assert gate.verdict == "worse" and gate.difference.difference_ci95_low > 0.0
    with pytest.raises(GateError) as refused:
        check_gate(gate, allow_regression=False)
    assert "\n" not in str(refused.value) and "--allow-regression" in str(refused.value)
    check_gate(gate, allow_regression=True)


def test_the_gate_is_the_same_run_twice(tmp_path: Path) -> None:
    study = _study(tmp_path)
    assert run_gate(study, "fix_grad", BETTER).record() == run_gate(
        study, "fix_grad", BETTER).record()


@pytest.mark.slow
def test_the_gate_is_the_same_with_one_or_two_workers(tmp_path: Path) -> None:
    study = _study(tmp_path)
    one = run_gate(study, "fix_grad", BETTER).record()
    assert run_gate(study, "fix_grad", BETTER, jobs=2).record() == one


def _export_argv(tmp_path: Path, params: dict, *extra: str) -> list[str]:
    study = _study(tmp_path)
    study.add_trial(optuna.trial.create_trial(value=1.0, user_attrs={"aligner_params": params}))
    return ["export", "--study-name", "g", "--storage", f"sqlite:///{tmp_path / STORAGE}",
            "--out", str(tmp_path / "out.yaml"), *extra]


def test_export_records_the_paired_gate_of_a_better_trial(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from tuner.cli.main import main

    assert main(_export_argv(tmp_path, BETTER, "--require", "better")) == 0
    gate = yaml.safe_load((tmp_path / "out.yaml").read_text())["provenance"]["gate"]
    assert gate["verdict"] == "better" and gate["difference_ci95_high"] < 0.0
    for key in ("difference_s_per_die", "difference_ci95_low", "n_clusters", "method",
                "tuned", "paper_default", "passed"):
        assert key in gate
    assert np.isfinite(gate["difference_s_per_die"])
    assert "gate: better" in capsys.readouterr().out


def test_export_of_the_default_warns_and_require_better_refuses(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from tuner.cli.main import main

    argv = _export_argv(tmp_path, {})
    assert main([*argv, "--require", "better"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no evidence" in err
    assert not (tmp_path / "out.yaml").exists()
    assert main(argv) == 0
    assert "warning" in capsys.readouterr().err
    gate = yaml.safe_load((tmp_path / "out.yaml").read_text())["provenance"]["gate"]
    assert gate["verdict"] == "no_evidence"


def test_log_gate_puts_the_difference_and_the_verdict_on_the_trial_run(tmp_path: Path) -> None:
    from tuner.optimize.gate import GateResult, gate_figures, log_gate
    from tuner.tracking.tracker import open_client

    scans = ["a"] * 3 + ["b"] * 3
    tuned, default = _rows([1.0, 1.1, 0.9, 1.2, 1.0, 0.8], scans), _rows([2.0] * 6, scans)
    figures = {"tuned": gate_figures(tuned, 60.0), "paper default": gate_figures(default, 60.0)}
    gate = GateResult("study hold-out", ["a", "b"], 6, figures, 60.0,
                      paired_difference(tuned, default, 60.0))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = open_client(uri)
    experiment = client.create_experiment("gate", artifact_location=(tmp_path / "art").as_uri())
    run_id = client.create_run(experiment).info.run_id
    log_gate(run_id, gate, uri)
    run = client.get_run(run_id)
    assert run.data.tags["aligntune.gate"] == "better"
    assert run.data.metrics["gate_difference_s_per_die"] == pytest.approx(-1.0)
    assert run.data.metrics["gate_difference_ci95_high"] < 0.0
    assert run.data.metrics["gate_n_clusters"] == 2.0
    assert "gate: better" in gate.table()
    # both scans average 1.0 s: resampling scans sees no spread in the mean time
    assert "| tuned | 100.0 [54.1, 100.0] | 1.000 [1.000, 1.000] |" in gate.table()
