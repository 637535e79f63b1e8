"""Cost-aware BO: EI per second of the move (motion model), proximal option, stop rules."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from botorch.acquisition.analytic import ExpectedImprovement
from botorch.acquisition.proximal import ProximalAcquisitionFunction
from botorch.exceptions.warnings import NumericsWarning

from algorithms.base import REGISTRY, make_aligner
from algorithms.bayesian import Surrogate
from algorithms.cost_aware_bo import (
    HS_SETTLE_S,
    HS_SLEW_V_PER_S,
    CostAwareBO,
    CostAwareBOParams,
    ei_per_second,
    proximal_weight,
)
from algorithms.motion import MotionModel
from algorithms.stage import Observation

#: HS-H: the paper's high-speed card with the reset strategy.
HS_H = MotionModel(HS_SLEW_V_PER_S, HS_SETTLE_S, "reset")


class _FixedEISurrogate:
    """A stand-in surrogate: a fixed EI on a fixed candidate list (volts = unit coordinates)."""

    def __init__(self, points_v: np.ndarray, ei: np.ndarray) -> None:
        self._points, self._ei = points_v, ei
        self.grid = torch.from_numpy(points_v)

    def fit(self, observations):
        return torch.tensor(0.0)

    def grid_acquisition(self, best_f):
        return torch.from_numpy(self._ei.copy())

    def mask_measured(self, values, observations):
        pass

    def unit(self, points_v):
        return np.asarray(points_v)

    def grid_unit(self, index):
        return self._points[index]

    def to_volts(self, unit):
        return tuple(float(v) for v in unit)


def _choose(points_v, ei, position_v, motion, **params) -> tuple[float, float]:
    aligner = CostAwareBO(params, motion=motion)
    observations = [Observation(*position_v, 1e-5)]
    points = np.asarray(points_v, dtype=float)
    return aligner.choose(_FixedEISurrogate(points, np.asarray(ei, dtype=float)), observations,
                          points, position_v, aligner.motion_model())


def test_registered_regime_aware_and_stochastic() -> None:
    assert REGISTRY["cost_aware_bo"] is CostAwareBO
    assert CostAwareBO.regime_aware and CostAwareBO.stochastic and CostAwareBO.expensive


def test_ei_per_second_is_ei_over_the_move_time() -> None:
    # hand: 2e-6 W over 0.01 s + 10 V / 1000 V/s = 0.02 s -> 1e-4 W/s
    motion = MotionModel(1000.0, 0.01, "compensated")
    costs = motion.costs_from_s((0.0, 0.0), np.array([[6.0, 8.0]]))
    assert costs[0] == pytest.approx(0.02)
    assert ei_per_second(np.array([2e-6]), costs)[0] == pytest.approx(1e-4)


@pytest.mark.parametrize("motion", [None, HS_H, MotionModel(100.0, 0.1071, "compensated")])
def test_prefers_the_nearer_of_two_equal_ei_candidates(motion) -> None:
    # both forward of (50, 50): 2 V and 15 V away
    near, far = (52.0, 50.0), (65.0, 50.0)
    assert _choose([far, near], [1e-6, 1e-6], (50.0, 50.0), motion) == near


def test_prefers_a_forward_move_over_one_that_forces_a_reset() -> None:
    # equal distance (5 V), equal EI: (45, 50) lowers x -> reset via the origin in HS-H
    forward, backward = (55.0, 50.0), (45.0, 50.0)
    assert _choose([backward, forward], [1e-6, 1e-6], (50.0, 50.0), HS_H) == forward
    # compensated (NH) card: the two cost the same, the first maximum wins
    nh = MotionModel(HS_SLEW_V_PER_S, HS_SETTLE_S, "compensated")
    assert _choose([backward, forward], [1e-6, 1e-6], (50.0, 50.0), nh) == backward


def test_pays_a_reset_when_the_gain_is_worth_it() -> None:
    # reset: (70.71 + 67.27 V) / 3317 V/s + 2 x 0.01503 s = 0.0717 s; forward: 5 V / 3317
    # V/s + 0.01503 s = 0.01654 s; the reset is worth it when its EI is > 4.34x larger
    forward, backward = (55.0, 50.0), (45.0, 50.0)
    assert _choose([backward, forward], [4.5e-6, 1e-6], (50.0, 50.0), HS_H) == backward
    assert _choose([backward, forward], [4.2e-6, 1e-6], (50.0, 50.0), HS_H) == forward


def test_plain_ei_ignores_the_cost() -> None:
    near, far = (52.0, 50.0), (65.0, 50.0)
    assert _choose([near, far], [1e-6, 1.1e-6], (50.0, 50.0), HS_H, cost_weighting="none") == far


def test_ei_per_second_threshold_stops() -> None:
    # best EI/s = 1e-6 W / ~0.0156 s = 6.4e-5 W/s; best power 1e-5 W -> 6.4 per second
    points = [(52.0, 50.0)]
    assert _choose(points, [1e-6], (50.0, 50.0), HS_H, min_ei_per_s_rel=5.0) == points[0]
    assert _choose(points, [1e-6], (50.0, 50.0), HS_H, min_ei_per_s_rel=7.0) is None


def test_proximal_weighting_equals_botorchs_proximal_acquisition() -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(40.0, 80.0, size=(12, 2))
    observations = [Observation(x, y, float(np.exp(-((x - 55) ** 2 + (y - 62) ** 2) / 300)))
                    for x, y in points]
    params = CostAwareBOParams(candidate_step_v=5.0, cost_weighting="proximal",
                               proximal_weight=0.3)
    surrogate = Surrogate(((40.0, 80.0), (40.0, 80.0)), params)
    best_f = surrogate.fit(observations)
    ei = surrogate.grid_acquisition(best_f).numpy()
    last = surrogate.unit(np.array(observations[-1][:2]))
    ours = ei * proximal_weight(surrogate.grid.numpy(), last, params.proximal_weight)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericsWarning)
        reference = ProximalAcquisitionFunction(
            ExpectedImprovement(surrogate.model, best_f=best_f),
            proximal_weights=torch.full((2,), params.proximal_weight, dtype=torch.float64),
        )
    with torch.no_grad():
        expected = reference(surrogate.grid.unsqueeze(-2)).numpy()
    np.testing.assert_allclose(ours, expected, rtol=1e-6, atol=1e-15)


@pytest.mark.parametrize("options", [{}, {"cost_weighting": "proximal"}, {"cost_weighting": "none"},
                                     {"min_ei_per_s_rel": 0.01}])
def test_finds_the_gaussian_peak_in_hs_h(options, gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(47.5, 66.2, sigma_v=12.0)
    aligner = make_aligner("cost_aware_bo", options, motion=HS_H)
    trace = aligner.run(stage, seed=0)
    stage.move_to(*trace.final_v)
    assert stage.accuracy() >= 0.95
    assert trace.steps <= aligner.max_steps()


def test_fewer_resets_than_plain_ei_in_an_h_regime(gaussian_stage_factory) -> None:
    def resets(trace) -> int:
        moves = np.array(trace.moves_v)
        return int((np.diff(moves, axis=0) < 0).any(axis=1).sum())

    counts = {}
    for weighting in ("ei_per_second", "none"):
        total = 0
        for peak_v in [(60.0, 60.0), (33.3, 81.7), (97.1, 18.4)]:
            stage = gaussian_stage_factory(*peak_v, sigma_v=12.0)
            trace = make_aligner("cost_aware_bo", {"cost_weighting": weighting},
                                 motion=HS_H).run(stage, seed=0)
            total += resets(trace)
        counts[weighting] = total
    assert counts["ei_per_second"] < counts["none"]


def test_a_seed_reproduces_the_trace(gaussian_stage_factory) -> None:
    runs = [make_aligner("cost_aware_bo", {"n_initial": 8}, motion=HS_H).run(
        gaussian_stage_factory(40.0, 70.0), seed=3) for _ in range(2)]
    assert runs[0].moves_v == runs[1].moves_v and runs[0].powers_w == runs[1].powers_w
