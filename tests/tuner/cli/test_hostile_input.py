"""The hostile-input sweep's cases: each ends in one line and exit 2 (or works), nothing lost.

Every case ran into a traceback, a silent wrong run or a half-written output
before it was fixed (``docs/bad_input.md``). Full disks are simulated by making
the writer raise ``ENOSPC``; the real check on a small tmpfs is in the docs.
"""

from __future__ import annotations

import errno
import hashlib
import logging
from pathlib import Path

import numpy as np
import optuna
import pytest

from tuner.cli.main import main
from tuner.sim.scans import bundled_scans_dir

TUNE = ["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "1",
        "--no-tracking", "--quiet"]

optuna.logging.set_verbosity(optuna.logging.WARNING)


@pytest.fixture(autouse=True)
def _isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
              tmp_path_factory: pytest.TempPathFactory) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("ALIGNTUNE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "surfaces"))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)


def _files(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            if p.is_file() else "" for p in sorted(root.rglob("*"))}


def _prepare(root: Path) -> None:
    """The hostile files the cases point at."""
    bomb = ['a: &a ["x","x","x","x","x","x","x","x","x"]']
    for prev, name in zip("abcdefgh", "bcdefghi"):
        bomb.append(f"{name}: &{name} [{','.join([f'*{prev}'] * 9)}]")
    (root / "bomb.yaml").write_text("\n".join(bomb) + "\n")
    (root / "binary.yaml").write_bytes(bytes(range(128, 256)) * 4)
    (root / "intkey.yaml").write_text("1: 2\n")
    (root / "inf_creep.yaml").write_text("creep_t0_s: .inf\n")
    (root / "inf_drift.yaml").write_text("drift_um_per_min: .inf\n")
    (root / "nan.yaml").write_text("creep_gamma: .nan\n")
    (root / "yes.yaml").write_text('hysteresis: "yes"\n')
    (root / "string_param.yaml").write_text('fix_grad:\n  initial_step_v: "6.0"\n')
    (root / "taken.txt").write_text("keep\n")
    (root / "folder").mkdir()
    (root / "evil").mkdir()
    (root / "evil" / "manifest.yaml").write_text(
        "scans:\n- {file: /etc/passwd, family: gaussian}\n")
    (root / "big").mkdir()
    xs = np.arange(0, 120.1, 120 / 59)[:60]
    rows = [f"{x:.4f},{y:.4f},{1e-6:.3e}" for x in xs for y in xs]
    (root / "big" / "big.csv").write_text("x,y,power\n" + "\n".join(rows) + "\n")


CASES = [
    ("bug3-failure-cost-inf", ["benchmark", "--failure-cost-s", "inf"],
     "argument --failure-cost-s: got inf; expected a finite number >= 0"),
    ("bug3-tune-failure-cost-nan", [*TUNE, "--failure-cost-s", "nan"],
     "argument --failure-cost-s: got nan; expected a number >= 0"),
    ("bug4-tune-negative-seed", [*TUNE, "--seed=-1"],
     "argument --seed: got -1; expected an integer >= 0"),
    ("bug4-wafer-negative-seed", ["wafer", "--algorithm", "peak_fit", "--seed=-1"],
     "argument --seed: got -1; expected an integer >= 0"),
    ("bug5-align-alias-bomb", ["align", "--config", "bomb.yaml", "--scenario",
                               "scan_01_x060_y060"], "YAML nodes through its aliases"),
    ("bug5-benchmark-alias-bomb", ["benchmark", "--config", "bomb.yaml"],
     "YAML nodes through its aliases"),
    ("bug5-physics-alias-bomb", ["benchmark", "--physics", "bomb.yaml"],
     "YAML nodes through its aliases"),
    ("bug6-benchmark-binary-config", ["benchmark", "--config", "binary.yaml"],
     "cannot read --config 'binary.yaml': not UTF-8 text"),
    ("bug6-wafer-binary-config", ["wafer", "--algorithm", "peak_fit", "--config",
                                  "binary.yaml", "--no-tracking"],
     "cannot read --config 'binary.yaml': not UTF-8 text"),
    ("bug7-physics-binary", ["benchmark", "--physics", "binary.yaml"],
     "physics file 'binary.yaml': not UTF-8 text"),
    ("bug7-physics-int-key", ["benchmark", "--physics", "intkey.yaml"],
     "physics file 'intkey.yaml': key 1 is not a field name"),
    ("bug7-physics-inf-creep", ["benchmark", "--physics", "inf_creep.yaml"],
     "creep_t0_s: Input should be a finite number"),
    ("bug8-scan-too-big", ["scenarios", "--scans", "big"],
     "big: 3600 points; the RBF ground truth serves at most 2500"),
    ("bug11-export-all-out-file", ["export", "--all", "--out", "taken.txt"],
     "--out 'taken.txt' is a file; --all writes a folder"),
    ("bug11-export-out-folder", ["export", "--study-name", "s", "--out", "folder", "--force"],
     "--out 'folder' is a folder; expected the config file"),
    ("bug11-scans-generate-out-file", ["scans", "generate", "--n", "2", "--seed", "0",
                                       "--out", "taken.txt"],
     "--out 'taken.txt' is a file; expected a folder"),
    ("bug13-emulate-port", ["emulate", "--port", "70000"],
     "argument --port: got 70000; expected a TCP port 0-65535"),
    ("bug14-tune-in-memory", [*TUNE, "--storage", "sqlite://"],
     "storage 'sqlite://' is an in-memory database"),
    ("bug14-tune-memory-path", [*TUNE, "--storage", "sqlite:///:memory:"],
     "is an in-memory database"),
    ("weak1-storage-missing-folder", [*TUNE, "--storage", "sqlite:///nowhere/dir/x.db"],
     "points into missing folder"),
    ("weak1-journal-missing-folder", [*TUNE, "--storage", "journal:nowhere/dir/j.log"],
     "points into missing folder"),
    ("weak2-file-tracking-missing-folder",
     ["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "1",
      "--tracking-uri", "file:///nonexistent/dir/mlruns"], "points into missing folder"),
    ("bug1-http-password-with-slash", ["compare", "--tracking-uri", "http://u:s3cr/et@127.0.0.1:9"],
     "the password holds '/', '?' or '#', which an HTTP URL cannot carry raw"),
    ("bug1-http-password-with-hash", ["benchmark", "--tracking-uri", "http://u:s3#cr@127.0.0.1:9"],
     "the password holds '/', '?' or '#'"),
    ("weak7-empty-regimes", ["benchmark", "--regimes", ""],
     "argument --regimes: '' names nothing"),
    ("weak7-empty-algorithms", ["benchmark", "--algorithms", " , "],
     "argument --algorithms: ' , ' names nothing"),
    ("weak8-string-param", ["benchmark", "--config", "string_param.yaml", "--algorithms",
                            "fix_grad"], "fix_grad.initial_step_v='6.0': expected a number"),
    ("weak10-physics-inf-drift", ["benchmark", "--physics", "inf_drift.yaml"],
     "drift_um_per_min: Input should be a finite number"),
    ("weak10-physics-nan", ["benchmark", "--physics", "nan.yaml"],
     "creep_gamma: Input should be a finite number"),
    ("weak10-physics-string-bool", ["benchmark", "--physics", "yes.yaml"],
     "hysteresis: Input should be a valid boolean"),
    ("weak11-manifest-escapes-folder", ["scans", "plot", "--scans", "evil", "--out", "p.png"],
     "file '/etc/passwd' is outside the folder"),
]


@pytest.mark.parametrize(("argv", "needle"), [pytest.param(a, n, id=i) for i, a, n in CASES])
def test_hostile_input_is_one_line_exit_2_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    _prepare(tmp_path)
    before = _files(tmp_path)
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    out, err = capsys.readouterr()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert needle in err, err
    assert "root:" not in err  # /etc/passwd's first line
    assert "s3cr" not in err and "et@127" not in err
    assert _files(tmp_path) == before


# --- bug 12: a hand-written manifest without a family's knobs ---------------------------


def test_scans_plot_draws_a_hand_written_manifest_without_knobs(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "hand"
    folder.mkdir()
    (folder / "s.csv").write_bytes((bundled_scans_dir() / "scan_01.csv").read_bytes())
    (folder / "manifest.yaml").write_text("scans:\n- {file: s.csv, family: elliptic}\n")
    code = main(["scans", "plot", "--scans", str(folder), "--out", str(tmp_path / "p.png"),
                 "--per-family", "1"])
    assert code == 0, capsys.readouterr().err
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"


# --- bug 9: a full disk --------------------------------------------------------------------


def _no_space(*args: object, **kwargs: object) -> None:
    raise OSError(errno.ENOSPC, "No space left on device", "results.csv")


def test_benchmark_on_a_full_disk_is_one_line_and_leaves_no_partial_folder(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import tuner.report.benchmark as report

    written: list[str] = []
    real = report.atomic_write_text

    def fills_up(path: Path, text: str) -> Path:  # the third file finds the disk full
        if len(written) == 2:
            _no_space()
        written.append(Path(path).name)
        return real(path, text)

    monkeypatch.setattr(report, "atomic_write_text", fills_up)
    _one(tmp_path)
    code = main(["benchmark", "--algorithms", "fix_grad", "--regimes", "HS-H", "--scans", "one",
                 "--out", "B", "--no-tracking", "--quiet", "--jobs", "1"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "No space left on device writing 'results.csv'" in err
    assert len(written) == 2  # two files were written, into the stage
    assert not (tmp_path / "B").exists()
    assert not list(tmp_path.glob(".B.partial-*"))


def _one(root: Path) -> None:
    """``root/one``: a folder of one bundled scan."""
    (root / "one").mkdir()
    (root / "one" / "scan_01.csv").write_bytes((bundled_scans_dir() / "scan_01.csv").read_bytes())


def test_scans_generate_on_a_full_disk_leaves_no_scans_without_a_manifest(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import tuner.sim.world_files as world_files

    real = world_files.atomic_write_text
    monkeypatch.setattr(world_files, "atomic_write_text",
                        lambda path, text: _no_space() if Path(path).name == "manifest.yaml"
                        else real(path, text))
    code = main(["scans", "generate", "--n", "2", "--seed", "0", "--out", "W"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "No space left" in err, err
    assert not (tmp_path / "W").exists()


def test_export_force_on_a_full_disk_keeps_the_old_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import algorithms.files as files

    storage = f"sqlite:///{tmp_path / 'o.db'}"
    study = optuna.create_study(study_name="fix_grad-HS-H", storage=storage,
                                direction="maximize")
    for key, value in (("algorithm", "fix_grad"), ("regime", "HS-H"), ("objectives", ["score"])):
        study.set_user_attr(key, value)
    study.add_trial(optuna.trial.create_trial(
        params={"initial_step_v": 2.0}, value=0.5,
        distributions={"initial_step_v": optuna.distributions.FloatDistribution(1.5, 8.0)}))
    (tmp_path / "old.yaml").write_text("old\n")

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(files.os, "fsync", full)
    code = main(["export", "--study-name", "fix_grad-HS-H", "--storage", storage,
                 "--out", "old.yaml", "--force", "--allow-regression"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "No space left" in err, err
    assert (tmp_path / "old.yaml").read_text() == "old\n"
    assert not list(tmp_path.glob(".old.yaml.*.tmp"))


@pytest.mark.parametrize("message", [
    "(sqlite3.OperationalError) database or disk is full",
    "(sqlite3.OperationalError) attempt to write a readonly database",
])
def test_a_database_refusing_writes_is_one_line(message: str) -> None:
    from tuner.cli.args import disk_problem

    try:
        try:
            raise RuntimeError(message)
        except RuntimeError as inner:
            raise ValueError("optuna wrapped it") from inner
    except ValueError as exc:
        problem = disk_problem(exc)
    assert problem is not None and "refused a write" in problem
    assert disk_problem(ValueError("a bug")) is None


# --- incomplete folders ----------------------------------------------------------------------


def test_a_staged_folder_is_all_or_nothing_and_a_rerun_replaces_an_incomplete_one(
        tmp_path: Path) -> None:
    from tuner.report.folders import INCOMPLETE_MARKER, is_incomplete, staged_folder

    out = tmp_path / "B"
    with pytest.raises(KeyboardInterrupt), staged_folder(out) as stage:
        (stage / "results.csv").write_text("half\n")
        raise KeyboardInterrupt
    assert not out.exists() and not list(tmp_path.glob(".B.partial-*"))
    out.mkdir()  # a folder a killed publish left behind
    (out / INCOMPLETE_MARKER).write_text("")
    (out / "results.csv").write_text("old\n")
    assert is_incomplete(out)
    dead = tmp_path / ".B.partial-999999999-x"  # a stage whose writer is gone
    dead.mkdir()
    with staged_folder(out) as stage:
        (stage / "results.csv").write_text("new\n")
        (stage / "sub").mkdir()
        (stage / "sub" / "f.txt").write_text("f\n")
    assert not is_incomplete(out) and not dead.exists()
    assert (out / "results.csv").read_text() == "new\n" and (out / "sub" / "f.txt").exists()


# --- weak 6: Ctrl-C during tune -----------------------------------------------------------


def test_ctrl_c_in_tune_is_one_line_and_exit_130(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import tuner.optimize.run as run

    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(run, "run_study", interrupted)
    _one(tmp_path)
    code = main([*TUNE, "--scans", "one", "--holdout", "0", "--storage", "sqlite:///o.db"])
    err = capsys.readouterr().err
    assert code == 130
    assert err.splitlines() == ["aligntune: interrupted; completed trials of 'fix_grad-HS-H' "
                                "are kept, rerun the same command to resume"]


def test_optuna_logs_no_traceback_for_an_interrupted_trial() -> None:
    from tuner.optimize.run import drop_interrupt_tracebacks

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    drop_interrupt_tracebacks()
    drop_interrupt_tracebacks()  # idempotent: one filter per handler
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt:
        import sys

        interrupted = logging.LogRecord("optuna.study._optimize", logging.WARNING, __file__, 1,
                                        "Trial 0 failed", None, sys.exc_info())
    plain = logging.LogRecord("optuna.study._optimize", logging.WARNING, __file__, 1,
                              "Trial 1 finished", None, None)
    handlers = logging.getLogger("optuna").handlers
    assert handlers
    for handler in handlers:
        named = [f for f in handler.filters if getattr(f, '__name__', '') == 'no_interrupt']
        assert len(named) == 1
        assert not handler.filter(interrupted) and handler.filter(plain)


# --- weak 12: a planted cached surface ------------------------------------------------------


def test_a_nan_cached_surface_is_rebuilt_not_trusted(tmp_path: Path) -> None:
    from tuner.sim.scans import read_scan
    from tuner.sim.surfaces import ReconstructionParams, cache_key, cached_surface

    scan = read_scan(bundled_scans_dir() / "scan_01.csv")
    key = cache_key(scan, ReconstructionParams())
    good = cached_surface(scan, cache_dir=tmp_path)
    planted = tmp_path / f"surface_{key}.npz"
    np.savez(planted, grid_w=np.full_like(good.grid_w, np.nan),
             measured_box_v=np.asarray(good.measured_box_v),
             measured_peak_w=np.asarray(good.measured_peak_w))
    again = cached_surface(scan, cache_dir=tmp_path)
    assert np.isfinite(again.grid_w).all()
    assert np.array_equal(again.grid_w, good.grid_w)


# --- bug 10: a tracking store created on a full disk -------------------------------------


def test_a_tracking_store_that_fails_while_created_is_not_left_half_made(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import mlflow

    from tuner.errors import TrackingError
    from tuner.tracking.tracker import open_client

    uri = f"sqlite:///{tmp_path / 'm.db'}"
    real = mlflow.MlflowClient.search_experiments

    def full(self: object, *args: object, **kwargs: object) -> object:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(mlflow.MlflowClient, "search_experiments", full)
    with pytest.raises((TrackingError, OSError)):
        open_client(uri)
    assert not (tmp_path / "m.db").exists()
    assert not list(tmp_path.glob(".m.db.*"))
    monkeypatch.setattr(mlflow.MlflowClient, "search_experiments", real)
    client = open_client(uri)  # space freed: the store is made whole
    assert [e.name for e in client.search_experiments()] == ["Default"]


# --- weak 9: a bad bench file names the reason, not the whole document -----------------------


def test_a_bench_file_missing_its_sections_names_them_without_a_dump(tmp_path: Path) -> None:
    from algorithms.errors import ConfigError
    from algorithms.hardware.bench import read_bench

    padding = "x" * 800
    (tmp_path / "b.yaml").write_text(f"driver: ascii\nresource: {padding}\n")
    with pytest.raises(ConfigError) as info:
        read_bench(tmp_path / "b.yaml")
    message = str(info.value)
    assert "piezo: missing (a required field)" in message
    assert padding not in message and len(message) < 400
