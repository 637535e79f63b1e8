"""VisaStage against pyvisa-sim models of the piezo controller and the power meter.

``instruments_sim.yaml`` (beside this file) defines a good MDT693-style
controller and a good SCPI meter, plus variants that answer garbage, never
follow the setpoint, never answer, read overrange or ignore the wavelength.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pyvisa = pytest.importorskip("pyvisa")
pytest.importorskip("pyvisa_sim")

from algorithms.errors import StageFaultError, StageLimitError  # noqa: E402
from algorithms.hardware import VisaStage, run_on_bench  # noqa: E402
from algorithms.hardware.bench import bench_from_mapping  # noqa: E402
from algorithms.stage import RESOLUTION_V  # noqa: E402

SIM = Path(__file__).with_name("instruments_sim.yaml")
PIEZO = "ASRL1::INSTR"
METER = "USB0::0x1313::0x8078::P0000001::INSTR"


def bench(piezo: str = PIEZO, meter: str = METER, **axes: Any) -> Any:
    """A bench file for the simulated instruments (200 ms timeouts, no retries)."""
    return bench_from_mapping({
        "visa_library": f"{SIM}@sim",
        "piezo": {"resource": piezo, "controller_max_v": 150.0, "hard_limit_v": 130.0,
                  "readback_tolerance_v": 0.15, "timeout_ms": 200, "retries": 0},
        "meter": {"resource": meter, "wavelength_nm": 1550.0, "averaging_count": 10,
                  "timeout_ms": 200, "retries": 0},
        "axes": {"x": {"channel": "x", **axes.get("x", {})},
                 "y": {"channel": "y", **axes.get("y", {})}},
    })


class _Recorder:
    """Wraps a pyvisa session and records what was written to it."""

    def __init__(self, session: Any, writes: list[str]) -> None:
        self._session, self._writes = session, writes

    def write(self, command: str) -> Any:
        self._writes.append(command)
        return self._session.write(command)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._session, name)

    def __setattr__(self, name: str, value: Any) -> None:
        if name.startswith("_"):
            object.__setattr__(self, name, value)
        else:
            setattr(self._session, name, value)


class RecordingManager:
    """A pyvisa-sim resource manager whose sessions record their writes."""

    def __init__(self) -> None:
        self.rm = pyvisa.ResourceManager(f"{SIM}@sim")
        self.writes: list[str] = []

    def open_resource(self, name: str) -> _Recorder:
        return _Recorder(self.rm.open_resource(name), self.writes)

    def moves(self) -> list[str]:
        return [w for w in self.writes if "voltage=" in w]


@pytest.fixture
def manager() -> RecordingManager:
    rm = RecordingManager()
    yield rm
    rm.rm.close()


def test_dialogue_move_readback_and_measure(manager: RecordingManager) -> None:
    with VisaStage(bench(), resource_manager=manager) as stage:
        assert stage.identities == {"piezo": "MDT693B sim",
                                    "meter": "Thorlabs,PM100USB,P0000001,1.0 sim"}
        assert stage.position_v == (0.0, 0.0)  # the start readbacks
        stage.move_to(24.68, 60.0)
        # 24.68 V is 3085 steps of 8 mV: sent with 3 decimals, read back at 0.1 V.
        assert manager.moves() == ["xvoltage=24.680", "yvoltage=60.000"]
        assert stage.position_v == (3085 * RESOLUTION_V, 60.0)
        assert stage.readbacks_v == [(24.7, 60.0)]
        assert stage.max_readback_error_v == pytest.approx(0.02)
        assert stage.measure() == 1.25e-6
        assert len(stage.move_latencies_s) == 1 and len(stage.measure_latencies_s) == 1
    assert "SENS:CORR:WAV 1550" in manager.writes
    assert "SENS:AVER:COUN 10" in manager.writes


def test_targets_are_quantised_to_the_card_resolution(manager: RecordingManager) -> None:
    with VisaStage(bench(), resource_manager=manager) as stage:
        stage.move_to(10.0035, 0.0041)  # nearest 8 mV steps: 1250 and 1 -> 10.000, 0.008
        assert manager.moves()[-2:] == ["xvoltage=10.000", "yvoltage=0.008"]


def test_offset_and_scale_map_the_stage_frame_to_controller_volts(
    manager: RecordingManager,
) -> None:
    axes = {"x": {"offset_v": 5.0, "scale": 1.0, "max_v": 120.0}}
    with VisaStage(bench(**axes), resource_manager=manager) as stage:
        assert stage.position_v == (-5.0, 0.0)  # controller 0 V is stage -5 V
        stage.move_to(20.0, 30.0)
        assert manager.moves() == ["xvoltage=25.000", "yvoltage=30.000"]
        assert stage.position_v == (20.0, 30.0)


@pytest.mark.parametrize("x_v, y_v, axis, value", [
    (120.5, 10.0, "x", "120.5"), (10.0, -0.1, "y", "-0.1"), (float("nan"), 0.0, "x", "nan"),
])
def test_target_outside_the_limits_is_refused_before_sending(
    manager: RecordingManager, x_v: float, y_v: float, axis: str, value: str
) -> None:
    with VisaStage(bench(), resource_manager=manager) as stage:
        with pytest.raises(StageLimitError, match=rf"{axis}={value} V is outside the bench limits"):
            stage.move_to(x_v, y_v)
        assert manager.moves() == [] and stage.position_v == (0.0, 0.0)


def test_a_narrower_bench_range_is_the_stage_bounds(manager: RecordingManager) -> None:
    axes = {"x": {"min_v": 10.0, "max_v": 100.0}, "y": {"max_v": 110.0}}
    with VisaStage(bench(**axes), resource_manager=manager) as stage:
        assert stage.bounds_v == (10.0, 100.0)
        with pytest.raises(StageLimitError, match="y=111.0 V is outside the bench limits 0-110"):
            stage.move_to(50.0, 111.0)
        assert manager.moves() == []


def test_garbled_readback_names_instrument_command_and_answer(
    manager: RecordingManager,
) -> None:
    with pytest.raises(StageFaultError) as fault:
        VisaStage(bench(piezo="ASRL2::INSTR"), resource_manager=manager).open()
    message = str(fault.value)
    assert "piezo controller ASRL2::INSTR" in message
    assert "command 'xvoltage?' got answer '[ ##.# ]'" in message
    assert manager.moves() == []  # the start position could not be read: nothing moved


def test_readback_off_the_setpoint_restores_the_last_good_position(
    manager: RecordingManager,
) -> None:
    with VisaStage(bench(piezo="ASRL3::INSTR"), resource_manager=manager) as stage:
        with pytest.raises(StageFaultError) as fault:
            stage.move_to(30.0, 40.0)
        message = str(fault.value)
        assert "'xvoltage?' answered [   0.0] after 'xvoltage=30.000'" in message
        assert "expected within 0.15 V of the setpoint" in message
        # The last good setpoint (0, 0) was written back and verified (the stuck
        # controller reads 0 V, which is the restored setpoint).
        assert "stage returned to the last good position (0.000, 0.000) V" in message
        assert manager.moves() == ["xvoltage=30.000", "yvoltage=40.000",
                                   "xvoltage=0.000", "yvoltage=0.000"]
        assert stage.position_v == (0.0, 0.0)


def test_a_controller_that_never_answers_times_out() -> None:
    with pytest.raises(StageFaultError, match=(
        r"piezo controller ASRL4::INSTR: command 'xvoltage\?' got no answer: "
        r"timed out after 200 ms"
    )):
        VisaStage(bench(piezo="ASRL4::INSTR")).open()


def test_overrange_power_is_a_fault(manager: RecordingManager) -> None:
    meter = "USB0::0x1313::0x8078::P0000002::INSTR"
    with VisaStage(bench(meter=meter), resource_manager=manager) as stage:
        with pytest.raises(StageFaultError, match=(
            r"power meter USB0::0x1313::0x8078::P0000002::INSTR: command 'MEAS:POW\?' got "
            r"answer '9.9E37': power 9.9E37 W is out of range; expected 0-1 W"
        )):
            stage.measure()
        assert stage.measure_latencies_s == []


def test_a_meter_that_ignores_the_wavelength_is_refused_on_open() -> None:
    meter = "USB0::0x1313::0x8078::P0000003::INSTR"
    with pytest.raises(StageFaultError, match="answered 1310 nm after setting 1550 nm"):
        VisaStage(bench(meter=meter)).open()


def test_run_on_bench_puts_latencies_in_the_trace(manager: RecordingManager) -> None:
    from algorithms import make_aligner

    aligner = make_aligner("cross", {"coarse_step_v": 40.0, "fine_half_range_v": 0.0})
    with VisaStage(bench(), resource_manager=manager) as stage:
        trace = run_on_bench(aligner, stage)
    # 4 coarse X points, 4 coarse Y points, 1 + 1 fine points: 10 steps, 11 moves.
    assert trace.steps == 10 and len(trace.moves_v) == 11
    assert len(trace.move_latency_s) == 11 and len(trace.measure_latency_s) == 10
    assert all(t >= 0.0 for t in trace.move_latency_s + trace.measure_latency_s)


def test_algorithms_import_without_pyvisa() -> None:
    code = (
        "import sys; sys.modules['pyvisa'] = None\n"
        "import algorithms, algorithms.hardware\n"
        "from algorithms.hardware import VisaStage, read_bench\n"
        "stage = VisaStage(read_bench('docs/benches/emulator.yaml'))\n"
        "try:\n    stage.open()\nexcept algorithms.StageFaultError as e:\n    print(e)\n"
    )
    root = Path(__file__).resolve().parents[3]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True,
                         timeout=120, env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr
    expected = "pyvisa is not installed; install the extra: pip install 'aligntune[hardware]'"
    assert expected in out.stdout
