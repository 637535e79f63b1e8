"""Regime files: validation, lookup by path, timing under their constants."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from algorithms.stage import Trace
from tuner.errors import RegimeFileError, UnknownRegimeError
from tuner.eval.profiles import DEFAULT_SCORE_BOUNDS_AU, regime_score_bounds_au
from tuner.eval.regime_files import (
    RegimeFile,
    is_regime_file,
    read_regime_file,
    regime_file_text,
    write_regime_file,
)
from tuner.eval.regimes import (
    REGIMES,
    SECONDS_PER_AU,
    config_regime,
    get_regime,
    regime_label,
    regime_mismatch,
    regime_params,
    time_trace,
)

GOOD = """schema_version: 1
name: my-prober
slew_v_per_s: 800.0
settle_s: 0.02
hysteresis: reset
source: hand-written for a test
"""


def _write(tmp_path: Path, text: str, name: str = "bench.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_a_regime_file_is_read_by_path(tmp_path: Path) -> None:
    path = _write(tmp_path, GOOD)
    regime = get_regime(str(path))
    assert (regime.name, regime.slew_v_per_s, regime.settle_s) == ("my-prober", 800.0, 0.02)
    assert regime.hysteresis == "reset" and regime.margin_v == 0.0
    assert regime.au_s == SECONDS_PER_AU and regime.source == str(path)
    assert regime_label(str(path)) == "my-prober"
    assert regime_label("HS-H") == "HS-H"
    assert is_regime_file("X.YML") and not is_regime_file("HS-A@24")


def test_timing_follows_the_file_constants(tmp_path: Path) -> None:
    path = _write(tmp_path, GOOD.replace("source:", "seconds_per_au: 2.0\nsource:"))
    regime = get_regime(str(path))
    # Forward, then a lowering move (a reset under the H strategy).
    trace = Trace(moves_v=[(80.0, 0.0), (40.0, 0.0)], compute_s=[0.0, 0.0])
    timing = time_trace(trace, regime, compute="excluded")
    expected_s = (80 / 800 + 0.02) + ((80 + 40) / 800 + 2 * 0.02)
    assert timing.motion_s == pytest.approx(expected_s)
    assert timing.time_au == pytest.approx(expected_s / 2.0)


@pytest.mark.parametrize(
    ("edit", "named"),
    [
        (("slew_v_per_s: 800.0", "slew_v_per_s: -5"), "slew_v_per_s=-5"),
        (("slew_v_per_s: 800.0", "slew_v_per_s: fast"), "slew_v_per_s='fast'"),
        (("settle_s: 0.02", "settle_s: .nan"), "settle_s=nan"),
        (("hysteresis: reset", "hysteresis: sometimes"), "hysteresis='sometimes'"),
        (("name: my-prober", "name: HS-H"), "name='HS-H'"),
        (("name: my-prober", "name: 'a b'"), "name='a b'"),
        (("source:", "colour: blue\nsource:"), "colour='blue'"),
        (("schema_version: 1", "schema_version: 7"), "schema_version 7"),
        (("name: my-prober\n", ""), "name"),
    ],
)
def test_bad_values_are_named(tmp_path: Path, edit: tuple[str, str], named: str) -> None:
    path = _write(tmp_path, GOOD.replace(*edit))
    with pytest.raises(RegimeFileError) as info:
        get_regime(str(path))
    message = str(info.value)
    assert named in message and str(path) in message and "\n" not in message


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(RegimeFileError, match="cannot read regime file"):
        get_regime(str(tmp_path / "missing.yaml"))
    with pytest.raises(RegimeFileError, match="not valid YAML at line"):
        get_regime(str(_write(tmp_path, "name: [unclosed\n")))
    with pytest.raises(RegimeFileError, match="expected a regime mapping"):
        get_regime(str(_write(tmp_path, "- 1\n- 2\n", "list.yaml")))
    assert issubclass(RegimeFileError, UnknownRegimeError)


def test_an_edited_file_is_read_again(tmp_path: Path) -> None:
    path = _write(tmp_path, GOOD)
    assert get_regime(str(path)).settle_s == 0.02
    path.write_text(GOOD.replace("settle_s: 0.02", "settle_s: 0.035"), encoding="utf-8")
    assert get_regime(str(path)).settle_s == 0.035


def test_written_file_round_trips(tmp_path: Path) -> None:
    regime = RegimeFile(name="cal", slew_v_per_s=812.5, settle_s=0.0193,
                        hysteresis="approach", margin_v=24.0,
                        calibration={"n_moves": 40, "slew_ci95": [790.0, 830.0]})
    path = write_regime_file(tmp_path / "cal.yaml", regime)
    assert read_regime_file(path) == regime
    assert "seconds_per_au" not in regime_file_text(regime)  # None is left out
    assert get_regime(str(path)).margin_v == 24.0


def test_paper_regimes_unchanged() -> None:
    assert (REGIMES["HS-H"].slew_v_per_s, REGIMES["HS-H"].settle_s) == (3317.0, 0.01503)
    assert (REGIMES["LS-NH"].slew_v_per_s, REGIMES["LS-NH"].settle_s) == (100.0, 0.1071)
    assert all(r.au_s == SECONDS_PER_AU and r.source is None for r in REGIMES.values())
    for name, bounds in DEFAULT_SCORE_BOUNDS_AU.items():
        assert regime_score_bounds_au(REGIMES[name]) == bounds


def test_score_bounds_of_a_file_scale_with_the_move_cost(tmp_path: Path) -> None:
    slow = get_regime(str(_write(tmp_path, GOOD.replace("slew_v_per_s: 800.0",
                                                         "slew_v_per_s: 100.0")
                                 .replace("settle_s: 0.02", "settle_s: 0.1071"))))
    low, high = regime_score_bounds_au(slow)
    # The LS constants with the reset: the HS-H bounds scaled by the move cost ratio.
    ratio = (10 / 100 + 0.1071) / (10 / 3317 + 0.01503)
    assert (low, high) == pytest.approx((0.5 * ratio, 50.0 * ratio))


def test_params_mismatch_and_config_regime(tmp_path: Path) -> None:
    path = _write(tmp_path, GOOD)
    params = regime_params(["HS-H", str(path)])
    assert params["regime.HS-H.slew_v_per_s"] == 3317.0
    assert params["regime.my-prober.settle_s"] == 0.02
    assert params["regime.my-prober.file"] == str(path)
    regime = get_regime(str(path))
    recorded = REGIMES["HS-H"].constants()
    why = regime_mismatch(recorded, regime)
    assert why is not None and "slew_v_per_s 3317.0 -> 800.0" in why
    assert regime_mismatch(regime.constants(), regime) is None
    assert regime_mismatch(None, regime) is None
    content = read_regime_file(path).model_dump(mode="json")
    from_config = config_regime("my-prober", {"regime_file": content})
    assert (from_config.name, from_config.settle_s) == ("my-prober", 0.02)
    with pytest.raises(UnknownRegimeError, match="my-prober"):
        config_regime("my-prober", {})
    assert np.isfinite(regime.motion.slew_v_per_s)


def test_a_study_on_a_regime_file_is_named_and_scored_by_its_constants(tmp_path: Path) -> None:
    from tuner.optimize.config import StudyConfig
    from tuner.optimize.study import _regime_file_attr

    path = _write(tmp_path, GOOD)
    config = StudyConfig(algorithm="fix_grad", regime=str(path), storage="sqlite://")
    config.validate()
    assert config.name == "fix_grad-my-prober"
    assert config.bounds_au == regime_score_bounds_au(get_regime(str(path)))
    attr = _regime_file_attr(get_regime(str(path)))
    assert attr["regime_file"]["name"] == "my-prober"
    assert attr["regime_file"]["source"] == "hand-written for a test"
    assert _regime_file_attr(REGIMES["HS-H"]) == {}

