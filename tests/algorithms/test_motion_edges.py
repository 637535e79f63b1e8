"""Edges of the motion model that the formula tests leave open (found by mutation testing).

Each expected value is Eq. 2-3 by hand: a move that keeps one axis and raises
the other does not lower anything (no reset), a compensated model ignores a
margin, an empty sequence costs nothing, and the constructor's limits are
exactly those documented (slew > 0, settle >= 0, margin >= 0).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from algorithms.errors import ConfigError
from algorithms.motion import MotionModel
from algorithms.stage import Trace
from tuner.eval.regimes import REGIMES, time_trace


@pytest.mark.parametrize("hysteresis", ["reset", "approach"])
def test_an_unchanged_axis_is_not_a_lowering(hysteresis: str) -> None:
    model = MotionModel(100.0, 0.1, hysteresis, 30.0 if hysteresis == "approach" else 0.0)
    # (10, 10) -> (20, 10): y stays, x rises: a plain move, 10 V at 100 V/s + one settle.
    assert model.move_times_s(np.array([[20.0, 10.0]]), (10.0, 10.0)) == pytest.approx([0.2])
    # staying put costs one settle
    assert model.costs_from_s((10.0, 10.0), np.array([[10.0, 10.0]])) == pytest.approx([0.1])


def test_a_compensated_model_ignores_its_margin() -> None:
    model = MotionModel(100.0, 0.1, "compensated", margin_v=50.0)
    # (60, 60) -> (40, 60): lowers x; compensated: 20 V direct + one settle.
    assert model.move_times_s(np.array([[40.0, 60.0]]), (60.0, 60.0)) == pytest.approx([0.3])


def test_an_empty_sequence_costs_nothing() -> None:
    times = MotionModel(100.0, 0.1).move_times_s(np.zeros((0, 2)), (5.0, 5.0))
    assert times.shape == (0,)
    timing = time_trace(Trace(), REGIMES["LS-H"], "fixed", 0.5)
    assert (timing.motion_s, timing.compute_s) == (0.0, 0.0)


def test_integer_inputs_are_timed_as_floats() -> None:
    model = MotionModel(100.0, 0.0, "reset")
    # (3, 4) -> (0, 1): lowers, reset: |c| + |t| = 5 + 1 = 6 V.
    assert model.move_times_s(np.array([[0, 1]]), (3, 4)) == pytest.approx([0.06])
    three_axes = model.move_times_s(np.array([[1, 2, 2]]), (0, 0, 0))
    assert three_axes == pytest.approx([0.03])


def test_time_trace_fixed_mode_defaults_to_no_compute() -> None:
    trace = Trace(start_v=(0.0, 0.0))
    trace.moves_v.extend([(3.0, 4.0)])
    timing = time_trace(trace, REGIMES["LS-NH"], "fixed")
    assert timing.compute_s == 0.0
    assert timing.motion_s == pytest.approx(5.0 / 100.0 + REGIMES["LS-NH"].settle_s)


@pytest.mark.parametrize("slew, settle, margin", [(0.5, 0.0, 0.0), (1e-3, 0.0, 0.0)])
def test_small_positive_slew_and_zero_settle_are_valid(slew, settle, margin) -> None:
    model = MotionModel(slew, settle, "approach", margin)
    assert model.move_times_s(np.array([[1.0, 0.0]]), (0.0, 0.0)) == pytest.approx([1.0 / slew])


@pytest.mark.parametrize(
    "kwargs, needle",
    [({"slew_v_per_s": 0.0, "settle_s": 0.1}, "slew_v_per_s"),
     ({"slew_v_per_s": math.inf, "settle_s": 0.1}, "slew_v_per_s"),
     ({"slew_v_per_s": 1.0, "settle_s": -1e-9}, "settle_s"),
     ({"slew_v_per_s": 1.0, "settle_s": 0.1, "margin_v": -1.0}, "margin_v"),
     ({"slew_v_per_s": 1.0, "settle_s": 0.1, "hysteresis": "wiggle"},
      "'wiggle' is not one of reset, compensated, approach")],
)
def test_bad_constants_are_refused_naming_them(kwargs, needle) -> None:
    with pytest.raises(ConfigError, match=needle):
        MotionModel(**kwargs)
