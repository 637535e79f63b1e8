"""``export --register``: versions, the champion alias, ``--from-registry``, the pyfunc, compare."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import optuna
import pytest
from mlflow import MlflowClient

from algorithms.errors import AligntuneError
from tuner.cli import compare as compare_cli
from tuner.cli.export import add_parser
from tuner.errors import GateError, RegistryError
from tuner.tracking import tags as T
from tuner.tracking.registry import (
    CHAMPION,
    GateSummary,
    ModelRef,
    champion_decision,
    champions,
    parse_ref,
    registered_name,
)

optuna.logging.set_verbosity(optuna.logging.WARNING)

MODEL = "aligntune-fix_grad-HS-H"
#: Gate verdicts on the study below (held-out scan_02 and scan_05, 1 seed, noise):
REUSE = {"reuse_measurements": True}  # better, -0.24 s/die
BOTH = {"reuse_measurements": True, "plan_moves": True}  # better, -0.37 s/die
PLAN = {"plan_moves": True}  # no_evidence
WORSE = {"max_iterations": 1}  # worse: refused


class Study:
    """A gated fix_grad study (2 held-out scans) whose trials have MLflow runs in SQLite."""

    def __init__(self, folder: Path, empty_store: Path) -> None:
        self.folder = folder
        self.storage = f"sqlite:///{folder / 'optuna.db'}"
        shutil.copyfile(empty_store, folder / "mlflow.db")
        self.uri = f"sqlite:///{folder / 'mlflow.db'}"
        self.client = MlflowClient(self.uri)
        self.experiment = self.client.create_experiment(
            "fix_grad-HS-H", artifact_location=(folder / "mlartifacts").as_uri())
        self.study = optuna.create_study(storage=self.storage, study_name="fix_grad-HS-H",
                                         direction="minimize")
        attrs = {"algorithm": "fix_grad", "regime": "HS-H", "seeds": 1, "scans_dir": None,
                 "holdout_datasets": ["scan_02", "scan_05"], "train_datasets": ["scan_01"],
                 "compute": "excluded", "noise": [0.01, 1e-9], "failure_cost_s": 60.0,
                 "tracking_uri": self.uri}
        for key, value in attrs.items():
            self.study.set_user_attr(key, value)

    def add(self, params: dict, value: float) -> str:
        """A COMPLETE trial with ``params`` and its own MLflow run (the run id)."""
        run = self.client.create_run(self.experiment, run_name=f"trial-{len(self.study.trials)}")
        self.client.set_terminated(run.info.run_id)
        self.study.add_trial(optuna.trial.create_trial(
            value=value, user_attrs={"aligner_params": params, "mlflow_run_id": run.info.run_id}))
        return run.info.run_id

    def export(self, out: str, *extra: str) -> int:
        return _cli("export", "--study-name", "fix_grad-HS-H", "--storage", self.storage,
                    "--out", str(self.folder / out), *extra)


def _cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="aligntune")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub)
    compare_cli.add_parser(sub)
    args = parser.parse_args(list(argv))
    return args.func(args)


@pytest.fixture(scope="module")
def empty_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A migrated, empty MLflow SQLite store to copy (creating one runs every migration)."""
    path = tmp_path_factory.mktemp("store") / "mlflow.db"
    MlflowClient(f"sqlite:///{path}").search_experiments()
    return path


@pytest.fixture(scope="module")
def registered(tmp_path_factory: pytest.TempPathFactory, empty_store: Path) -> Study:
    """An improving study exported with --register after each of three trials."""
    study = Study(tmp_path_factory.mktemp("registry"), empty_store)
    study.first_run = study.add(REUSE, 5.0)
    assert study.export("v1.yaml", "--register") == 0
    study.second_run = study.add(BOTH, 4.0)
    assert study.export("v2.yaml", "--register") == 0
    study.add(PLAN, 3.0)  # the best on training, but no evidence on held-out dies
    assert study.export("v3.yaml", "--register") == 0
    return study


def test_two_better_exports_make_two_versions_with_champion_on_the_better(
        registered: Study) -> None:
    client = MlflowClient(registered.uri)
    versions = {str(v.version): v for v in client.search_model_versions(f"name = '{MODEL}'")}
    assert sorted(int(v) for v in versions) == [1, 2, 3]
    assert str(client.get_model_version_by_alias(MODEL, CHAMPION).version) == "2"
    assert versions["1"].run_id == registered.first_run
    assert versions["2"].run_id == registered.second_run
    tags = {v: versions[v].tags for v in versions}
    assert [tags[v][T.GATE_VERDICT] for v in ("1", "2", "3")] == ["better", "better",
                                                                  "no_evidence"]
    assert float(tags["2"][T.GATE_DIFFERENCE]) < float(tags["1"][T.GATE_DIFFERENCE]) < 0.0
    assert tags["1"][T.GATE_BASIS] == tags["2"][T.GATE_BASIS]
    assert "beats the paper default" in tags["1"][T.CHAMPION_DECISION]
    assert "champion stays on version 2" in tags["3"][T.CHAMPION_DECISION]
    assert tags["2"][T.STUDY] == "fix_grad-HS-H" and tags["2"][T.TRIAL] == "1"


def test_a_refused_gate_registers_nothing(tmp_path: Path, empty_store: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    study = Study(tmp_path, empty_store)
    study.add(WORSE, 1.0)
    with pytest.raises(GateError, match="nothing registered") as refused:
        study.export("worse.yaml", "--register")
    assert "\n" not in str(refused.value)
    assert "| tuned |" in capsys.readouterr().out  # the gate table still shows why
    assert not (tmp_path / "worse.yaml").exists()
    assert MlflowClient(study.uri).search_registered_models() == []


def test_from_registry_returns_the_exported_bytes(registered: Study, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    champion, one = tmp_path / "champion.yaml", tmp_path / "one.yaml"
    uri = ("--tracking-uri", registered.uri)
    assert _cli("export", "--from-registry", f"{MODEL}@champion", "--out", str(champion),
                *uri) == 0
    assert champion.read_bytes() == (registered.folder / "v2.yaml").read_bytes()
    assert f"{MODEL} version 2" in capsys.readouterr().out
    for ref in (f"{MODEL}@1", f"models:/{MODEL}/1"):
        assert _cli("export", "--from-registry", ref, "--out", str(one), "--force", *uri) == 0
        assert one.read_bytes() == (registered.folder / "v1.yaml").read_bytes()
    assert _cli("export", "--from-registry", f"models:/{MODEL}@champion", "--out", str(one),
                "--force", *uri) == 0
    assert one.read_bytes() == champion.read_bytes()
    with pytest.raises(AligntuneError, match="exists; pass --force"):
        _cli("export", "--from-registry", f"{MODEL}@1", "--out", str(one), *uri)


@pytest.mark.parametrize(("ref", "message"), [
    ("aligntune-nope-HS-H@champion", "no registered model 'aligntune-nope-HS-H'.*"
                                     "aligntune-fix_grad-HS-H"),
    (f"{MODEL}@staging", "no alias 'staging' \\(aliases: champion -> 2; versions: 1, 2, 3\\)"),
    (f"{MODEL}@9", "no version 9 \\(versions: 1, 2, 3\\)"),
    (f"{MODEL}/2", "expected NAME@champion"),
    ("bad name@champion", "only letters"),
])
def test_bad_references_are_one_line_errors(registered: Study, tmp_path: Path, ref: str,
                                            message: str) -> None:
    with pytest.raises(RegistryError, match=message) as error:
        _cli("export", "--from-registry", ref, "--out", str(tmp_path / "x.yaml"),
             "--tracking-uri", registered.uri)
    assert "\n" not in str(error.value) and not (tmp_path / "x.yaml").exists()


#: Loads the champion in a fresh interpreter, predicts two scenarios, reports torch.
_PREDICT = """
import json, sys
import mlflow.pyfunc, pandas as pd
mlflow.set_tracking_uri(sys.argv[1])
model = mlflow.pyfunc.load_model("models:/aligntune-fix_grad-HS-H@champion")
frame = model.predict(pd.DataFrame({"scenario_id": ["scan_01_x060_y060", "scan_02_x000_y060"]}))
print(json.dumps({"rows": frame.to_dict("records"), "torch": "torch" in sys.modules}))
"""


def test_the_champion_loads_as_a_pyfunc_and_predicts_two_scenarios(registered: Study) -> None:
    import mlflow.pyfunc
    import pandas as pd

    mlflow.set_tracking_uri(registered.uri)
    try:
        model = mlflow.pyfunc.load_model(f"models:/{MODEL}@champion")
    finally:
        mlflow.set_tracking_uri(None)
    ids = ["scan_01_x060_y060", "scan_03_x120_y120"]
    frame = model.predict(pd.DataFrame({"scenario_id": ids, "seed": [0, 1]}))
    assert list(frame["scenario_id"]) == ids and list(frame["seed"]) == [0, 1]
    assert {"final_x", "final_y", "final_power_w", "steps", "time_s", "success",
            "verdict"} <= set(frame.columns)
    assert (frame["steps"] > 0).all() and (frame["time_s"] > 0).all()
    with pytest.raises(Exception, match="expected e.g."):
        model.predict(pd.DataFrame({"scenario_id": ["scan_99_x000_y000"]}))


@pytest.mark.slow
def test_the_registered_pyfunc_predicts_two_scenarios_without_torch(registered: Study) -> None:
    import json
    import os
    import subprocess
    import sys

    from algorithms.config import load_config
    from tuner.eval.runs import EvaluationSettings, run_one
    from tuner.sim.scenarios import get_scenario

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    done = subprocess.run([sys.executable, "-c", _PREDICT, registered.uri], env=env,
                          capture_output=True, text=True, check=True)
    answer = json.loads(done.stdout.strip().splitlines()[-1])
    assert answer["torch"] is False
    rows = answer["rows"]
    assert [r["scenario_id"] for r in rows] == ["scan_01_x060_y060", "scan_02_x000_y060"]
    aligner = load_config(registered.folder / "v2.yaml")
    for row in rows:
        expected = run_one(aligner, get_scenario(row["scenario_id"]), 0,
                           EvaluationSettings(regimes=("HS-H",))).rows[0]
        for key in ("final_x", "final_y", "final_power_w", "steps", "success", "verdict"):
            assert row[key] == expected[key], key
        assert row["time_s"] > 0 and row["regime"] == "HS-H" and row["seed"] == 0


def test_compare_shows_which_version_holds_champion(registered: Study,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    frame = champions(registered.uri)
    assert frame.to_dict("records")[0] | {"gate_difference_s_per_die": None} == {
        "registered_model": MODEL, "champion": "2", "gate_verdict": "better",
        "gate_difference_s_per_die": None, "study": "fix_grad-HS-H", "trial": "1",
        "run_id": registered.second_run, "versions": 3}
    _cli("compare", "--tracking-uri", registered.uri)
    out = capsys.readouterr().out
    assert "registered models" in out and MODEL in out and registered.second_run in out


def test_register_needs_study_name_and_from_registry_needs_out(tmp_path: Path) -> None:
    with pytest.raises(AligntuneError, match="expected it with --study-name, not --all"):
        _cli("export", "--all", "--register", "--storage", f"sqlite:///{tmp_path / 'x.db'}")
    with pytest.raises(AligntuneError, match="needs --out FILE.yaml"):
        _cli("export", "--from-registry", f"{MODEL}@champion")
    with pytest.raises(AligntuneError, match="without --study-name"):
        _cli("export", "--from-registry", f"{MODEL}@1", "--study-name", "s", "--out", "x.yaml")


def test_champion_decision_rules() -> None:
    better = GateSummary("better", -0.2, "b", 2.0)
    assert champion_decision(better, None)[0]
    assert not champion_decision(GateSummary("no_evidence", -0.5, "b"), None)[0]
    assert champion_decision(GateSummary("better", -0.3, "b", 2.0), ("1", better))[0]
    assert not champion_decision(GateSummary("better", -0.2, "b", 2.0), ("1", better))[0]
    tied = champion_decision(GateSummary("better", -0.205, "b", 2.0), ("1", better))
    assert not tied[0] and "not lower by more than 0.0100 s/die" in tied[1]
    assert not champion_decision(GateSummary("better", -0.9, "other"), ("1", better))[0]
    assert champion_decision(better, ("1", GateSummary("none", None, "")))[0]


def test_names_and_references() -> None:
    assert registered_name("fix_grad", "HS-H") == MODEL
    assert registered_name("peak_fit", "my regime/v2") == "aligntune-peak_fit-my_regime_v2"
    assert parse_ref(f"{MODEL}@champion") == ModelRef(MODEL, alias="champion")
    assert parse_ref(f"{MODEL}@3") == ModelRef(MODEL, version="3")
    assert parse_ref(f"models:/{MODEL}/3") == ModelRef(MODEL, version="3")
    assert parse_ref(f"models:/{MODEL}@champion") == ModelRef(MODEL, alias="champion")
    with pytest.raises(RegistryError, match="not a number"):
        parse_ref(f"models:/{MODEL}/latest")


def test_version_tags_never_hold_a_password() -> None:
    from tuner.tracking.registry import version_tags

    record = {"study": "s", "trial": 3, "storage": "postgresql://u:hunter2@db.example/optuna",
              "gate": {"verdict": "better", "difference_s_per_die": -0.2,
                       "source": "https://u:hunter2@scans.example/set"}}
    tags = version_tags(record, "0" * 64)
    assert "hunter2" not in repr(tags) and tags[T.STORAGE] == "postgresql://u:***@db.example/optuna"
    assert tags[T.GATE_VERDICT] == "better" and tags[T.TRIAL] == "3"


def test_a_trial_without_a_run_is_exported_but_not_registered(tmp_path: Path) -> None:
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    study = optuna.create_study(storage=storage, study_name="fix_grad-HS-H")
    study.set_user_attr("algorithm", "fix_grad")
    study.set_user_attr("regime", "HS-H")
    study.add_trial(optuna.trial.create_trial(value=1.0, user_attrs={"aligner_params": {}}))
    with pytest.raises(RegistryError, match="exported, but not registered: its trial has no "
                                            "MLflow run") as error:
        _cli("export", "--study-name", "fix_grad-HS-H", "--storage", storage, "--out",
             str(tmp_path / "c.yaml"), "--register")
    assert "\n" not in str(error.value) and (tmp_path / "c.yaml").exists()
