"""``fit_rbf`` against a multiquadric interpolant built and solved by hand with numpy.

The paper's basis is ``phi(r) = sqrt(r**2 + eps**2)`` on coordinates normalised
by 240 V; SciPy adds a constant (degree-0 polynomial) to a multiquadric. The
interpolant ``s(x) = sum_i w_i phi(|x - x_i|) + c`` solves::

    [Phi  1] [w]   [y]
    [1^T  0] [c] = [0]

SciPy's kernel is ``-phi / eps``, so its smoothing ``s`` (added to the diagonal
of its kernel matrix) is ``-s * eps`` on the diagonal of ``Phi``.
"""

from __future__ import annotations

import numpy as np
import pytest

from tuner.sim.surfaces import DOMAIN_V, fit_rbf


def _hand_interpolant(points_v, values, eps, smoothing=0.0):
    x = np.asarray(points_v, float) / 240.0
    n = len(x)
    r = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    system = np.zeros((n + 1, n + 1))
    system[:n, :n] = np.sqrt(r**2 + eps**2) - smoothing * eps * np.eye(n)
    system[:n, n] = 1.0
    system[n, :n] = 1.0
    solution = np.linalg.solve(system, np.concatenate([values, [0.0]]))
    weights, constant = solution[:n], solution[n]

    def evaluate(query_v):
        q = np.asarray(query_v, float) / 240.0
        rq = np.sqrt(((q[:, None, :] - x[None, :, :]) ** 2).sum(-1))
        return np.sqrt(rq**2 + eps**2) @ weights + constant

    return evaluate


@pytest.fixture
def data():
    rng = np.random.default_rng(11)
    points_v = rng.uniform(60.0, 180.0, size=(25, 2))
    centre = np.array([120.0, 110.0])
    values = 1e-3 * np.exp(-((points_v - centre) ** 2).sum(1) / (2 * 25.0**2))
    query_v = rng.uniform(60.0, 180.0, size=(40, 2))
    return points_v, values, query_v


@pytest.mark.parametrize("eps", [0.01, 0.05, 0.2])
def test_fit_rbf_equals_the_hand_solved_multiquadric(data, eps: float) -> None:
    points_v, values, query_v = data
    assert DOMAIN_V == 240
    fitted = fit_rbf(points_v, values, epsilon=eps, smoothing=0.0)
    hand = _hand_interpolant(points_v, values, eps)
    np.testing.assert_allclose(fitted(query_v / 240.0), hand(query_v), rtol=1e-6, atol=1e-12)
    # An interpolant: it reproduces the data at the sample points.
    np.testing.assert_allclose(fitted(points_v / 240.0), values, rtol=1e-6, atol=1e-12)


def test_fit_rbf_smoothing_matches_the_hand_system(data) -> None:
    points_v, values, query_v = data
    eps, smoothing = 0.05, 1e-3
    fitted = fit_rbf(points_v, values, epsilon=eps, smoothing=smoothing)
    hand = _hand_interpolant(points_v, values, eps, smoothing)
    np.testing.assert_allclose(fitted(query_v / 240.0), hand(query_v), rtol=1e-6, atol=1e-12)
    # With smoothing it no longer passes through every sample.
    assert not np.allclose(fitted(points_v / 240.0), values, rtol=1e-6, atol=1e-12)


def test_a_different_epsilon_gives_a_different_surface(data) -> None:
    """The shape parameter matters: the hand interpolant of eps=0.01 is not eps=0.2's."""
    points_v, values, query_v = data
    fitted = fit_rbf(points_v, values, epsilon=0.2, smoothing=0.0)
    other = _hand_interpolant(points_v, values, 0.01)
    assert np.max(np.abs(fitted(query_v / 240.0) - other(query_v))) > 1e-7
