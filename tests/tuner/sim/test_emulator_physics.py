"""The card emulator with piezo physics: the emulated controller's strategy moves the flexure."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path
from typing import Any

import pytest
import yaml

from algorithms.config import write_config
from tuner.cli.main import main
from tuner.eval.regimes import get_regime
from tuner.sim.emulator import CardEmulator
from tuner.sim.scenarios import get_scenario

ROOT = Path(__file__).resolve().parents[3]
SCENARIO = "scan_01_x060_y060"


def run_cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


def bench_file(folder: Path, emulator: CardEmulator) -> Path:
    data = yaml.safe_load((ROOT / "docs/benches/emulator.yaml").read_text())
    for role in ("piezo", "meter"):
        data[role]["resource"] = emulator.resource
        data[role]["timeout_ms"] = 1000
    path = folder / "bench.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def scenario() -> Any:
    return get_scenario(SCENARIO)


def _run_on_emulator(scenario: Any, tmp_path: Path, **physics: Any) -> tuple[dict, Any, Any]:
    config = write_config(tmp_path / "fix_grad.yaml", "fix_grad", regime="HS-A")
    with CardEmulator(scenario, **physics) as emulator:
        code, out, err = run_cli("align", "--config", str(config),
                                 "--bench", str(bench_file(tmp_path, emulator)))
        assert code == 0, err
        return json.loads(out), emulator.position_v, emulator.stage.actual_position_v


def test_the_ideal_emulator_lands_where_it_is_told(scenario: Any, tmp_path: Path) -> None:
    summary, commanded, actual = _run_on_emulator(scenario, tmp_path)
    assert commanded == actual == (summary["final_x"], summary["final_y"])


def test_a_realistic_emulator_leaves_the_flexure_off_the_setpoint(
    scenario: Any, tmp_path: Path
) -> None:
    summary, commanded, actual = _run_on_emulator(
        scenario, tmp_path, physics="realistic", motion=get_regime("HS-A@12").motion)
    assert commanded == (summary["final_x"], summary["final_y"])  # the client sees setpoints
    assert max(abs(a - c) for a, c in zip(actual, commanded)) > 0.5  # 12 V approach: volts off


def test_emu_act_answers_the_actual_position(scenario: Any) -> None:
    emulator = CardEmulator(scenario, physics="realistic", motion=get_regime("HS-H").motion)
    emulator._respond("xvoltage=80")
    emulator._respond("xvoltage=40")  # lowers: reset to 0 V, then up the rising branch
    x_v, y_v = (float(v) for v in emulator._respond("EMU:ACT?").split(","))
    assert (x_v, y_v) == emulator.stage.actual_position_v
    assert emulator._respond("EMU:POS?") == "40.0,0.0"
    assert x_v != 40.0 and abs(x_v - 40.0) < 1.0  # creep + model error, not hysteresis


def test_emulate_command_takes_physics_and_regime() -> None:
    code, out, err = run_cli("emulate", "--scenario", SCENARIO, "--port", "0",
                             "--duration-s", "0", "--physics", "realistic", "--regime", "HS-A@24")
    assert code == 0, err
    assert "physics: realistic (HS-A@24)" in out
    code, out, err = run_cli("emulate", "--scenario", SCENARIO, "--port", "0",
                             "--duration-s", "0", "--regime", "HS-X")
    assert code == 2 and out == "" and err.count("\n") == 1 and "unknown regime 'HS-X'" in err


def test_align_bench_refuses_physics(scenario: Any, tmp_path: Path) -> None:
    config = write_config(tmp_path / "c.yaml", "fix_grad")
    code, out, err = run_cli("align", "--config", str(config), "--bench",
                             str(ROOT / "docs/benches/emulator.yaml"), "--physics", "realistic")
    assert code == 2 and out == "" and "--physics needs a simulated scenario" in err
