"""Approach margins by name (``HS-A@24``) and the regimes listing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tuner.errors import UnknownRegimeError
from tuner.eval.regimes import (
    APPROACH_MARGIN_V,
    REGIMES,
    get_regime,
    regimes_json,
    with_margin,
)


def test_a_margin_override_keeps_the_regime_and_changes_only_the_margin() -> None:
    regime = get_regime("HS-A@24")
    base = REGIMES["HS-A"]
    assert regime.name == "HS-A@24" and regime.margin_v == 24.0
    assert (regime.slew_v_per_s, regime.settle_s, regime.hysteresis) == (
        base.slew_v_per_s, base.settle_s, "approach")
    assert get_regime("LS-A@12.50").name == "LS-A@12.5"
    assert with_margin("HS-A@48", 24) == "HS-A@24"
    assert get_regime("HS-A") is base and base.margin_v == APPROACH_MARGIN_V


def test_the_margin_override_times_a_hand_computed_approach() -> None:
    # From c = (50, 50) to t = (40, 60): x lowers, so with m = 24 V the turn is at
    # a = (16, 60) (Eq. 2-3 with the approach): (|a - c| + |t - a|) / v + one settle.
    regime = get_regime("HS-A@24")
    got = regime.motion.move_times_s(np.array([[40.0, 60.0]]), (50.0, 50.0))[0]
    travel_v = np.hypot(34.0, 10.0) + 24.0
    assert got == pytest.approx(travel_v / regime.slew_v_per_s + regime.settle_s)


@pytest.mark.parametrize("name, fragment", [
    ("HS-H@10", "does not approach"), ("HS-A@", "expected a number in 0-120 V"),
    ("HS-A@-3", "expected a number in 0-120 V"), ("HS-A@121", "expected a number in 0-120 V"),
    ("HS-A@nan", "expected a number"), ("XS-A@5", "unknown regime 'XS-A@5'"),
])
def test_bad_margins_name_the_value(name: str, fragment: str) -> None:
    with pytest.raises(UnknownRegimeError, match=fragment.replace("(", r"\(")):
        get_regime(name)


def test_regimes_json_shows_strategy_and_margin() -> None:
    regimes = json.loads(regimes_json())["regimes"]
    assert {name: r["hysteresis"] for name, r in regimes.items()} == {
        "HS-H": "reset", "HS-NH": "compensated", "LS-H": "reset", "LS-NH": "compensated",
        "HS-A": "approach", "LS-A": "approach"}
    assert regimes["HS-A"]["margin_v"] == regimes["LS-A"]["margin_v"] == APPROACH_MARGIN_V
