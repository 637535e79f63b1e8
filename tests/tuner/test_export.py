"""Export: a tuned trial -> config file -> the same aligner, the same path; and the CLI."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import optuna
import pytest
import yaml

from algorithms.config import load_config, read_config
from algorithms.errors import AligntuneError
from tuner.cli.export import add_parser
from tuner.errors import ExportError
from tuner.eval.evaluate import EvaluationSettings, run_one
from tuner.eval.regimes import SECONDS_PER_AU
from tuner.export import INDEX_FILE, export_all, export_trial
from tuner.optimize.trial_record import aligner_params
from tuner.sim.scans import bundled_scans_dir
from tuner.sim.scenarios import get_scenario
from tuner.tracking import tags as T

SCENARIOS = ("scan_01_x060_y060", "scan_02_x000_y060", "scan_03_x120_y120")
STUDY = "fix_grad-HS-H"
ALGORITHM = "fix_grad"
SETTINGS = EvaluationSettings(regimes=("HS-H",))
SCAN_01 = bundled_scans_dir() / "scan_01.csv"

optuna.logging.set_verbosity(optuna.logging.WARNING)


def _study_attrs(tracking_uri: str | None) -> dict[str, Any]:
    return {
        "algorithm": "fix_grad", "regime": "HS-H", "objectives": ["score"],
        "holdout_datasets": [], "train_datasets": ["scan_01", "scan_02", "scan_03"],
        "scans_dir": None, "seeds": 1, "compute": "measured",
        "regime_constants": {"name": "HS-H", "slew_v_per_s": 3333.0, "settle_s": 0.01515,
                             "hysteresis": True, "seconds_per_au": 0.5474},
        "score_bounds_au": [1.0, 1000.0], "aligntune_version": "0.1.0",
        "mlflow_experiment": STUDY, "tracking_uri": tracking_uri,
    }


class Tuned:
    """A real 3-trial study of fix_grad on 3 scenarios, with MLflow runs."""

    def __init__(self, folder: Path) -> None:
        import mlflow

        self.storage = f"sqlite:///{folder / 'optuna.db'}"
        self.tracking_uri = f"sqlite:///{folder / 'mlflow.db'}"
        self.client = mlflow.MlflowClient(self.tracking_uri)
        self.experiment = self.client.create_experiment(
            STUDY, artifact_location=(folder / "mlartifacts").as_uri()
        )
        self.moves: dict[int, dict[str, list[list[float]]]] = {}
        self.scenarios = [get_scenario(s) for s in SCENARIOS]
        study = optuna.create_study(study_name=STUDY, storage=self.storage, direction="maximize",
                                    sampler=optuna.samplers.RandomSampler(seed=3))
        for key, value in _study_attrs(self.tracking_uri).items():
            study.set_user_attr(key, value)
        study.enqueue_trial({"initial_step_v": 4.0, "step_reduction": 0.5},
                            user_attrs={"paper_default": True})
        study.optimize(self.objective, n_trials=3)
        study.add_trial(optuna.trial.create_trial(state=optuna.trial.TrialState.FAIL))
        self.study = study

    def objective(self, trial: optuna.Trial) -> float:
        from algorithms import make_aligner

        aligner = make_aligner("fix_grad", {
            "initial_step_v": trial.suggest_float("initial_step_v", 1.5, 8.0),
            "step_reduction": trial.suggest_float("step_reduction", 0.3, 0.7),
        })
        outcomes = [run_one(aligner, s, 0, SETTINGS) for s in self.scenarios]
        self.moves[trial.number] = {o.path["scenario_id"]: o.path["moves"] for o in outcomes}
        rows = [o.rows[0] for o in outcomes]
        score = sum(r["accuracy"] for r in rows) / len(rows)
        run = self.client.create_run(self.experiment, run_name=f"trial-{trial.number}")
        attrs = {
            "aligner_params": aligner.params.model_dump(mode="json"),
            "paper_default": trial.user_attrs.get("paper_default", False),
            "mlflow_run_id": run.info.run_id, "train_score": score, "heldout_score": None,
            "success_rate": sum(r["success"] for r in rows) / len(rows),
            "median_time_s": sorted(r["time_s"] for r in rows)[1], "n_errors": 0,
        }
        for key, value in attrs.items():
            trial.set_user_attr(key, value)
        return score


@pytest.fixture(scope="module")
def tuned(tmp_path_factory: pytest.TempPathFactory) -> Tuned:
    return Tuned(tmp_path_factory.mktemp("tuned"))


def _plain_study(storage: str, name: str, n: int = 1, run_id: bool = False) -> None:
    """A study of ``n`` hand-made COMPLETE trials (suggested params only, no run id)."""
    from tuner.optimize.storage import open_storage

    study = optuna.create_study(study_name=name, storage=open_storage(storage),
                                direction="maximize")
    for key, value in _study_attrs(None).items():
        study.set_user_attr(key, value)
    dist = {"initial_step_v": optuna.distributions.FloatDistribution(1.5, 8.0)}
    for i in range(n):
        study.add_trial(optuna.trial.create_trial(
            params={"initial_step_v": 2.0 + i}, distributions=dist, value=0.5 + i / 10,
            user_attrs={"mlflow_run_id": "r"} if run_id else {},
        ))


def _cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="aligntune")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(list(argv))
    return args.func(args)


# --- export_trial ----------------------------------------------------------------


def test_exported_config_replays_the_trials_path(tuned: Tuned, tmp_path: Path) -> None:
    result = export_trial(tuned.storage, STUDY, out=tmp_path / "best.yaml")
    best = tuned.study.best_trial
    assert result.trial_number == best.number
    aligner = load_config(result.path)
    assert aligner.params.model_dump(mode="json") == aligner_params(ALGORITHM, best)
    for scenario in tuned.scenarios:
        replay = run_one(aligner, scenario, 0, SETTINGS)
        assert replay.path["moves"] == tuned.moves[best.number][scenario.scenario_id]


def test_provenance_names_study_trial_scores_and_versions(tuned: Tuned, tmp_path: Path) -> None:
    result = export_trial(tuned.storage, STUDY, trial_number=0, out=tmp_path / "t0.yaml")
    config = read_config(result.path)
    prov = config.provenance
    trial = tuned.study.trials[0]
    assert config.regime == "HS-H" and config.algorithm == "fix_grad"
    assert prov["study"] == STUDY and prov["trial"] == 0 and prov["paper_default"] is True
    assert prov["storage"] == tuned.storage
    assert prov["mlflow_run_id"] == trial.user_attrs["mlflow_run_id"]
    assert prov["objective"] == {"score": trial.value}
    assert prov["train_score"] == trial.value and prov["heldout_score"] is None
    assert prov["success_rate"] == trial.user_attrs["success_rate"]
    assert prov["median_time_s"] == trial.user_attrs["median_time_s"]
    assert prov["regime_constants"]["settle_s"] == 0.01515
    assert {"aligntune_version", "git_commit", "created_utc"} <= set(prov)
    assert prov["created_utc"].endswith("+00:00")


def test_export_logs_the_artifact_and_tags_the_run(tuned: Tuned, tmp_path: Path) -> None:
    result = export_trial(tuned.storage, STUDY, trial_number=1, out=tmp_path / "t1.yaml")
    assert result.artifact_logged
    assert all("export gate did not run" in note for note in result.notes)  # no hold-out
    run_id = tuned.study.trials[1].user_attrs["mlflow_run_id"]
    artifacts = [a.path for a in tuned.client.list_artifacts(run_id, "export")]
    assert artifacts == ["export/t1.yaml"]
    tags = tuned.client.get_run(run_id).data.tags
    assert tags[T.EXPORTED] == "true"
    assert tags[T.EXPORT_PATH] == str((tmp_path / "t1.yaml").resolve())


def test_existing_file_is_kept_unless_forced(tuned: Tuned, tmp_path: Path) -> None:
    out = tmp_path / "x.yaml"
    out.write_text("keep me\n")
    with pytest.raises(ExportError, match=f"^{out} exists; pass --force to overwrite$"):
        export_trial(tuned.storage, STUDY, out=out)
    assert out.read_text() == "keep me\n"
    export_trial(tuned.storage, STUDY, out=out, force=True)
    assert read_config(out).algorithm == "fix_grad"


def test_interrupted_write_keeps_the_old_file(
    tuned: Tuned, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = export_trial(tuned.storage, STUDY, trial_number=0, out=tmp_path / "a.yaml").path
    before = out.read_text()

    def interrupted(src: str, dst: str) -> None:
        raise OSError("disk pulled")

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(OSError, match="disk pulled"):
        export_trial(tuned.storage, STUDY, trial_number=1, out=out, force=True)
    assert out.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.yaml"]


def test_bad_trials_are_refused(tuned: Tuned, tmp_path: Path) -> None:
    with pytest.raises(ExportError, match=r"--trial 3 .* is FAIL; expected a COMPLETE trial "
                                          r"\(complete: 0, 1, 2\)"):
        export_trial(tuned.storage, STUDY, trial_number=3, out=tmp_path / "f.yaml")
    with pytest.raises(ExportError, match="--trial 9: study 'fix_grad-HS-H' has trials 0-3"):
        export_trial(tuned.storage, STUDY, trial_number=9, out=tmp_path / "f.yaml")
    assert not (tmp_path / "f.yaml").exists()


def test_missing_study_lists_the_studies(tuned: Tuned) -> None:
    with pytest.raises(ExportError, match="no study 'nope' in storage .*; studies there: "
                                          "fix_grad-HS-H"):
        export_trial(tuned.storage, "nope")


def test_missing_storage_file_is_not_created(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'none.db'}"
    with pytest.raises(ExportError, match="no such file"):
        export_trial(url, STUDY)
    assert not (tmp_path / "none.db").exists()


def test_study_without_complete_trial_is_refused(tmp_path: Path) -> None:
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    optuna.create_study(study_name="empty", storage=storage)
    with pytest.raises(ExportError, match="'empty' has no COMPLETE trial"):
        export_trial(storage, "empty", out=tmp_path / "e.yaml")


def test_suggested_params_fill_over_defaults_and_no_run_is_noted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    storage = f"journal:{tmp_path / 'journal.log'}"
    _plain_study(storage, "plain", n=2)
    result = export_trial(storage, "plain")
    assert result.path == Path("runs/exports/plain.yaml") and result.trial_number == 1
    aligner = load_config(result.path)
    assert aligner.params.initial_step_v == 3.0 and aligner.params.min_step_v == 1.0
    assert not result.artifact_logged
    assert "no MLflow run" in result.summary()


def test_unreachable_mlflow_is_a_note_not_a_failure(tmp_path: Path) -> None:
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    _plain_study(storage, "plain", run_id=True)
    bad_uri = f"sqlite:///{tmp_path / 'missing' / 'm.db'}"
    result = export_trial(storage, "plain", out=tmp_path / "p.yaml", tracking_uri=bad_uri)
    assert result.path.exists() and not result.artifact_logged
    assert any("could not log to MLflow run r" in note for note in result.notes)


# --- export_all ------------------------------------------------------------------


def test_export_all_writes_one_file_per_study_and_an_index(tmp_path: Path) -> None:
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    _plain_study(storage, "fix_grad-HS-H", n=2)
    _plain_study(storage, "fix_grad-LS-NH", n=1)
    optuna.create_study(study_name="empty", storage=storage)
    index = export_all(storage, tmp_path / "out")
    assert [r.study_name for r in index.results] == ["fix_grad-HS-H", "fix_grad-LS-NH"]
    assert index.skipped == {"empty": "no COMPLETE trial"}
    data = yaml.safe_load((tmp_path / "out" / INDEX_FILE).read_text())
    entry = data["studies"]["fix_grad-HS-H"]
    assert entry["file"] == "fix_grad-HS-H.yaml" and entry["algorithm"] == "fix_grad"
    assert entry["regime"] == "HS-H" and entry["objective"] == {"score": 0.6}
    assert set(data["studies"]) == {"fix_grad-HS-H", "fix_grad-LS-NH"}
    for entry in data["studies"].values():
        assert load_config(tmp_path / "out" / entry["file"]).name == "fix_grad"
    with pytest.raises(ExportError, match="exist.*pass --force"):
        export_all(storage, tmp_path / "out")
    assert len(export_all(storage, tmp_path / "out", force=True).results) == 2


# --- CLI ---------------------------------------------------------------------------


def test_cli_export_and_all(
    tuned: Tuned, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cli.yaml"
    assert _cli("export", "--study-name", STUDY, "--storage", tuned.storage, "--out", str(out)) == 0
    assert f"-> {out}" in capsys.readouterr().out
    with pytest.raises(ExportError, match="exists; pass --force"):
        _cli("export", "--study-name", STUDY, "--storage", tuned.storage, "--out", str(out))
    assert _cli("export", "--all", "--storage", tuned.storage, "--out", str(tmp_path / "all")) == 0
    assert (tmp_path / "all" / INDEX_FILE).exists()
    with pytest.raises(AligntuneError, match="expected --study-name"):
        _cli("export", "--storage", tuned.storage)
    with pytest.raises(AligntuneError, match="--all .* expected no --study-name"):
        _cli("export", "--all", "--study-name", STUDY, "--storage", tuned.storage)


@pytest.fixture
def config_file(tmp_path: Path) -> Path:
    from algorithms.config import write_config

    return write_config(tmp_path / "c.yaml", "fix_grad", {"initial_step_v": 5.0}, regime="LS-H")


def _align(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    assert _cli("align", *argv) == 0
    return json.loads(capsys.readouterr().out)


def test_align_on_a_scenario_prints_the_summary(
    config_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    summary = _align(capsys, "--config", str(config_file), "--scenario", SCENARIOS[0])
    assert summary["algorithm"] == "fix_grad" and summary["scenario_id"] == SCENARIOS[0]
    assert summary["regime"] == "LS-H" and summary["error"] is None
    assert summary["steps"] > 0 and summary["time_s"] > 0
    assert summary["time_au"] == pytest.approx(summary["time_s"] / SECONDS_PER_AU)
    assert 0 < summary["final_power_w"] <= summary["max_power_w"]
    assert summary["accuracy"] == pytest.approx(summary["final_power_w"] / summary["max_power_w"])
    assert isinstance(summary["success"], bool) and summary["measured_power_w"] > 0
    assert {"final_x", "final_y"} <= set(summary)


def test_align_on_a_scan_uses_the_centre_window_and_plots(
    config_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scan = SCAN_01
    png = tmp_path / "path.png"
    summary = _align(capsys, "--config", str(config_file), "--scan", str(scan),
                     "--regime", "HS-NH", "--plot", str(png))
    assert summary["scenario_id"] == "scan_01_x060_y060" and summary["regime"] == "HS-NH"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    same = _align(capsys, "--config", str(config_file), "--scenario", "scan_01_x060_y060",
                  "--regime", "HS-NH")
    assert (same["final_x"], same["final_y"], same["steps"]) == (
        summary["final_x"], summary["final_y"], summary["steps"])
    other = _align(capsys, "--config", str(config_file), "--scan", str(scan), "--window", "0,120")
    assert other["scenario_id"] == "scan_01_x000_y120"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--scenario", "nope"], "unknown scenario 'nope'"),
        (["--scenario", SCENARIOS[0], "--regime", "XX"], "XX"),
        (["--scan", str(SCAN_01), "--window", "200,0"], "--window 200,0"),
        (["--scenario", SCENARIOS[0], "--window", "0,0"], "--window cuts a window of --scan"),
    ],
)
def test_align_bad_values_raise_one_line_errors(
    config_file: Path, extra: list[str], message: str
) -> None:
    with pytest.raises(AligntuneError, match=message):
        _cli("align", "--config", str(config_file), *extra)


def test_align_rejects_a_bad_config(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema_version: 1\nalgorithm: nope\nparams: {}\n")
    with pytest.raises(AligntuneError, match="algorithm='nope': unknown aligner"):
        _cli("align", "--config", str(bad), "--scenario", SCENARIOS[0])


@pytest.mark.parametrize("regime", [None, "HS-NH", "LS-NH"])
def test_align_times_the_run_under_the_named_regime(
    config_file: Path, capsys: pytest.CaptureFixture[str], regime: str | None
) -> None:
    """align's motion time equals run_one's under the regime it names (the config's LS-H
    when no --regime), and differs from every other paper regime's."""
    from algorithms.config import read_config
    from tuner.eval.regimes import PAPER_REGIMES

    extra = ["--regime", regime] if regime else []
    summary = _align(capsys, "--config", str(config_file), "--scenario", SCENARIOS[0], *extra)
    named = regime or "LS-H"
    assert summary["regime"] == named
    scenario = get_scenario(SCENARIOS[0])
    aligner = read_config(config_file).make_aligner()
    settings = EvaluationSettings(regimes=PAPER_REGIMES, compute="excluded")
    by_regime = {row["regime"]: row for row in run_one(aligner, scenario, 0, settings).rows}
    assert summary["motion_s"] == pytest.approx(by_regime[named]["motion_s"], rel=1e-12)
    assert summary["steps"] == by_regime[named]["steps"]
    for other in set(PAPER_REGIMES) - {named}:
        assert summary["motion_s"] != pytest.approx(by_regime[other]["motion_s"], rel=1e-6)
    assert summary["time_s"] == pytest.approx(summary["motion_s"] + summary["compute_s"])
    assert summary["compute_s"] >= 0.0
