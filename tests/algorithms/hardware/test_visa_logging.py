"""The instrument dialogue goes to stdlib logging: DEBUG commands and answers, WARNING retries."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

pytest.importorskip("pyvisa")
pytest.importorskip("pyvisa_sim")

from algorithms.errors import StageFaultError  # noqa: E402
from algorithms.hardware import VisaStage  # noqa: E402
from algorithms.hardware.bench import bench_from_mapping  # noqa: E402

SIM = Path(__file__).with_name("instruments_sim.yaml")
METER = "USB0::0x1313::0x8078::P0000001::INSTR"
LOGGER = "algorithms.hardware.visa_stage"


def _bench(piezo: str, retries: int = 0):
    return bench_from_mapping({
        "visa_library": f"{SIM}@sim",
        "piezo": {"resource": piezo, "controller_max_v": 150.0, "hard_limit_v": 130.0,
                  "readback_tolerance_v": 0.15, "timeout_ms": 200, "retries": retries},
        "meter": {"resource": METER, "wavelength_nm": 1550.0, "averaging_count": 10,
                  "timeout_ms": 200, "retries": 0},
        "axes": {"x": {"channel": "x"}, "y": {"channel": "y"}},
    })


def test_each_command_and_answer_is_logged_at_debug(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.DEBUG, logger=LOGGER):
        with VisaStage(_bench("ASRL1::INSTR")) as stage:
            stage.move_to(24.68, 60.0)
    lines = [r.getMessage() for r in caplog.records if r.name == LOGGER]
    assert "piezo controller ASRL1::INSTR <- xvoltage=24.680" in lines
    assert "piezo controller ASRL1::INSTR -> '[  24.7]'" in lines
    assert f"power meter {METER} <- SENS:CORR:WAV 1550" in lines
    assert any(line.startswith("bench (unnamed) open at (0.0, 0.0) V") for line in lines)


def test_a_retry_is_a_warning_naming_the_command(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        with pytest.raises(StageFaultError, match="after 2 attempts"):
            VisaStage(_bench("ASRL2::INSTR", retries=1)).open()
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING and r.name == LOGGER]
    assert len(warnings) == 1
    assert "piezo controller ASRL2::INSTR: 'xvoltage?' failed" in warnings[0].getMessage()
    assert "retry 1 of 1 on a reopened session" in warnings[0].getMessage()
