"""Bad input to every command: one line on stderr, exit 2, no traceback, nothing written.

Each case runs ``tuner.cli.main`` in-process in a fresh working folder (so the
default ``runs/`` paths land there) holding a few prepared files, and checks that
the folder's files, names and bytes, are the same afterwards: no study, no MLflow
database or run, no output folder, no half-written file. The surface cache
(``$ALIGNTUNE_CACHE_DIR``) is pointed outside that folder: it is a
content-addressed cache, not an output.

Cases already covered end to end elsewhere are not repeated here (see
``docs/bad_input.md``): ``tests/tuner/cli/test_cli.py::test_bad_arguments_are_one_line_and_exit_2``,
``test_malformed_csv_is_one_line_and_exit_2``, ``test_empty_scans_folder_is_refused``,
``test_benchmark_config_that_fails_validation`` and
``tests/tuner/optimize/test_study.py::test_bad_tune_arguments_are_one_line_exit_2``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import optuna
import pytest

from algorithms import make_aligner
from algorithms.config import dump_config
from tuner.cli.main import main
from tuner.sim.scans import bundled_scans_dir

SECRET = "hunter2"
PG_DOWN = f"postgresql+psycopg2://u:{SECRET}@127.0.0.1:1/x"
PG_DOWN_MASKED = "postgresql+psycopg2://u:***@127.0.0.1:1/x"
HTTP_DOWN = f"http://u:{SECRET}@127.0.0.1:9"
STUDY = "fix_grad-HS-H"
TUNE = ["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "2"]
TUNE_ALL = ["tune-all", "--algorithms", "fix_grad", "--regimes", "HS-H", "--trials", "2"]
EXPORT = ["export", "--study-name", STUDY, "--storage", "sqlite:///o.db"]
ALIGN = ["align", "--config", "good.yaml"]
SCENARIO = ["--scenario", "scan_01_x060_y060"]

optuna.logging.set_verbosity(optuna.logging.WARNING)


def _case(case_id: str, argv: list[str], needle: str) -> object:
    return pytest.param(argv, needle, id=case_id)


CASES = [
    # scenarios / regimes
    _case("scenarios-missing-scans", ["scenarios", "--scans", "nowhere"],
          "scan folder nowhere does not exist"),
    _case("regimes-bad-format", ["regimes", "--format", "xml"],
          "argument --format: invalid choice: 'xml'"),
    # benchmark
    _case("benchmark-negative-seeds", ["benchmark", "--seeds", "-1"],
          "argument --seeds: got -1; expected an integer >= 1"),
    _case("benchmark-zero-jobs", ["benchmark", "--jobs", "0"],
          "argument --jobs: got 0; expected an integer >= 1"),
    _case("benchmark-missing-config", ["benchmark", "--config", "missing.yaml"],
          "cannot read --config 'missing.yaml': No such file or directory; expected a YAML file"),
    _case("benchmark-config-not-yaml", ["benchmark", "--config", "notyaml.yaml"],
          "--config 'notyaml.yaml' is not valid YAML at line 2, column 1"),
    _case("benchmark-config-unknown-aligner", ["benchmark", "--config", "simplex.yaml"],
          "unknown aligner 'simplex'; expected one of"),
    _case("benchmark-empty-scans", ["benchmark", "--scans", "empty", "--algorithms", "fix_grad"],
          "scan folder empty holds no *.csv file; expected scan CSVs"),
    _case("benchmark-malformed-csv", ["benchmark", "--scans", "bad", "--algorithms", "fix_grad"],
          "bad/bad.csv: line 3: power value 'oops' is not a number"),
    _case("benchmark-bad-compute", ["benchmark", "--compute", "bogus"],
          "argument --compute: invalid choice: 'bogus'"),
    _case("benchmark-negative-compute-s", ["benchmark", "--compute-s-per-move", "-1"],
          "got -1.0; expected a number >= 0"),
    _case("benchmark-out-is-a-file", ["benchmark", "--out", "taken.yaml"],
          "--out 'taken.yaml' is a file; expected a folder"),
    # tune
    _case("tune-negative-trials", [*TUNE[:-1], "-1"],
          "argument --trials: got -1; expected an integer >= 1"),
    _case("tune-zero-workers", [*TUNE, "--n-workers", "0"],
          "argument --n-workers: got 0; expected an integer >= 1"),
    _case("tune-negative-workers", [*TUNE, "--n-workers", "-3"],
          "argument --n-workers: got -3; expected an integer >= 1"),
    _case("tune-zero-seeds", [*TUNE, "--seeds", "0"],
          "argument --seeds: got 0; expected an integer >= 1"),
    _case("tune-unknown-pruner", [*TUNE, "--pruner", "bogus"],
          "unknown pruner 'bogus'; expected one of median, halving, none"),
    _case("tune-unknown-objectives", [*TUNE, "--objectives", "foo"],
          "objectives 'foo' are not supported; expected 'expected_s', 'score' or 'success,time'"),
    _case("tune-cmaes-two-objectives",
          [*TUNE, "--objectives", "success,time", "--sampler", "cmaes"],
          "sampler 'cmaes' is single-objective; expected tpe, gp, random or nsga2"),
    _case("tune-missing-scans", [*TUNE, "--scans", "nowhere"],
          "scan folder nowhere does not exist"),
    _case("tune-empty-scans", [*TUNE, "--scans", "empty"],
          "scan folder empty holds no *.csv file"),
    _case("tune-malformed-csv", [*TUNE, "--scans", "bad"],
          "power value 'oops' is not a number"),
    _case("tune-holdout-too-many", [*TUNE, "--scans", "good", "--holdout", "3"],
          "holdout=3 scans; expected 0 to 2"),
    _case("tune-holdout-negative", [*TUNE, "--scans", "good", "--holdout", "-1"],
          "holdout=-1 scans; expected 0 to 2"),
    _case("tune-holdout-unknown-scan", [*TUNE, "--scans", "good", "--holdout", "scan_99"],
          "holdout scans ['scan_99'] are not in the suite"),
    _case("tune-storage-unreachable", [*TUNE, "--storage", PG_DOWN],
          f"cannot open storage '{PG_DOWN_MASKED}'"),
    _case("tune-storage-unparsable", [*TUNE, "--storage", "sqlite:/relative.db"],
          "cannot open storage 'sqlite:/relative.db': Could not parse SQLAlchemy URL"),
    _case("tune-storage-under-a-file", [*TUNE, "--storage", "sqlite:///taken.yaml/o.db"],
          "taken.yaml' is a file, so the database cannot be created under it"),
    _case("tune-tracking-server-unreachable", [*TUNE, "--tracking-uri", HTTP_DOWN],
          "cannot reach MLflow tracking server at http://u:***@127.0.0.1:9"),
    _case("tune-tracking-database-unreachable",
          [*TUNE, "--tracking-uri", f"postgresql://u:{SECRET}@127.0.0.1:1/x"],
          "cannot reach MLflow tracking database postgresql://u:***@127.0.0.1:1/x"),
    _case("tune-tracking-missing-folder", [*TUNE, "--tracking-uri", "sqlite:///nowhere/m.db"],
          "SQLite tracking URI 'sqlite:///nowhere/m.db' points into missing folder"),
    _case("tune-tracking-unsupported", [*TUNE, "--tracking-uri", "bogus"],
          "unsupported tracking URI 'bogus'; expected one of"),
    # tune-all
    _case("tune-all-unknown-aligner", ["tune-all", "--algorithms", "simplex", "--trials", "2"],
          "unknown aligner 'simplex'; expected one of"),
    _case("tune-all-unknown-regime", ["tune-all", "--regimes", "XX", "--trials", "2"],
          "unknown regime 'XX'; expected one of HS-H, HS-NH, LS-H, LS-NH"),
    _case("tune-all-zero-trials", ["tune-all", "--trials", "0"],
          "argument --trials: got 0; expected an integer >= 1"),
    _case("tune-all-zero-workers", ["tune-all", "--trials", "2", "--n-workers", "0"],
          "argument --n-workers: got 0; expected an integer >= 1"),
    _case("tune-all-unknown-sampler", [*TUNE_ALL, "--sampler", "anneal"],
          "unknown sampler 'anneal'; expected one of tpe, gp, cmaes, random, nsga2"),
    _case("tune-all-malformed-csv", [*TUNE_ALL, "--scans", "bad"],
          "power value 'oops' is not a number"),
    _case("tune-all-storage-unreachable", [*TUNE_ALL, "--storage", PG_DOWN],
          f"cannot open storage '{PG_DOWN_MASKED}'"),
    _case("tune-all-tracking-unreachable", [*TUNE_ALL, "--tracking-uri", HTTP_DOWN],
          "cannot reach MLflow tracking server at http://u:***@127.0.0.1:9"),
    # compare
    _case("compare-tracking-server-unreachable", ["compare", "--tracking-uri", HTTP_DOWN],
          "cannot reach MLflow tracking server at http://u:***@127.0.0.1:9"),
    _case("compare-tracking-database-unreachable", ["compare", "--tracking-uri", PG_DOWN],
          f"cannot reach MLflow tracking database {PG_DOWN_MASKED}"),
    _case("compare-tracking-missing-folder",
          ["compare", "--tracking-uri", "sqlite:///nowhere/m.db"],
          "points into missing folder"),
    _case("compare-tracking-unsupported", ["compare", "--tracking-uri", "bogus"],
          "unsupported tracking URI 'bogus'"),
    _case("compare-bad-format", ["compare", "--format", "xml"],
          "argument --format: invalid choice: 'xml'"),
    # export
    _case("export-no-study-name", ["export"], "expected --study-name NAME (or --all)"),
    _case("export-unknown-study", ["export", "--study-name", "nope", "--storage", "sqlite:///o.db"],
          "no study 'nope' in storage 'sqlite:///o.db'; studies there: fix_grad-HS-H"),
    _case("export-missing-storage", ["export", "--study-name", STUDY, "--storage",
                                     "sqlite:///missing.db"],
          "storage 'sqlite:///missing.db': no such file 'missing.db'"),
    _case("export-missing-journal", ["export", "--study-name", STUDY, "--storage",
                                     "journal:missing.log"],
          "storage 'journal:missing.log': no such file 'missing.log'"),
    _case("export-storage-unreachable", ["export", "--study-name", STUDY, "--storage", PG_DOWN],
          f"cannot open storage '{PG_DOWN_MASKED}'"),
    _case("export-storage-unsupported",
          ["export", "--study-name", STUDY, "--storage", f"redis://u:{SECRET}@127.0.0.1/0"],
          "storage URL 'redis://u:***@127.0.0.1/0' is not supported"),
    _case("export-unknown-trial", [*EXPORT, "--trial", "9"],
          "--trial 9: study 'fix_grad-HS-H' has trials 0-0"),
    _case("export-negative-trial", [*EXPORT, "--trial", "-1"],
          "argument --trial: got -1; expected an integer >= 0"),
    _case("export-all-with-trial",
          ["export", "--all", "--trial", "1", "--storage", "sqlite:///o.db"],
          "--all exports every study's best trial; expected no --study-name or --trial"),
    _case("export-out-exists", [*EXPORT, "--out", "taken.yaml"],
          "taken.yaml exists; pass --force to overwrite"),
    _case("export-tracking-unreachable", [*EXPORT, "--tracking-uri", HTTP_DOWN],
          "cannot reach MLflow tracking server at http://u:***@127.0.0.1:9"),
    _case("export-register-with-all", ["export", "--all", "--register"],
          "--register registers one study's export; expected it with --study-name, not --all"),
    _case("export-from-registry-bad-name",
          ["export", "--from-registry", "aligntune-fix_grad-HS-H", "--out", "c.yaml"],
          "--from-registry 'aligntune-fix_grad-HS-H': expected NAME@champion, NAME@<version>"),
    _case("export-from-registry-without-out",
          ["export", "--from-registry", "aligntune-fix_grad-HS-H@champion"],
          "--from-registry needs --out FILE.yaml"),
    _case("export-from-registry-unreachable",
          ["export", "--from-registry", "aligntune-fix_grad-HS-H@champion", "--out", "c.yaml",
           "--tracking-uri", HTTP_DOWN],
          "cannot reach MLflow tracking server at http://u:***@127.0.0.1:9"),
    # align
    _case("align-missing-config", ["align", "--config", "missing.yaml", *SCENARIO],
          "cannot read config 'missing.yaml'"),
    _case("align-config-fails-validation", ["align", "--config", "badexport.yaml", *SCENARIO],
          "badexport.yaml: params: missing fix_grad parameter(s)"),
    _case("align-config-not-yaml", ["align", "--config", "notyaml.yaml", *SCENARIO],
          "notyaml.yaml: not valid YAML at line 2, column 1"),
    _case("align-unknown-scenario", [*ALIGN, "--scenario", "nope"],
          "unknown scenario 'nope'; expected one of the 72 ids"),
    _case("align-negative-seed", [*ALIGN, *SCENARIO, "--seed", "-1"],
          "argument --seed: got -1; expected an integer >= 0"),
    _case("align-malformed-csv", [*ALIGN, "--scan", "bad/bad.csv"],
          "bad/bad.csv: line 3: power value 'oops' is not a number"),
    _case("align-missing-scan", [*ALIGN, "--scan", "missing.csv"],
          "missing.csv: cannot read the scan file"),
    _case("align-bad-window", [*ALIGN, "--scan", "good/scan_01.csv", "--window", "abc"],
          "argument --window: 'abc': expected two integer offsets"),
    _case("align-empty-scans", [*ALIGN, *SCENARIO, "--scans", "empty"],
          "scan folder empty holds no *.csv file"),
    _case("align-plot-not-png", [*ALIGN, *SCENARIO, "--plot", "path.txt"],
          "--plot 'path.txt': expected a .png file name"),
    _case("align-no-scenario", ALIGN, "one of the arguments --scan --scenario --bench is required"),
]


@pytest.fixture(autouse=True)
def _isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
              tmp_path_factory: pytest.TempPathFactory) -> None:
    """A fresh working folder; the surface cache and MLflow defaults kept out of it."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("ALIGNTUNE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "surfaces"))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)


def _prepare(root: Path, argv: list[str]) -> None:
    """The files the cases point at."""
    (root / "empty").mkdir()
    (root / "bad").mkdir()
    (root / "bad" / "bad.csv").write_text("x,y,power\n0,0,1e-6\n4,0,oops\n")
    (root / "good").mkdir()
    for name in ("scan_01", "scan_04", "scan_07"):
        source = bundled_scans_dir() / f"{name}.csv"
        (root / "good" / f"{name}.csv").write_bytes(source.read_bytes())
    (root / "notyaml.yaml").write_text("a: [1,\n")
    (root / "simplex.yaml").write_text("simplex: {}\n")
    (root / "badexport.yaml").write_text(
        "schema_version: 1\nalgorithm: fix_grad\nparams: {initial_step_v: -4}\n"
    )
    (root / "taken.yaml").write_text("keep\n")
    params = make_aligner("fix_grad", {}).params.model_dump(mode="json")
    (root / "good.yaml").write_text(dump_config("fix_grad", params, "HS-H", {}))
    if "sqlite:///o.db" in argv:
        study = optuna.create_study(study_name=STUDY, storage=f"sqlite:///{root / 'o.db'}",
                                    direction="maximize")
        for key, value in (("algorithm", "fix_grad"), ("regime", "HS-H"),
                           ("objectives", ["score"])):
            study.set_user_attr(key, value)
        study.add_trial(optuna.trial.create_trial(
            params={"initial_step_v": 2.0}, value=0.5, user_attrs={"mlflow_run_id": "r"},
            distributions={"initial_step_v": optuna.distributions.FloatDistribution(1.5, 8.0)},
        ))


def _contents(root: Path) -> dict[str, str]:
    """Every file and folder under ``root``: name -> sha256 of the bytes ('' for folders)."""
    return {
        str(path.relative_to(root)): hashlib.sha256(path.read_bytes()).hexdigest()
        if path.is_file() else ""
        for path in sorted(root.rglob("*"))
    }


@pytest.mark.parametrize(("argv", "needle"), CASES)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    _prepare(tmp_path, argv)
    before = _contents(tmp_path)
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse exits on its own errors
        code = exit_.code
    out, err = capsys.readouterr()
    assert code == 2, err
    assert out == ""
    assert len(err.splitlines()) == 1, err
    assert err.startswith("aligntune: error: ") and "Traceback" not in err
    assert needle in err, err
    assert SECRET not in err
    assert _contents(tmp_path) == before
