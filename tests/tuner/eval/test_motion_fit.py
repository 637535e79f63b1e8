"""The timing fit on synthetic latencies with known constants, and the designed pattern."""

from __future__ import annotations

import numpy as np
import pytest

from algorithms.motion import MotionModel
from tuner.errors import CalibrationError
from tuner.eval.motion_fit import (
    MAX_PATTERN_MOVES,
    MoveSample,
    calibration_pattern,
    fit_motion,
    path_terms,
)


def _samples(model: MotionModel, moves: list[tuple[float, float]], noise_s: float = 0.0,
             seed: int = 0, start=(0.0, 0.0)) -> list[MoveSample]:
    latency_s = model.move_times_s(np.array(moves), start)
    latency_s = latency_s + np.random.default_rng(seed).normal(0.0, noise_s, len(latency_s))
    before, samples = start, []
    for move, t in zip(moves, latency_s):
        samples.append(MoveSample(before, move, float(t)))
        before = move
    return samples


PATTERN = calibration_pattern((0.0, 120.0), (0.0, 120.0), (0.0, 0.0))


@pytest.mark.parametrize("hysteresis", ["compensated", "reset"])
def test_exact_latencies_give_the_constants_and_the_strategy(hysteresis: str) -> None:
    fit = fit_motion(_samples(MotionModel(800.0, 0.02, hysteresis), PATTERN))
    assert fit.hysteresis == hysteresis
    assert fit.slew_v_per_s == pytest.approx(800.0, rel=1e-9)
    assert fit.settle_s == pytest.approx(0.02, abs=1e-12)
    assert fit.n_outliers == 0 and fit.n_moves == len(PATTERN)
    assert set(fit.alternatives) == {"compensated", "reset"}


def test_noisy_latencies_land_inside_their_intervals() -> None:
    fit = fit_motion(_samples(MotionModel(350.0, 0.05, "compensated"), PATTERN, 5e-4, seed=3))
    low, high = fit.slew_ci95_v_per_s
    assert low < 350.0 < high and high - low < 20.0
    low, high = fit.settle_ci95_s
    assert low < 0.05 < high and high - low < 1e-3
    assert fit.rms_residual_s == pytest.approx(5e-4, rel=0.3)


def test_outliers_are_left_out() -> None:
    samples = _samples(MotionModel(800.0, 0.02, "reset"), PATTERN, 2e-4, seed=1)
    for index in (3, 11, 20):  # a GC pause, a retried query, a scheduler hiccup
        s = samples[index]
        samples[index] = MoveSample(s.from_v, s.to_v, s.latency_s + 0.08)
    fit = fit_motion(samples)
    assert fit.hysteresis == "reset"
    assert set(np.flatnonzero(fit.outlier)) == {3, 11, 20}
    assert fit.slew_v_per_s == pytest.approx(800.0, rel=0.01)
    assert fit.settle_s == pytest.approx(0.02, abs=2e-4)
    plain = fit_motion(samples[:3] + samples[4:11] + samples[12:20] + samples[21:])
    assert plain.n_outliers == 0


def test_approach_fit_with_a_given_margin() -> None:
    model = MotionModel(500.0, 0.01, "approach", margin_v=24.0)
    fit = fit_motion(_samples(model, PATTERN), "approach", 24.0)
    assert (fit.hysteresis, fit.margin_v) == ("approach", 24.0)
    assert fit.slew_v_per_s == pytest.approx(500.0) and fit.settle_s == pytest.approx(0.01)


def test_path_terms_follow_eq_2_3() -> None:
    from_v = np.array([[10.0, 60.0], [40.0, 60.0]])
    to_v = np.array([[40.0, 60.0], [10.0, 60.0]])
    distance, settles = path_terms(from_v, to_v, "reset")
    assert distance[0] == pytest.approx(30.0) and settles[0] == 1
    assert distance[1] == pytest.approx(np.hypot(40, 60) + np.hypot(10, 60)) and settles[1] == 2


def test_fits_refuse_what_cannot_separate_slew_from_settle() -> None:
    model = MotionModel(800.0, 0.02)
    with pytest.raises(CalibrationError, match="at least"):
        fit_motion(_samples(model, PATTERN[:4]))
    same = [(10.0 * (i % 2), 0.0) for i in range(1, 12)]  # all 10 V moves
    with pytest.raises(CalibrationError, match="same length"):
        fit_motion(_samples(model, same), "compensated")
    bad = _samples(model, PATTERN)
    bad[2] = MoveSample(bad[2].from_v, bad[2].to_v, float("nan"))
    with pytest.raises(CalibrationError, match="nan"):
        fit_motion(bad)


def test_pattern_stays_in_bounds_ends_at_start_and_is_bounded() -> None:
    x_range, y_range, start = (5.0, 90.0), (10.0, 70.0), (20.0, 30.0)
    moves = np.array(calibration_pattern(x_range, y_range, start, n_lengths=6, repeats=2))
    assert len(moves) == 4 * 7 * 2 + 3
    assert np.all((moves[:, 0] >= 5.0) & (moves[:, 0] <= 90.0))
    assert np.all((moves[:, 1] >= 10.0) & (moves[:, 1] <= 70.0))
    assert tuple(moves[-1]) == start
    steps = np.abs(np.diff(moves, axis=0))
    single_axis = (steps[:, 0] == 0) | (steps[:, 1] == 0)
    # Along one axis at a time, up and back down; only the way in, the switch of axes
    # and the way back may move both.
    assert (~single_axis).sum() <= 3
    lengths = np.unique(np.round(steps.max(axis=1), 6))
    assert len(lengths) >= 7  # many lengths, the zero move included
    assert calibration_pattern(x_range, y_range, start, 6, 2, seed=0) == \
        calibration_pattern(x_range, y_range, start, 6, 2, seed=0)
    with pytest.raises(CalibrationError, match="at most"):
        calibration_pattern(x_range, y_range, start, n_lengths=MAX_PATTERN_MOVES, repeats=1)
    with pytest.raises(CalibrationError, match="empty"):
        calibration_pattern((5.0, 5.0), y_range, start)


def test_delays_on_most_moves_stay_out_of_the_settle() -> None:
    """A loaded machine delays most moves (delays only add): the fit follows the undelayed ones."""
    model = MotionModel(800.0, 0.02, "compensated")
    samples = _samples(model, PATTERN, 1e-4, seed=5)
    rng = np.random.default_rng(5)
    delayed = rng.random(len(samples)) < 0.8
    delays_s = np.where(delayed, rng.exponential(0.015, len(samples)), 0.0)
    samples = [MoveSample(s.from_v, s.to_v, s.latency_s + d) for s, d in zip(samples, delays_s)]
    fit = fit_motion(samples)
    assert fit.hysteresis == "compensated"
    assert fit.slew_v_per_s == pytest.approx(800.0, rel=0.01)
    assert fit.settle_s == pytest.approx(0.02, abs=5e-4)
    kept = ~fit.outlier
    assert kept.sum() >= 3 and not np.any(kept & (delays_s > 0.003))
    # the mean of these latencies is far off: what a least-squares fit of all moves gives
    design = np.column_stack(path_terms(np.array([s.from_v for s in samples]),
                                        np.array([s.to_v for s in samples]), "compensated"))
    plain = np.linalg.lstsq(design, [s.latency_s for s in samples], rcond=None)[0]
    assert plain[1] - 0.02 > 5e-3
