"""The card emulator end to end: aligner -> VisaStage -> pyvisa-py -> TCP -> emulator -> card.

Each test starts an in-process emulator on a free loopback port and runs the
real ``aligntune align --bench`` entry point against it.
"""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Callable
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path
from typing import Any

import pytest
import yaml

from algorithms.config import write_config
from tuner.cli.main import main
from tuner.sim.emulator import CardEmulator, Fault
from tuner.sim.scenarios import get_scenario

ROOT = Path(__file__).resolve().parents[3]
SCENARIO = "scan_01_x060_y060"


@pytest.fixture(scope="module")
def scenario() -> Any:
    return get_scenario(SCENARIO)


@pytest.fixture(scope="module")
def config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An exported fix_grad config (paper defaults)."""
    path = tmp_path_factory.mktemp("config") / "fix_grad-HS-H.yaml"
    return write_config(path, "fix_grad", regime="HS-H", provenance={"study": "test"})


def bench_file(folder: Path, emulator: CardEmulator, **changes: Any) -> Path:
    """The shipped emulator bench, pointed at ``emulator``'s port, with ``changes``."""
    data = yaml.safe_load((ROOT / "docs/benches/emulator.yaml").read_text())
    for role in ("piezo", "meter"):
        data[role]["resource"] = emulator.resource
        data[role]["timeout_ms"] = 300
        data[role].update(changes.get(role, {}))
    if "axes" in changes:
        data["axes"] = changes["axes"]
    path = folder / "bench.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def run_cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


def test_bench_run_matches_the_simulated_run(
    scenario: Any, config: Path, tmp_path: Path
) -> None:
    code, out, err = run_cli("align", "--config", str(config), "--scenario", SCENARIO)
    assert code == 0, err
    simulated = json.loads(out)
    with CardEmulator(scenario) as emulator:
        code, out, err = run_cli("align", "--config", str(config),
                                 "--bench", str(bench_file(tmp_path, emulator)))
        assert code == 0, err
        on_bench = json.loads(out)
        assert emulator.position_v == (on_bench["final_x"], on_bench["final_y"])
    for key in ("final_x", "final_y", "steps", "measured_power_w", "final_power_w"):
        assert on_bench[key] == simulated[key], key
    assert on_bench["algorithm"] == "fix_grad" and on_bench["error"] is None
    latency = on_bench["latency"]
    assert latency["move"]["n"] == simulated["steps"] + 1  # every sample plus the final move
    assert latency["measure"]["n"] == simulated["steps"]
    assert on_bench["instruments"]["meter"] == f"aligntune,card-emulator,{SCENARIO},1"


#: fault -> (message fragment, the stage position the emulator is left at).
#: fix_grad's seed sweep visits x = 0, 80, 100, 20, ... V at y = 60 V (the paper's set
#: order); reply 1 of ``xvoltage?`` is the start readback, so reply 5 belongs to move 4
#: (20, 60) and the last good position is move 3 (100, 60); power reading 3 is taken at
#: move 3.
FAULTS = {
    "garble:5:xvoltage?": ("command 'xvoltage?' got answer '?#%garbled%#?': expected a "
                           "voltage in brackets", (100.0, 60.0)),
    "drop:5:yvoltage?": ("command 'yvoltage?' got no answer: timed out after 300 ms",
                         (100.0, 60.0)),
    "close:5:xvoltage?": ("command 'xvoltage?' got no answer: timed out after 300 ms",
                          (100.0, 60.0)),
    "garble:3:MEAS:POW?": ("command 'MEAS:POW?' got answer '?#%garbled%#?': expected a "
                           "number (power)", (100.0, 60.0)),
    "drop:3:MEAS:POW?": ("command 'MEAS:POW?' got no answer: timed out", (100.0, 60.0)),
    "delay:1:MEAS:POW?": ("command 'MEAS:POW?' got no answer: timed out", (0.0, 60.0)),
}


@pytest.mark.parametrize("spec", list(FAULTS))
def test_each_fault_gives_one_line_exit_2_and_the_last_good_position(
    scenario: Any, config: Path, tmp_path: Path, spec: str
) -> None:
    fragment, left_v = FAULTS[spec]
    with CardEmulator(scenario, faults=(Fault.parse(spec),)) as emulator:
        code, out, err = run_cli("align", "--config", str(config),
                                 "--bench", str(bench_file(tmp_path, emulator)))
        position_v = emulator.position_v
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("aligntune: error: ")
    assert fragment in err
    assert position_v == left_v
    if "voltage?" in spec:  # a move fault: the last good position was written back
        assert "stage returned to the last good position (100.000, 60.000) V" in err


def test_a_retry_recovers_a_dropped_reply(scenario: Any, config: Path, tmp_path: Path) -> None:
    with CardEmulator(scenario) as emulator:
        code, out, _ = run_cli("align", "--config", str(config),
                               "--bench", str(bench_file(tmp_path, emulator)))
        clean = json.loads(out)
    with CardEmulator(scenario, faults=(Fault.parse("drop:5:xvoltage?"),)) as emulator:
        bench = bench_file(tmp_path, emulator, piezo={"retries": 1})
        code, out, err = run_cli("align", "--config", str(config), "--bench", str(bench))
    assert code == 0, err
    retried = json.loads(out)
    assert retried["retried_queries"] == 1
    for key in ("final_x", "final_y", "steps", "final_power_w"):
        assert retried[key] == clean[key]


def test_a_config_beyond_the_bench_limit_is_refused_before_any_command(
    scenario: Any, config: Path, tmp_path: Path
) -> None:
    axes = {"x": {"channel": "x", "max_v": 100.0}, "y": {"channel": "y", "max_v": 100.0}}
    with CardEmulator(scenario) as emulator:
        bench = bench_file(tmp_path, emulator, axes=axes)
        code, out, err = run_cli("align", "--config", str(config), "--bench", str(bench))
        assert emulator.log == []  # not even a connection's first command
    assert code == 2 and out == ""
    # fix_grad's seed sweeps x over {0, 20, ..., 120} V at y = 60 V in the paper's set order
    # (0, 80, 100, 20, 40, 120, 60): move 6 is x = 120 V.
    assert err == ("aligntune: error: planned move 6 x=120 V is outside the bench limits "
                   "0-100 V of axis x; refused before any move (the config was tuned for "
                   "a wider range)\n")


def test_dry_run_prints_the_plan_and_moves_nothing(
    scenario: Any, config: Path, tmp_path: Path
) -> None:
    with CardEmulator(scenario) as emulator:
        code, out, err = run_cli("align", "--config", str(config), "--dry-run",
                                 "--bench", str(bench_file(tmp_path, emulator)))
        assert emulator.log == []
    assert code == 0, err
    plan = json.loads(out)
    assert plan["dry_run"] is True and plan["within_limits"] is True
    assert plan["planned_first_moves_v"] == [
        [x, 60.0] for x in (0.0, 80.0, 100.0, 20.0, 40.0, 120.0, 60.0)]
    assert plan["bounds_v"] == [0.0, 120.0]


def test_dry_run_reports_a_plan_beyond_the_bench_limit_and_moves_nothing(
    scenario: Any, config: Path, tmp_path: Path
) -> None:
    axes = {"x": {"channel": "x", "max_v": 100.0}, "y": {"channel": "y", "max_v": 100.0}}
    with CardEmulator(scenario) as emulator:
        bench = bench_file(tmp_path, emulator, axes=axes)
        code, out, err = run_cli("align", "--config", str(config), "--dry-run",
                                 "--bench", str(bench))
        assert emulator.log == []
    assert code == 0, err
    plan = json.loads(out)
    assert plan["within_limits"] is False  # move 7 is x = 120 V, the bench stops at 100 V


@pytest.mark.parametrize("argv, expected", [
    (["emulate", "--scenario", SCENARIO, "--fault", "explode:1"], "unknown kind 'explode'"),
    (["emulate", "--scenario", SCENARIO, "--fault", "drop:0"], "expected an integer >= 1"),
    (["align", "--config", "c.yaml", "--scenario", SCENARIO, "--dry-run"],
     "--dry-run plans a bench run; expected it with --bench"),
])
def test_bad_command_lines_give_one_line(argv: list[str], expected: str, config: Path) -> None:
    argv = [str(config) if a == "c.yaml" else a for a in argv]
    code, _, err = run_cli(*argv)
    assert code == 2 and err.count("\n") == 1 and expected in err


def _ask(port: int, command: str) -> str:
    with socket.create_connection(("127.0.0.1", port), timeout=5.0) as sock:
        sock.sendall(command.encode() + b"\n")
        reply = b""
        while not reply.endswith(b"\n"):
            chunk = sock.recv(1024)
            if not chunk:
                break
            reply += chunk
    return reply.decode().strip()


def test_emulator_dialogue_and_refused_voltages(scenario: Any) -> None:
    with CardEmulator(scenario) as emulator:
        with socket.create_connection(("127.0.0.1", emulator.port), timeout=5.0) as sock:
            sock.sendall(b"xvoltage=24.680\r\nyvoltage=130\rxvoltage?\n")
            reply = b""
            while not reply.endswith(b"\n"):
                reply += sock.recv(1024)
        assert reply == b"[  24.7]\n"
        assert emulator.position_v == (24.68, 0.0)  # 130 V lies beyond the card's travel
        assert _ask(emulator.port, "EMU:POS?") == "24.68,0.0"
        assert _ask(emulator.port, "vlimit?") == "[150]"
        assert any("refused yvoltage=130" in event for event in emulator.events)


def test_stop_closes_an_idle_connection(scenario: Any) -> None:
    emulator = CardEmulator(scenario).start()
    sock = socket.create_connection(("127.0.0.1", emulator.port), timeout=5.0)
    try:
        sock.sendall(b"EMU:POS?\n")
        assert sock.recv(64) == b"0.0,0.0\n"  # the connection's thread is serving
        emulator.stop()  # joins the connection thread: returns within a poll
        assert sock.recv(16) == b""  # the server closed its end
    finally:
        sock.close()


@pytest.mark.slow
def test_emulate_command_serves_until_interrupted(interruptible: Callable[[], None]) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(
        [sys.executable, "-m", "tuner.cli", "emulate", "--scenario", SCENARIO, "--port", "0",
         "--duration-s", "60"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=interruptible,
    )
    try:
        first = process.stdout.readline()
        assert first.startswith(f"emulating {SCENARIO} at TCPIP::127.0.0.1::"), first
        port = int(first.split("::")[2])
        assert _ask(port, "EMU:POS?") == "0.0,0.0"
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, err
    assert "stopped after 1 commands; stage at x=0.000 V, y=0.000 V" in out


def test_a_restore_that_cannot_be_verified_says_so(
    scenario: Any, config: Path, tmp_path: Path
) -> None:
    # Reply 5 (move 4's x readback) and reply 6 (the restore's x readback) are garbled.
    faults = (Fault.parse("garble:5:xvoltage?"), Fault.parse("garble:6:xvoltage?"))
    with CardEmulator(scenario, faults=faults) as emulator:
        code, _, err = run_cli("align", "--config", str(config),
                               "--bench", str(bench_file(tmp_path, emulator)))
        position_v = emulator.position_v
        sets = emulator.set_commands
    assert code == 2 and err.count("\n") == 1
    assert "restoring the last good position (100.000, 60.000) V failed: " in err
    # The restore was written all the same: the card is back at (100, 60), unverified.
    assert sets[-2:] == ["xvoltage=100.000", "yvoltage=60.000"]
    assert position_v == (100.0, 60.0)


def test_simulation_only_options_are_refused_with_bench(config: Path, tmp_path: Path) -> None:
    bench = ROOT / "docs/benches/emulator.yaml"
    code, _, err = run_cli("align", "--config", str(config), "--bench", str(bench),
                           "--plot", str(tmp_path / "p.png"))
    assert code == 2
    assert err == ("aligntune: error: --plot needs a simulated scenario; "
                   "expected it without --bench\n")
