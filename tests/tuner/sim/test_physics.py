"""Piezo physics (tuner.sim.physics) against hand-computed sequences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from algorithms.motion import MotionModel
from tuner.sim.physics import (
    IDEAL,
    REALISTIC,
    InversePI,
    PhysicsConfig,
    PhysicsConfigError,
    PiezoAxis,
    PiezoCard,
    forward_model,
    load_physics,
    loop_width_ratio,
    play,
    rising_branch_v,
)

#: Hysteresis only (no creep, drift or model error): positions are exact functions of the path.
PURE = REALISTIC.model_copy(update={"model_error": 0.0, "creep_gamma": 0.0,
                                    "drift_um_per_min": 0.0})


def run_play(inputs: list[float], r: float, z: float) -> list[float]:
    out = []
    for v in inputs:
        z = play(v, z, r)
        out.append(z)
    return out


def test_play_operator_against_a_hand_computed_sequence() -> None:
    # r = 2 V from z = 0: stuck until pushed, follows v - r rising, stuck at the turn,
    # follows v + r falling, stuck at the next turn.
    inputs = [0.0, 1.0, 3.0, 5.0, 4.0, 2.0, 1.0, 0.5, 3.0, 7.0]
    expected = [0.0, 0.0, 1.0, 3.0, 3.0, 3.0, 3.0, 2.5, 2.5, 5.0]
    assert run_play(inputs, 2.0, 0.0) == expected


@pytest.mark.parametrize("z0", [8.0, 9.5, 10.0, 11.0, 12.0])
def test_play_forgets_its_history_after_a_monotone_excursion_of_2r(z0: float) -> None:
    # Any state admissible at v = 10 V (|z - v| <= r = 2) ends at v - r after rising 2 r,
    # and at v + r after falling 2 r.
    assert run_play([11.0, 12.5, 14.0], 2.0, z0)[-1] == 12.0
    assert run_play([9.0, 6.0], 2.0, z0)[-1] == 8.0
    # Less than 2 r does not wipe out: the states stay apart.
    assert run_play([13.0], 2.0, 8.0) != run_play([13.0], 2.0, 12.0)


def test_reset_state_reads_zero_and_rising_branch_is_hand_computed() -> None:
    model = forward_model([0.0, 5.0], [1.0, 0.5])
    assert model.step(0.0) == 0.0
    # y_up(v) = v + 0.5 max(v - 10, 0): 8 -> 8, 20 -> 25
    assert model.step(8.0) == pytest.approx(8.0)
    assert model.step(20.0) == pytest.approx(25.0)
    assert rising_branch_v([0.0, 5.0], [1.0, 0.5], 20.0) == pytest.approx(25.0)
    # Falling 4 V (< 2 r): only w_0 moves; 10 V more: the r = 5 operator moves too.
    assert model.step(16.0) == pytest.approx(21.0)
    assert model.step(6.0) == pytest.approx(21.0 - 10.0 - 0.5 * (15.0 - 11.0))


def test_realistic_loop_widths_within_the_documented_ranges() -> None:
    assert 0.10 <= loop_width_ratio(REALISTIC, 120.0) <= 0.15  # full stroke: 10-15 %
    assert 0.01 <= loop_width_ratio(REALISTIC, 20.0) <= 0.03  # small moves: about 2 %
    assert loop_width_ratio(REALISTIC, 40.0) <= 0.05
    assert loop_width_ratio(IDEAL.model_copy(update={"hysteresis": True}), 120.0) == 0.0
    # The rising branch is normalised to the stroke and convex (below the diagonal).
    w = REALISTIC.normalised_weights()
    assert rising_branch_v(REALISTIC.thresholds_v, w, 120.0) == pytest.approx(120.0)
    assert rising_branch_v(REALISTIC.thresholds_v, w, 60.0) < 60.0


def test_inverse_is_a_pi_model_that_cancels_the_forward_model_exactly() -> None:
    r, w = [0.0, 3.0, 7.0], [1.0, 0.2, 0.3]
    inverse = InversePI(r, w)
    # Kuhnen: r'_i = sum_{j<=i} w_j (r_i - r_j); w'_0 = 1/w_0; w'_i = -w_i / (W_i W_{i-1}).
    assert inverse.thresholds_v == pytest.approx([0.0, 3.0, 7.0 + 0.2 * 4.0])
    assert inverse.weights == pytest.approx([1.0, -0.2 / 1.2, -0.3 / (1.5 * 1.2)])
    plant = forward_model(r, w)
    targets = np.random.default_rng(3).uniform(0.0, 40.0, 500)
    reached = [plant.step(inverse.step(float(t))) for t in targets]
    assert np.max(np.abs(np.array(reached) - targets)) < 1e-9


@pytest.mark.parametrize("asymmetry", [0.0, 0.3, -0.2])
def test_compensated_axis_lands_within_the_stated_residual(asymmetry: float) -> None:
    targets = np.random.default_rng(7).uniform(0.0, 120.0, 400)
    exact = PiezoAxis(PURE.model_copy(update={"asymmetry": asymmetry}), axis=0)
    assert max(abs(exact.command(float(t), True) - t) for t in targets) < 1e-9
    for seed in range(5):  # the stated residual: below (15 + 70 |a|) e V for a model error e
        config = PURE.model_copy(update={"asymmetry": asymmetry, "model_error": 0.01,
                                         "seed": seed})
        axis = PiezoAxis(config, axis=0)
        errors = [abs(axis.command(float(t), True) - t) for t in targets]
        assert 0.0 < max(errors) < (15 + 70 * abs(asymmetry)) * 0.01


def test_asymmetry_makes_the_loop_asymmetric() -> None:
    symmetric = loop_width_ratio(PURE, 120.0)
    assert loop_width_ratio(PURE.model_copy(update={"asymmetry": 0.3}), 120.0) != symmetric


def test_uncalibrated_reset_lands_on_the_raw_rising_branch() -> None:
    raw = PiezoAxis(PURE.model_copy(update={"forward_calibration": False}), axis=0)
    w = PURE.normalised_weights()
    assert raw.command(60.0, False) == pytest.approx(rising_branch_v(PURE.thresholds_v, w, 60.0))
    calibrated = PiezoAxis(PURE, axis=0)
    assert calibrated.command(60.0, False) == pytest.approx(60.0)


def walk(config: PhysicsConfig, motion: MotionModel, moves: np.ndarray) -> np.ndarray:
    card = PiezoCard(config, motion, seed=0)
    return np.array([card.move(float(x), float(y)) for x, y in moves])


MOVES = np.random.default_rng(11).uniform(0.0, 120.0, (300, 2)).round(3)


def test_approach_with_margin_2_rmax_lands_where_the_reset_lands() -> None:
    reset = walk(PURE, MotionModel(100.0, 0.1, "reset"), MOVES)
    # 2 r_max in drive volts: 120 - y_up(120 - 2 r_max) of position (the branch's top).
    margin_v = PURE.wipeout_margin_v
    w = PURE.normalised_weights()
    assert margin_v == pytest.approx(120.0 - w[0] * 12.0) and margin_v > 2 * PURE.r_max_v
    wide = walk(PURE, MotionModel(100.0, 0.1, "approach", margin_v), MOVES)
    assert np.max(np.abs(wide - reset)) < 1e-9
    assert np.max(np.abs(reset - MOVES)) < 1e-9  # calibrated rising branch, exact model
    narrow = walk(PURE, MotionModel(100.0, 0.1, "approach", 10.0), MOVES)
    assert np.max(np.abs(narrow - reset)) > 0.1  # unwiped operators leave an error
    direct = walk(PURE, MotionModel(100.0, 0.1, "compensated"), MOVES)
    assert np.max(np.abs(direct - MOVES)) < 1e-9  # the exact inverse


def test_the_approach_error_shrinks_with_the_margin() -> None:
    rms = [
        float(np.sqrt(np.mean((walk(PURE, MotionModel(100.0, 0.1, "approach", m), MOVES)
                               - MOVES) ** 2)))
        for m in (2.0, 12.0, 36.0, PURE.wipeout_margin_v)
    ]
    assert rms == sorted(rms, reverse=True) and rms[-1] < 1e-9


def test_creep_follows_the_log_law_of_the_last_step() -> None:
    creep = IDEAL.model_copy(update={"creep_gamma": 0.02, "creep_t0_s": 0.1})
    # Read 0.01 s after each step: factor 1 + 0.02 log10(0.01 / 0.1) = 0.98.
    card = PiezoCard(creep, MotionModel(10.0, 0.01, "reset"))
    assert card.move(50.0, 0.0) == pytest.approx((49.0, 0.0))
    assert card.move(60.0, 20.0) == pytest.approx((59.8, 19.6))
    # Lowering x resets both axes: the last step starts at 0 V.
    assert card.move(40.0, 20.0) == pytest.approx((39.2, 19.6))
    # Read at t0 there is no creep; later it overshoots.
    assert PiezoCard(creep, MotionModel(10.0, 0.1)).move(50.0, 0.0) == pytest.approx((50.0, 0.0))
    late = PiezoCard(creep, MotionModel(10.0, 1.0)).move(50.0, 0.0)
    assert late == pytest.approx((51.0, 0.0))


def test_drift_moves_the_peak_at_the_stated_rate_on_the_regime_clock() -> None:
    drift = IDEAL.model_copy(update={"drift_um_per_min": 0.6})  # 4.8 V/min = 0.08 V/s
    card = PiezoCard(drift, MotionModel(10.0, 0.5, "reset"), seed=4)
    assert card.drift_v() == (0.0, 0.0)
    card.move(30.0, 40.0)  # 50 V / 10 V/s + 0.5 s = 5.5 s
    card.move(30.0, 10.0)  # reset: (50 + sqrt(1000)) / 10 + 1 s
    clock_s = 5.5 + (50.0 + math.sqrt(1000.0)) / 10.0 + 1.0
    assert card.clock_s == pytest.approx(clock_s)
    assert math.hypot(*card.drift_v()) == pytest.approx(0.08 * clock_s)
    other = PiezoCard(drift, MotionModel(10.0, 0.5, "reset"), seed=5)
    other.move(30.0, 40.0)
    other.move(30.0, 10.0)
    assert other.drift_v() != card.drift_v()  # the direction is seeded


def test_presets_files_and_errors_that_name_the_value(tmp_path) -> None:
    assert load_physics(None) is IDEAL and load_physics("ideal").is_ideal
    assert load_physics("realistic") is REALISTIC and not REALISTIC.is_ideal
    path = tmp_path / "piezo.yaml"
    path.write_text("hysteresis: true\nthresholds_v: [0, 10]\nweights: [1, 0.1]\n")
    loaded = load_physics(path)
    assert loaded.name == "piezo" and loaded.r_max_v == 10.0
    with pytest.raises(PhysicsConfigError, match="'wobbly'"):
        load_physics("wobbly")
    path.write_text("creep_gamma: -0.5\n")
    with pytest.raises(PhysicsConfigError, match=r"creep_gamma.*-0.5"):
        load_physics(path)
    path.write_text("thresholds_v: [0, 5, 4]\nweights: [1, 1, 1]\n")
    with pytest.raises(PhysicsConfigError, match="5.0 then 4.0"):
        load_physics(path)
    path.write_text("colour: blue\n")
    with pytest.raises(PhysicsConfigError, match="colour"):
        load_physics(path)


def test_without_hysteresis_the_axis_is_linear_whatever_the_operators() -> None:
    linear = REALISTIC.model_copy(update={"hysteresis": False, "creep_gamma": 0.0})
    axis = PiezoAxis(linear, axis=0)
    for target in (80.0, 20.0, 60.0, 59.0):
        assert axis.command(target, False) == target
        assert axis.command(target, True) == pytest.approx(target, abs=1e-12)
