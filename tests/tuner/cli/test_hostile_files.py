"""Hostile files and values for the newer commands: each is one line and exit 2, nothing written.

Regime files (``--regime FILE.yaml`` of benchmark, tune, align, wafer, emulate),
physics files, robust_fit configs, bench files (``align --bench``, ``calibrate
--bench``), calibration traces (``calibrate --from-trace``), scan files in
dBm, um and matrix form (``scans show``, ``scans convert``, ``align --scan``),
and the options of ``calibrate``, ``emulate`` (``--motion-latency``, ``--piezo
gcs``) and ``export``. ``bench/hostile_sweep.py`` runs these cases too and counts them.
Each command is bounded (one scan, one trial, two dies, an emulator that stops
after half a second) so that a value wrongly accepted ends quickly and shows up
as a failure here, not as a hang.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from algorithms import make_aligner
from algorithms.config import dump_config
from tuner.cli.main import main
from tuner.sim.scans import bundled_scans_dir

GOOD_REGIME = ("schema_version: 1\nname: my-prober\nslew_v_per_s: 800.0\nsettle_s: 0.02\n"
               "hysteresis: reset\n")
BOMB = "\n".join(['a: &a ["x","x","x","x","x","x","x","x","x"]'] + [
    f"{n}: &{n} [{','.join([f'*{p}'] * 9)}]" for p, n in zip("abcdefgh", "bcdefghi")]) + "\n"
DEEP = "a: " + "[" * 20000 + "]" * 20000 + "\n"
HUGE = "# padding\n" * 120_000  # 1.2 MB of comments: over the 1 MB cap
BINARY = bytes(range(128, 256)) * 4
TAG = "!!python/object/apply:os.system ['echo pwned > pwned.txt']\n"

#: name -> contents of the hostile files every YAML-reading option is given.
YAML_FILES: dict[str, str | bytes] = {
    "bin": BINARY, "bomb": BOMB, "deep": DEEP, "huge": HUGE, "tag": TAG, "list": "- 1\n- 2\n",
    "empty": "", "intkey": "1: 2\n", "invalid": "name: [unclosed\n",
    "utf16": GOOD_REGIME.encode("utf-16"), "nul": "name: a\x00b\n",
}
#: Regime files: the hostile YAML files plus bad values of each field.
REGIME_FILES: dict[str, str | bytes] = {
    **YAML_FILES,
    "nan": GOOD_REGIME.replace("800.0", ".nan"), "inf": GOOD_REGIME.replace("800.0", ".inf"),
    "big": GOOD_REGIME.replace("800.0", "1e400"), "negsettle": GOOD_REGIME.replace("0.02", "-1"),
    "strslew": GOOD_REGIME.replace("800.0", "fast"), "zero": GOOD_REGIME.replace("800.0", "0"),
    "unknown": GOOD_REGIME + "colour: blue\n", "schema": GOOD_REGIME.replace(": 1\n", ": 7\n", 1),
    "builtin": GOOD_REGIME.replace("my-prober", "HS-H"),
    "au0": GOOD_REGIME + "seconds_per_au: 0\n",
    "margin": GOOD_REGIME.replace("reset", "approach") + "margin_v: -3\n",
    "hyst": GOOD_REGIME.replace("reset", "sometimes"),
}
PHYSICS_FILES: dict[str, str | bytes] = {
    **YAML_FILES, "nan": "creep_gamma: .nan\n", "inf": "drift_um_per_min: .inf\n",
    "unknown": "colour: blue\n", "neg": "creep_gamma: -1\n",
}
#: benchmark/wafer --config files for robust_fit (``{aligner: {param: value}}``).
ROBUST_CONFIGS: dict[str, str | bytes] = {
    **YAML_FILES,
    "nan": "robust_fit:\n  light_ratio: .nan\n", "inf": "robust_fit:\n  envelope_tol_v: .inf\n",
    "neg": "robust_fit:\n  confirm_radius_v: -2\n",
    "str": "robust_fit:\n  solver_radius_v: '3'\n",
    "unknown": "robust_fit:\n  warp_drive: 9\n", "phase": "robust_fit:\n  local_phase: magic\n",
    "steps": "robust_fit:\n  rung_solver_steps: 1.5\n", "notmap": "robust_fit: 7\n",
}
BENCH_OK = (Path(__file__).resolve().parents[3] / "docs" / "benches" / "emulator.yaml").read_text()
BENCH_FILES: dict[str, str | bytes] = {
    **YAML_FILES,
    "nosections": "schema_version: 1\nname: x\n",
    "nanmax": BENCH_OK.replace("controller_max_v: 150.0", "controller_max_v: .nan"),
    "hardover": BENCH_OK.replace("hard_limit_v: 120.0", "hard_limit_v: 500.0"),
    "timeout": BENCH_OK.replace("timeout_ms: 1000", "timeout_ms: -1", 1),
    "unreachable": BENCH_OK.replace("5025", "9"),
    "axis": BENCH_OK.replace("max_v: 120.0}", "max_v: 900.0}", 1),
    "lib": BENCH_OK.replace('"@py"', '"/nonexistent/libvisa.so"'),
}
TRACE_FILES: dict[str, str | bytes] = {
    "bin": BINARY, "empty": "", "notjson": "hello\n", "deep": "[" * 100_000 + "\n",
    "nan": '{"from_v": [0, 0], "to_v": [1, 1], "latency_s": NaN}\n' * 20,
    "neg": '{"from_v": [0, 0], "to_v": [1, 1], "latency_s": -1}\n' * 20,
    "one": '{"from_v": [0, 0], "to_v": [10, 0], "latency_s": 0.03}\n',
    "list": "[1, 2]\n", "keys": '{"a": 1}\n', "infpos": '{"from_v": [0, Infinity], '
    '"to_v": [1, 1], "latency_s": 0.1}\n', "same": '{"from_v": [5, 5], "to_v": [5, 5], '
    '"latency_s": 0.02}\n' * 20, "huge": '{"from_v": [0, 0], "to_v": [1, 1], "latency_s": 0.1}\n'
    * 40_000,
}
#: A trace that calibrates (60 moves of several lengths under 800 V/s and 20 ms).
GOOD_TRACE = "".join(
    f'{{"from_v": [60, 60], "to_v": [{60 + d}, 60], "latency_s": {d / 800 + 0.02}}}\n'
    for d in (2, 4, 8, 16, 32, 48) * 10)
SCAN_FILES: dict[str, str] = {
    "dbm_inf": "x,y,power_dbm\n0,0,inf\n4,0,-20\n",
    "dbm_nan": "x,y,power_dbm\n0,0,nan\n4,0,-20\n",
    "dbm_hot": "x,y,power_dbm\n0,0,45\n4,0,-20\n",
    "um_out": "x_um,y_um,power_mw\n0,0,0.001\n40,0,0.002\n",
    "um_mix": "x_um,y_v,power\n0,0,1e-6\n4,0,1e-6\n",
    "mw_neg": "x,y,power_mw\n0,0,-1\n4,0,0.001\n",
    "unit": "x,y,power_nw\n0,0,1\n4,0,1\n",
    "matrix_ragged": "y\\x,0,4,8\n0,1e-6,1e-6,1e-6\n4,1e-6,1e-6\n",
    "matrix_nan": "y\\x,0,4\n0,1e-6,nan\n4,1e-6,1e-6\n",
    "matrix_dup": "y\\x,0,0\n0,1e-6,1e-6\n4,1e-6,1e-6\n",
    "empty": "", "header": "x,y,power\n", "dup": "x,y,power\n0,0,1e-6\n0,0,2e-6\n",
    "longline": "x,y,power\n0,0," + "9" * 3_000_000 + "\n", "bin": BINARY.decode("latin-1"),
}


def _write(root: Path, name: str, content: str | bytes) -> None:
    if isinstance(content, bytes):
        (root / name).write_bytes(content)
    else:
        (root / name).write_text(content, encoding="utf-8" if name.endswith(".yaml") else
                                 "latin-1")


def _all_files() -> dict[str, str | bytes]:
    """Relative path -> contents of every hostile file a case may point at."""
    files: dict[str, str | bytes] = {}
    for prefix, group in (("r", REGIME_FILES), ("p", PHYSICS_FILES), ("c", ROBUST_CONFIGS),
                          ("b", BENCH_FILES)):
        files.update({f"{prefix}_{name}.yaml": content for name, content in group.items()})
    files.update({f"t_{name}.jsonl": content for name, content in TRACE_FILES.items()})
    files.update({f"s_{name}/scan.csv": content for name, content in SCAN_FILES.items()})
    return files


FILES = _all_files()


def _prepare(root: Path, argv: list[str]) -> None:
    """The files ``argv`` points at, in ``root`` (the working folder), and the common ones."""
    (root / "one").mkdir()
    (root / "one" / "scan_01.csv").write_bytes((bundled_scans_dir() / "scan_01.csv").read_bytes())
    params = make_aligner("fix_grad", {}).params.model_dump(mode="json")
    (root / "good.yaml").write_text(dump_config("fix_grad", params, "HS-H", {}))
    (root / "taken.txt").write_text("keep\n")
    (root / "adir.yaml").mkdir()
    (root / "t_good.jsonl").write_text(GOOD_TRACE)
    named = " ".join(argv)
    for relative, content in FILES.items():
        folder = relative.split("/")[0]
        if relative in named or (folder != relative and folder in argv):
            (root / relative).parent.mkdir(exist_ok=True)
            _write(root, relative, content)


BENCHMARK = ["benchmark", "--algorithms", "fix_grad", "--scans", "one", "--seeds", "1",
             "--jobs", "1", "--no-tracking", "--quiet", "--out", "B"]
TUNE = ["tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--trials", "1", "--scans", "one",
        "--holdout", "0", "--compute", "fixed", "--storage", "sqlite:///o.db", "--no-tracking",
        "--quiet"]
ALIGN = ["align", "--config", "good.yaml", "--scenario", "scan_01_x060_y060"]
WAFER = ["wafer", "--algorithm", "peak_fit", "--dies", "2", "--no-tracking", "--quiet",
         "--out", "W"]
EMULATE = ["emulate", "--scenario", "scan_01_x060_y060", "--port", "0", "--duration-s", "0.5"]


def _regime_cases() -> list[tuple[str, list[str], str]]:
    cases = []
    names = [*REGIME_FILES, "missing", "adir"]
    for name in names:
        path = "adir.yaml" if name == "adir" else f"r_{name}.yaml"
        for command, argv in (
            ("benchmark", [*BENCHMARK, "--regimes", path]),
            ("tune", [*TUNE[:4], path, *TUNE[5:]]),
            ("align", [*ALIGN, "--regime", path]),
            ("wafer", [*WAFER, "--regime", path]),
            ("emulate", [*EMULATE, "--physics", "realistic", "--regime", path]),
        ):
            cases.append((f"regime-{name}-{command}", argv, path))
    return cases


def _physics_cases() -> list[tuple[str, list[str], str]]:
    cases = []
    for name in PHYSICS_FILES:
        path = f"p_{name}.yaml"
        for command, argv in (("benchmark", BENCHMARK), ("tune", TUNE), ("align", ALIGN),
                              ("wafer", WAFER), ("emulate", EMULATE)):
            cases.append((f"physics-{name}-{command}", [*argv, "--physics", path], path))
    return cases


def _config_cases() -> list[tuple[str, list[str], str]]:
    cases = []
    for name in ROBUST_CONFIGS:
        path = f"c_{name}.yaml"
        needle = path if name in (*YAML_FILES, "notmap") else "robust_fit"  # a value: the aligner
        cases.append((f"robust-{name}-benchmark",
                      [*BENCHMARK[:2], "robust_fit", *BENCHMARK[3:], "--config", path],
                      "got robust_fit: int" if name == "notmap" else needle))
        cases.append((f"robust-{name}-wafer",
                      ["wafer", "--algorithm", "robust_fit", *WAFER[3:], "--config", path],
                      needle))
        if name in YAML_FILES:
            cases.append((f"robust-{name}-align", ["align", "--config", path, *ALIGN[3:]], path))
    return cases


def _bench_cases() -> list[tuple[str, list[str], str]]:
    cases = []
    for name in BENCH_FILES:
        path = f"b_{name}.yaml"
        live = name in ("unreachable", "lib")  # a sound file: the instrument is what fails
        needle = "" if live else path
        cases.append((f"bench-{name}-align", ["align", "--config", "good.yaml", "--bench", path],
                      needle))
        if not live:  # --dry-run opens no instrument: those two rightly work
            cases.append((f"bench-{name}-align-dry-run",
                          ["align", "--config", "good.yaml", "--bench", path, "--dry-run"], path))
        cases.append((f"bench-{name}-calibrate",
                      ["calibrate", "--bench", path, "--out", "cal.yaml"], needle))
    return cases


def _trace_cases() -> list[tuple[str, list[str], str]]:
    unreadable = ("bin", "notjson", "deep", "list", "keys", "infpos")  # named by file and line
    cases = [(f"trace-{name}", ["calibrate", "--from-trace", f"t_{name}.jsonl", "--out",
                                "cal.yaml"], f"t_{name}.jsonl" if name in unreadable else "moves"
              if name in ("empty", "one", "same", "huge") else "latency")
             for name in TRACE_FILES]
    cases.append(("trace-missing", ["calibrate", "--from-trace", "nowhere.jsonl", "--out",
                                    "cal.yaml"], "nowhere.jsonl"))
    return cases


def _scan_cases() -> list[tuple[str, list[str], str]]:
    cases = []
    for name in SCAN_FILES:
        path = f"s_{name}/scan.csv"
        cases.append((f"scan-{name}-show", ["scans", "show", path], path))
        cases.append((f"scan-{name}-convert", ["scans", "convert", path, "--out", "c.csv"], path))
        cases.append((f"scan-{name}-align", ["align", "--config", "good.yaml", "--scan", path],
                      path))
        cases.append((f"scan-{name}-scenarios", ["scenarios", "--scans", f"s_{name}"],
                      f"s_{name}"))
    return cases


CALIBRATE = ["calibrate", "--from-trace", "t_good.jsonl", "--out", "cal.yaml"]
OPTION_CASES: list[tuple[str, list[str], str]] = [
    ("calibrate-out-txt", [*CALIBRATE[:4], "cal.txt"], "cal.txt"),
    ("calibrate-out-dir", [*CALIBRATE[:4], "adir.yaml"], "adir.yaml"),
    ("calibrate-out-missing-folder", [*CALIBRATE[:4], "nowhere/cal.yaml"], "nowhere"),
    ("calibrate-plot-txt", [*CALIBRATE, "--plot", "p.txt"], "p.txt"),
    ("calibrate-name-builtin", [*CALIBRATE, "--name", "HS-H"], "HS-H"),
    ("calibrate-name-blank", [*CALIBRATE, "--name", " "], "name"),
    ("calibrate-lengths-zero", [*CALIBRATE, "--lengths", "0"], "--lengths"),
    ("calibrate-repeats-zero", [*CALIBRATE, "--repeats", "0"], "--repeats"),
    ("calibrate-margin-nan", [*CALIBRATE, "--hysteresis", "approach", "--margin-v", "nan"],
     "--margin-v"),
    ("calibrate-au-zero", [*CALIBRATE, "--seconds-per-au", "0"], "--seconds-per-au"),
    ("calibrate-au-inf", [*CALIBRATE, "--seconds-per-au", "inf"], "--seconds-per-au"),
    ("calibrate-au-nan", [*CALIBRATE, "--seconds-per-au", "nan"], "--seconds-per-au"),
    ("calibrate-both-sources", [*CALIBRATE, "--bench", "b_unreachable.yaml"], "--bench"),
    ("calibrate-seed-negative", [*CALIBRATE, "--seed=-1"], "--seed"),
    ("emulate-latency-abc", [*EMULATE, "--motion-latency", "abc"], "--motion-latency"),
    ("emulate-latency-one", [*EMULATE, "--motion-latency", "800"], "--motion-latency"),
    ("emulate-latency-negative", [*EMULATE, "--motion-latency", "-800,0.02"],
     "--motion-latency"),
    ("emulate-latency-zero-slew", [*EMULATE, "--motion-latency", "0,0.02"], "--motion-latency"),
    ("emulate-latency-nan", [*EMULATE, "--motion-latency", "nan,0.02"], "--motion-latency"),
    ("emulate-latency-inf-settle", [*EMULATE, "--motion-latency", "800,inf"],
     "--motion-latency"),
    ("emulate-latency-three", [*EMULATE, "--motion-latency", "800,0.02,1"],
     "--motion-latency"),
    ("emulate-piezo-bogus", [*EMULATE, "--piezo", "scpi"], "--piezo"),
    ("emulate-gcs-fault-kind", [*EMULATE, "--piezo", "gcs", "--gcs-fault", "melt:1"],
     "--gcs-fault"),
    ("emulate-gcs-fault-count", [*EMULATE, "--piezo", "gcs", "--gcs-fault", "stuck:-1"],
     "--gcs-fault"),
    ("emulate-gcs-fault-text", [*EMULATE, "--piezo", "gcs", "--gcs-fault", "stuck:abc"],
     "--gcs-fault"),
    ("emulate-gcs-fault-ascii", [*EMULATE, "--gcs-fault", "stuck:1"], "--gcs-fault"),
    ("emulate-gcs-servo-ascii", [*EMULATE, "--gcs-servo-on"], "--gcs-servo-on"),
    ("emulate-duration-negative", [*EMULATE[:-1], "-1"], "--duration-s"),
    ("emulate-duration-nan", [*EMULATE[:-1], "nan"], "--duration-s"),
    ("emulate-noise-nan", [*EMULATE, "--noise-relative", "nan"], "--noise-relative"),
    ("emulate-noise-negative", [*EMULATE, "--noise-relative", "-0.1"], "--noise-relative"),
    ("emulate-max-v-inf", [*EMULATE, "--controller-max-v", "inf"], "--controller-max-v"),
    ("emulate-max-v-zero", [*EMULATE, "--controller-max-v", "0"], "--controller-max-v"),
    ("emulate-fault-bogus", [*EMULATE, "--fault", "explode:1"], "--fault"),
    ("emulate-fault-delay-nan", [*EMULATE, "--fault", "delay:nan"], "--fault"),
    ("emulate-unknown-scenario", [*EMULATE[:2], "scan_99_x000_y000", *EMULATE[3:]],
     "scan_99"),
    ("emulate-host-bogus", [*EMULATE, "--host", "999.1.1.1"], "999.1.1.1"),
    ("export-missing-storage-all", ["export", "--all", "--storage", "sqlite:///missing.db",
                                    "--out", "E"], "missing.db"),
    ("export-against-missing", ["export", "--study-name", "s", "--storage",
                                "sqlite:///missing.db", "--against", "nowhere.yaml"],
     "missing.db"),
    ("export-against-binary", ["export", "--study-name", "s", "--storage", "sqlite:///o.db",
                               "--against", "r_bin.yaml"], ""),
    ("export-require-bogus", ["export", "--study-name", "s", "--require", "magic"],
     "--require"),
    ("export-trial-text", ["export", "--study-name", "s", "--trial", "first"], "--trial"),
    ("export-journal-dir", ["export", "--study-name", "s", "--storage", "journal:adir.yaml"],
     "adir.yaml"),
    ("export-storage-binary", ["export", "--study-name", "s", "--storage", "sqlite:///r_bin.yaml"],
     "r_bin.yaml"),
    ("export-journal-binary", ["export", "--study-name", "s", "--storage", "journal:r_bin.yaml"],
     "r_bin.yaml"),
    ("export-out-missing-folder", ["export", "--all", "--storage", "sqlite:///missing.db",
                                   "--out", "taken.txt/x"], ""),
]

CASES = [*_regime_cases(), *_physics_cases(), *_config_cases(), *_bench_cases(),
         *_trace_cases(), *_scan_cases(), *OPTION_CASES]


def _files(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            if p.is_file() else "" for p in sorted(root.rglob("*"))}


def run_case(root: Path, argv: list[str]) -> tuple[int | None, str]:
    """Run one case in ``root`` (the working folder); (exit code, stderr)."""
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exit_:
            code = exit_.code  # type: ignore[assignment]
    return code, err.getvalue()


@pytest.mark.parametrize(("argv", "needle"), [pytest.param(a, n, id=i) for i, a, n in CASES])
def test_hostile_file_is_one_line_exit_2_and_writes_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        tmp_path_factory: pytest.TempPathFactory, argv: list[str], needle: str) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("ALIGNTUNE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "surfaces"))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    _prepare(tmp_path, argv)
    before = _files(tmp_path)
    code, err = run_case(tmp_path, list(argv))
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("aligntune: error: "), err
    assert "Traceback" not in err and needle in err, err
    assert _files(tmp_path) == before


def test_ctrl_c_while_starting_up_is_one_line_and_exit_130(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """The sweep's SIGINT came during the imports once: a KeyboardInterrupt traceback.

    The libraries now load inside ``main()`` (only the standard library at the top
    of ``tuner.cli.main``), where a Ctrl-C is caught; here the import is interrupted.
    """
    import subprocess
    import sys

    import tuner.cli.main as cli

    def interrupted() -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "build_parser", interrupted)
    assert cli.main(["regimes"]) == 130
    assert capsys.readouterr().err.splitlines() == ["aligntune: interrupted"]
    light = subprocess.run([sys.executable, "-c", "import sys, tuner.cli.main; "
                            "print('algorithms' in sys.modules, 'optuna' in sys.modules)"],
                           capture_output=True, text=True, check=True)
    assert light.stdout.split() == ["False", "False"]  # nothing heavy before main()
