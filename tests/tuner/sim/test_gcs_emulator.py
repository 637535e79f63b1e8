"""The GCS dialogue of the emulator, and GcsStage through PIPython's real client against it."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from algorithms.errors import StageFaultError, StageLimitError
from algorithms.hardware import GcsStage, open_bench_stage
from algorithms.hardware.bench import bench_from_mapping
from algorithms.motion import MotionModel
from tuner.cli.main import main
from tuner.sim.emulator import CardEmulator, Fault
from tuner.sim.gcs_dialogue import GcsController, GcsFaults
from tuner.sim.scenarios import get_scenario

BENCH_FILE = Path(__file__).parents[3] / "docs" / "benches" / "emulator_gcs.yaml"
SCENARIO = "scan_01_x060_y060"


# --- the dialogue alone -----------------------------------------------------------------


class _Card:
    def __init__(self) -> None:
        self.position_v = (0.0, 0.0)

    def move_to(self, x_v: float, y_v: float) -> None:
        self.position_v = (x_v, y_v)


def _controller(**kwargs: Any) -> tuple[GcsController, _Card]:
    card = _Card()
    return GcsController(card.move_to, lambda: card.position_v, "PI emu", **kwargs), card


def test_dialogue_moves_in_micrometres_and_reports_gcs_replies() -> None:
    gcs, card = _controller()
    assert gcs.respond("SVO? 1 2") == "1=0 \n2=0"
    assert gcs.respond("MOV 1 7.5 2 2.5") is None and gcs.respond("ERR?") == "5"  # servo off
    assert card.position_v == (0.0, 0.0)
    gcs.respond("SVO 1 1 2 1")
    gcs.respond("MOV 1 7.5 2 2.5")
    assert gcs.respond("ERR?") == "0"
    assert card.position_v == (60.0, 20.0)  # 8 V/um
    assert gcs.respond("POS? 1 2") == "1=7.500000 \n2=2.500000"
    assert gcs.respond("ONT?") == "1=1 \n2=1"
    assert gcs.respond("VOL? 1") == "1=60.0000"
    assert gcs.respond("MOV? 2") == "2=2.500000"
    gcs.respond("MOV 1 16")
    assert gcs.respond("ERR?") == "7" and card.position_v == (60.0, 20.0)  # out of limits
    gcs.respond("MOV 3 1")
    assert gcs.respond("ERR?") == "15"  # illegal axis
    assert gcs.respond("FRF 1") is None and gcs.respond("ERR?") == "2"  # unknown command
    assert gcs.respond("CSV?") == "2.0" and gcs.respond("*IDN?") == "PI emu"


def test_dialogue_faults_hit_the_nth_mov() -> None:
    gcs, card = _controller(faults=GcsFaults(error_at_mov=1, servo_off_at_mov=2,
                                             stuck_at_mov=3), servo_on=True)
    gcs.respond("MOV 1 1")
    assert gcs.respond("ERR?") == "10" and card.position_v == (0.0, 0.0)
    gcs.respond("MOV 1 1")
    assert gcs.respond("ERR?") == "5" and gcs.respond("SVO? 1") == "1=0"
    gcs.respond("SVO 1 1")
    gcs.respond("MOV 1 1")
    assert gcs.respond("ONT? 1 2") == "1=0 \n2=0" and card.position_v == (0.0, 0.0)
    assert GcsFaults.parse(("stuck:4", "gcs-error:2")) == GcsFaults(2, 0, 4)
    for bad in ("melt:1", "stuck:0", "stuck:x"):
        with pytest.raises(ValueError, match="GCS fault"):
            GcsFaults.parse((bad,))


# --- GcsStage through PIPython --------------------------------------------------------------

pytest.importorskip("pipython")
pytest.importorskip("pyvisa")


def _bench(port: int, **piezo: Any) -> Any:
    data = yaml.safe_load(BENCH_FILE.read_text(encoding="utf-8"))
    data["piezo"].update(port=port, timeout_ms=1000, on_target_timeout_s=0.3, **piezo)
    data["meter"]["resource"] = f"TCPIP::127.0.0.1::{port}::SOCKET"
    return bench_from_mapping(data, "emulator_gcs.yaml")


def _emulator(**kwargs: Any) -> CardEmulator:
    return CardEmulator(get_scenario(SCENARIO, None), piezo="gcs", **kwargs)


def test_bench_file_selects_the_gcs_stage() -> None:
    bench = _bench(5026)
    assert bench.piezo.driver == "gcs" and isinstance(open_bench_stage(bench), GcsStage)
    assert "um" in bench.limits_text()


def test_moves_reach_the_card_through_pipython() -> None:
    with _emulator() as emulator, GcsStage(_bench(emulator.port)) as stage:
        assert "E-727" in stage.identities["piezo"]
        stage.move_to(60.0, 20.0)
        assert emulator.position_v == pytest.approx((60.0, 20.0))
        assert stage.position_v == pytest.approx((60.0, 20.0))
        assert stage.measure() == pytest.approx(emulator.stage.true_power_w(60.0, 20.0))
        with pytest.raises(StageLimitError, match="nothing was sent"):
            stage.move_to(121.0, 0.0)
        movs = [line for line in emulator.log if line.startswith("MOV ")]
        assert movs == ["MOV 1 7.5 2 2.5"]  # the refused move never left the client
        assert "SVO 1 1 2 1" in emulator.log  # servo_on: true switched them on


def test_a_servo_that_is_off_is_refused_when_the_bench_says_so() -> None:
    expected = r"PI GCS controller gcs://127\.0\.0\.1:\d+: servo off on axis 1, 2"
    with _emulator() as emulator, pytest.raises(StageFaultError, match=expected):
        GcsStage(_bench(emulator.port, servo_on=False)).open()


@pytest.mark.parametrize(
    ("gcs_faults", "faults", "message"),
    [
        (GcsFaults(error_at_mov=2), (), r"command 'MOV 1 \S+ 2 \S+' failed: GCS error 10"),
        (GcsFaults(servo_off_at_mov=2), (), r"GCS error 5"),
        (GcsFaults(stuck_at_mov=2), (), r"not on target after 0\.3 s \(ONT\? answered 1=0 2=0\)"),
        (GcsFaults(), (Fault("close", 3, "POS?"),), r"command 'POS\? 1 2' failed"),
    ],
)
def test_faults_are_named_and_the_stage_is_back_at_the_last_good_position(
    gcs_faults: GcsFaults, faults: tuple[Fault, ...], message: str
) -> None:
    with _emulator(gcs_faults=gcs_faults, faults=faults) as emulator, \
            GcsStage(_bench(emulator.port)) as stage:
        stage.move_to(40.0, 40.0)
        with pytest.raises(StageFaultError, match=message) as info:
            stage.move_to(80.0, 64.0)
            stage.move_to(16.0, 24.0)
        text = str(info.value)
        assert "PI GCS controller gcs://127.0.0.1" in text and "\n" not in text
        assert "stage returned to the last good position (40.000, 40.000) V" in text
        assert emulator.position_v == pytest.approx((40.0, 40.0))


def test_align_bench_fault_is_one_line_with_exit_2(capsys: pytest.CaptureFixture[str],
                                                   tmp_path: Path) -> None:
    from algorithms.config import write_config

    config = write_config(tmp_path / "fix_grad.yaml", "fix_grad", None, "HS-NH")
    with _emulator(gcs_faults=GcsFaults(error_at_mov=4)) as emulator:
        bench_path = tmp_path / "gcs.yaml"
        data = yaml.safe_load(BENCH_FILE.read_text(encoding="utf-8"))
        data["piezo"]["port"] = emulator.port
        data["meter"]["resource"] = f"TCPIP::127.0.0.1::{emulator.port}::SOCKET"
        bench_path.write_text(yaml.safe_dump(data), encoding="utf-8")
        code = main(["align", "--config", str(config), "--bench", str(bench_path)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "PI GCS controller" in err and "GCS error 10" in err
    assert "stage returned to the last good position" in err


def test_motion_latency_holds_the_reply_for_the_move() -> None:
    latency = MotionModel(400.0, 0.05)
    with _emulator(motion_latency=latency) as emulator, GcsStage(_bench(emulator.port)) as stage:
        start_s = time.perf_counter()
        stage.move_to(40.0, 0.0)  # 40 V at 400 V/s + 50 ms settle = 150 ms
        elapsed_s = time.perf_counter() - start_s
        assert stage.move_latencies_s[-1] == pytest.approx(elapsed_s, rel=0.05)
        assert 0.15 <= elapsed_s
        readback_s = stage.time_readback_s()
        assert readback_s < 0.05  # nothing pending: no wait
