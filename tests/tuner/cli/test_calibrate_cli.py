"""``aligntune calibrate`` (from a trace, and on the emulator), its regime file in use."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from algorithms.motion import MotionModel
from tuner.cli.main import main
from tuner.eval.motion_fit import calibration_pattern
from tuner.eval.regimes import get_regime


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _trace(path: Path, model: MotionModel, noise_s: float = 3e-4) -> Path:
    moves = calibration_pattern((0.0, 120.0), (0.0, 120.0), (0.0, 0.0), 6, 2)
    latency_s = model.move_times_s(np.array(moves), (0.0, 0.0))
    latency_s += np.random.default_rng(7).normal(0.0, noise_s, len(moves))
    before, lines = [0.0, 0.0], []
    for move, t in zip(moves, latency_s):
        lines.append(json.dumps({"from_v": before, "to_v": list(move), "latency_s": t}))
        before = list(move)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def test_from_trace_writes_a_regime_file_that_align_runs_under(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    trace = _trace(tmp_path / "trace.jsonl", MotionModel(800.0, 0.02, "reset"))
    out_path, plot = tmp_path / "mine.yaml", tmp_path / "fit.png"
    code, out, _ = _run(capsys, "calibrate", "--from-trace", str(trace), "--out", str(out_path),
                        "--name", "lab-3", "--plot", str(plot))
    assert code == 0 and "slew_v_per_s" in out and "hysteresis reset" in out
    assert plot.stat().st_size > 0
    regime = get_regime(str(out_path))
    assert regime.name == "lab-3" and regime.hysteresis == "reset"
    assert regime.slew_v_per_s == pytest.approx(800.0, rel=0.01)
    assert regime.settle_s == pytest.approx(0.02, abs=3e-4)
    data = yaml.safe_load(out_path.read_text(encoding="utf-8"))
    low, high = data["calibration"]["slew_ci95_v_per_s"]
    assert low < regime.slew_v_per_s < high and "from trace" in data["source"]

    from algorithms.config import write_config
    from tuner.eval.regimes import REGIMES

    config = write_config(tmp_path / "c.yaml", "fix_grad", None, "HS-H",
                          {"regime_constants": REGIMES["HS-H"].constants()})
    code, out, err = _run(capsys, "align", "--config", str(config), "--scenario",
                          "scan_01_x060_y060", "--regime", str(out_path))
    summary = json.loads(out)
    assert code == 0 and summary["regime"] == "lab-3"
    assert "warning: the config was tuned under regime 'HS-H'" in err and "lab-3" in err


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--name", "HS-H"], "name='HS-H'"),
        (["--name", "a b"], "name='a b'"),
        (["--hysteresis", "approach"], "--margin-v"),
        (["--margin-v", "3"], "--margin-v 3"),
        (["--plot", "fit.svg"], "fit.svg"),
    ],
)
def test_bad_arguments_are_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, argv: list[str], named: str
) -> None:
    trace = _trace(tmp_path / "trace.jsonl", MotionModel(800.0, 0.02))
    code, _, err = _run(capsys, "calibrate", "--from-trace", str(trace),
                        "--out", str(tmp_path / "r.yaml"), *argv)
    assert code == 2 and named in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r.yaml").exists()


def test_bad_trace_lines_are_named(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    trace = tmp_path / "t.jsonl"
    trace.write_text('{"from_v": [0, 0], "to_v": [1, 1], "latency_s": 0.1}\nnot json\n',
                     encoding="utf-8")
    code, _, err = _run(capsys, "calibrate", "--from-trace", str(trace), "--out",
                        str(tmp_path / "r.yaml"))
    assert code == 2 and "line 2" in err
    trace.write_text('{"from_v": [0, 0], "to_v": [1, 1], "latency_s": 0.1}\n', encoding="utf-8")
    code, _, err = _run(capsys, "calibrate", "--from-trace", str(trace), "--out",
                        str(tmp_path / "r.yaml"))
    assert code == 2 and "1 timed moves; expected at least 6" in err


@pytest.mark.slow
def test_calibrate_on_the_emulator_returns_the_stage_to_its_start(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    pytest.importorskip("pyvisa")
    from tuner.sim.emulator import CardEmulator
    from tuner.sim.scenarios import get_scenario

    bench = yaml.safe_load((Path(__file__).parents[3] / "docs" / "benches" /
                            "emulator.yaml").read_text(encoding="utf-8"))
    latency = MotionModel(2000.0, 0.02)
    with CardEmulator(get_scenario("scan_01_x060_y060"), motion_latency=latency) as emulator:
        for role in ("piezo", "meter"):
            bench[role]["resource"] = emulator.resource
        bench_path = tmp_path / "bench.yaml"
        bench_path.write_text(yaml.safe_dump(bench), encoding="utf-8")
        code, _out, _ = _run(capsys, "calibrate", "--bench", str(bench_path), "--out",
                            str(tmp_path / "r.yaml"), "--lengths", "3", "--repeats", "1")
        moves = [line for line in emulator.log if line.lower().startswith("xvoltage=")]
        assert emulator.position_v == (0.0, 0.0)  # back where it started
    assert code == 0 and len(moves) == 4 * 4 * 1 + 3
    regime = get_regime(str(tmp_path / "r.yaml"))
    # Loose: the machine's own scheduling adds to every latency.
    assert regime.slew_v_per_s == pytest.approx(2000.0, rel=0.25)
    assert regime.settle_s == pytest.approx(0.02, abs=0.01)
