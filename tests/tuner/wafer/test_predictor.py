"""The wafer-level predictor: fallbacks, widening, and an error that shrinks with data."""

from __future__ import annotations

import numpy as np
import pytest

from algorithms.hints import SearchHint
from tuner.errors import CliError
from tuner.wafer.predictor import Predictor


def _affine_field(x_mm: float, y_mm: float, t_h: float) -> tuple[float, float]:
    """A known affine field (V): offset, rotation/scale and drift."""
    return (60.0 + 8.0 + 0.05 * x_mm - 0.02 * y_mm + 3.0 * t_h,
            60.0 - 5.0 + 0.02 * x_mm + 0.03 * y_mm - 2.0 * t_h)


def _dies(n: int, seed: int = 0) -> list[tuple[float, float, float]]:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-140.0, 140.0, (n, 2))
    return [(float(x), float(y), k * 20.0 / 3600.0) for k, (x, y) in enumerate(xy)]


def _run(prior: str, n: int, noise_v: float = 0.5) -> tuple[list[float], list[float]]:
    rng = np.random.default_rng(1)
    predictor = Predictor(prior)
    errors, sigmas = [], []
    for x, y, t in _dies(n):
        hint = predictor.predict(x, y, t)
        true = _affine_field(x, y, t)
        found = (true[0] + rng.normal(0, noise_v), true[1] + rng.normal(0, noise_v))
        if hint is not None:
            errors.append(float(np.hypot(hint.x_v - true[0], hint.y_v - true[1])))
            sigmas.append(hint.sigma_v)
        predictor.observe(x, y, t, found, 2e-5, hint)
    return errors, sigmas


def test_none_never_hints_and_too_little_data_falls_back() -> None:
    assert Predictor("none").predict(0.0, 0.0, 0.0) is None
    predictor = Predictor("affine")
    assert predictor.predict(0.0, 0.0, 0.0) is None
    predictor.observe(0.0, 0.0, 0.0, (60.0, 60.0), 2e-5, None)
    assert predictor.predict(0.0, 0.0, 0.0) is None  # one die: no hint
    predictor.observe(10.0, 0.0, 0.0, (62.0, 58.0), 2e-5, None)
    hint = predictor.predict(0.0, 0.0, 0.0)
    # Two dies: their mean, with the starting uncertainty.
    assert (hint.x_v, hint.y_v, hint.sigma_v) == pytest.approx((61.0, 59.0, 8.0))
    assert hint.power_w == pytest.approx(2e-5)


@pytest.mark.parametrize("prior", ["affine", pytest.param("gp", marks=pytest.mark.slow)])
def test_the_error_shrinks_as_dies_accumulate_on_an_affine_field(prior: str) -> None:
    errors, sigmas = _run(prior, 80)
    early, late = np.mean(errors[4:12]), np.mean(errors[-30:])
    assert late < 0.5 * early
    # Late errors approach the die noise (0.5 V per axis: mean radius ~0.63 V).
    assert late < 1.2
    assert np.mean(sigmas[-30:]) < np.mean(sigmas[:4])


def test_a_missed_hint_widens_the_next_one_and_a_hit_resets_it() -> None:
    predictor = Predictor("affine")
    for x, y, t in _dies(10):
        predictor.observe(x, y, t, _affine_field(x, y, t), 2e-5, None)
    x, y, t = 30.0, 30.0, 0.1
    first = predictor.predict(x, y, t)
    predictor.observe(x, y, t, (first.x_v + 5 * first.half_span_v, first.y_v), 2e-5, first)
    widened = predictor.predict(x, y, t)
    assert widened.sigma_v > 1.9 * first.sigma_v
    true = _affine_field(x, y, t)
    predictor.observe(x, y, t, true, 2e-5, widened)
    assert predictor.predict(x, y, t).sigma_v < widened.sigma_v


def test_dark_dies_are_not_trained_on() -> None:
    predictor = Predictor("affine")
    assert predictor.observe(0.0, 0.0, 0.0, (60.0, 60.0), 2e-5, None)
    assert not predictor.observe(1.0, 0.0, 0.0, (10.0, 110.0), 1e-7, None)
    assert predictor.n_trusted == 1


def test_an_unknown_prior_is_one_clear_error() -> None:
    with pytest.raises(CliError, match="'spline'"):
        Predictor("spline")


def test_hints_carry_the_predicted_power() -> None:
    predictor = Predictor("affine")
    for k, (x, y, t) in enumerate(_dies(8)):
        predictor.observe(x, y, t, _affine_field(x, y, t), 1e-5 * (1 + k), None)
    hint = predictor.predict(0.0, 0.0, 0.0)
    assert isinstance(hint, SearchHint)
    assert hint.power_w == pytest.approx(np.median([1e-5 * (1 + k) for k in range(8)]))
