"""Hysteresis-aware move planning, and the gradient aligners' ``plan_moves`` option."""

from __future__ import annotations

import hashlib
import itertools
import json

import numpy as np
import pytest

from algorithms.base import make_aligner
from algorithms.motion import MotionModel
from algorithms.planning import forward_order, lowering_moves, order_cost_s, plan_order
from tests.algorithms.conftest import GaussianStage, Lobe

RESET = MotionModel(slew_v_per_s=3317.0, settle_s=0.01503, hysteresis="reset")
APPROACH = MotionModel(slew_v_per_s=100.0, settle_s=0.1071, hysteresis="approach", margin_v=2.0)
COMPENSATED = MotionModel(slew_v_per_s=3317.0, settle_s=0.01503)


def _non_decreasing(points: np.ndarray) -> bool:
    return bool(np.all(np.diff(points, axis=0) >= 0.0))


def test_lowering_moves_counts_moves_that_lower_x_or_y() -> None:
    # (0,0) -> (1,1) forward, -> (2,0) lowers y, -> (1,3) lowers x, -> (1,3) stays.
    assert lowering_moves([(1, 1), (2, 0), (1, 3), (1, 3)], start_v=(0, 0)) == 2
    assert lowering_moves([(1, 1), (2, 0)]) == 1
    assert lowering_moves([(5, 5)], start_v=(6, 0)) == 1


def test_a_chain_stencil_comes_out_in_non_decreasing_order() -> None:
    chain = np.array([(40.0, 40.0), (60.0, 40.0), (60.0, 60.0), (70.0, 80.0), (70.0, 95.0)])
    shuffled = chain[[3, 0, 4, 2, 1]]
    order = forward_order(shuffled)
    assert _non_decreasing(shuffled[order])
    assert shuffled[order].tolist() == chain.tolist()


def test_a_chain_batch_costs_at_most_one_reset() -> None:
    # Current position above the batch: entering it needs one reset, nothing more.
    batch = np.array([(66.0, 94.0), (34.0, 66.0), (66.0, 66.0)])
    start = (80.0, 120.0)
    assert lowering_moves(batch, start) == 2  # the given order: two resets
    order = plan_order(batch, start, RESET)
    assert lowering_moves(batch[order], start) == 1
    assert _non_decreasing(batch[order])


def test_under_approach_the_planner_is_the_exact_optimum() -> None:
    # A short approach detour can beat a long forward path: no chain rule, just cost.
    batch = np.array([(66.0, 94.0), (34.0, 66.0), (66.0, 66.0), (50.0, 80.0)])
    start = (80.0, 120.0)
    order = plan_order(batch, start, APPROACH)
    costs = [
        order_cost_s(batch, perm, start, APPROACH) for perm in itertools.permutations(range(4))
    ]
    assert order_cost_s(batch, order, start, APPROACH) == pytest.approx(min(costs), rel=1e-12)


def test_the_cardinal_stencil_needs_two_resets_and_the_planner_finds_them() -> None:
    # Hand derivation: (x-d, y) and (x, y-d) are incomparable and neither is
    # >= (x, y), so each starts a chain entered by a reset: two resets at best.
    x, y, d = 60.0, 60.0, 4.0
    stencil = np.array([(x + d, y), (x - d, y), (x, y + d), (x, y - d)])
    order = plan_order(stencil, (x, y), RESET)
    assert lowering_moves(stencil[order], (x, y)) == 2
    best = min(
        order_cost_s(stencil, perm, (x, y), RESET) for perm in itertools.permutations(range(4))
    )
    assert order_cost_s(stencil, order, (x, y), RESET) == pytest.approx(best, rel=1e-12)


def test_a_grid_is_covered_by_as_many_chains_as_its_longest_antichain() -> None:
    # A 3 x 3 grid: the anti-diagonal is an antichain of 3, so 3 chains (2 in-batch resets).
    axis = (20.0, 40.0, 60.0)
    grid = np.array([(gx, gy) for gx in axis for gy in axis])[::-1]
    order = forward_order(grid)
    assert sorted(order) == list(range(9))
    assert lowering_moves(grid[order]) == 2


def test_large_batches_are_never_planned_worse_than_given() -> None:
    rng = np.random.default_rng(7)
    points = rng.uniform(0.0, 120.0, size=(12, 2))
    order = plan_order(points, (0.0, 0.0), RESET)
    assert sorted(order) == list(range(12))
    given = order_cost_s(points, range(12), (0.0, 0.0), RESET)
    assert order_cost_s(points, order, (0.0, 0.0), RESET) <= given


@pytest.mark.parametrize("motion", [None, COMPENSATED], ids=["none", "compensated"])
def test_without_hysteresis_the_given_order_is_kept(motion: MotionModel | None) -> None:
    stencil = [(64.0, 60.0), (56.0, 60.0), (60.0, 64.0), (60.0, 56.0)]
    assert plan_order(stencil, (60.0, 60.0), motion) == [0, 1, 2, 3]


# --- gradient aligners: plan_moves -------------------------------------------

#: Trace digests of the paper-default gradient aligners, computed with the code
#: before ``plan_moves`` existed (same stages as :func:`_stage`). That code visited
#: the seed's X arm in grid order; the defaults now follow the paper's set order,
#: so the digests are checked with ``LISTED_SEED``.
LISTED_SEED = {"seed_x_order": "listed"}
GOLDEN = {
    "fix_grad|60,60|0": "15c1ac09a4653bd1",
    "fix_grad|60,60|2e-07": "4420330c0e20bac2",
    "fix_grad|97,23|0": "06a93118c01d726d",
    "fix_grad|97,23|2e-07": "d2c1731df5824936",
    "fix_grad|12,110|0": "257030c00740e5a5",
    "fix_grad|12,110|2e-07": "728dd2067da13eb5",
    "var_grad|60,60|0": "e2ca901face05d78",
    "var_grad|60,60|2e-07": "edaf3460c8c50592",
    "var_grad|97,23|0": "e0fe266c64f6081a",
    "var_grad|97,23|2e-07": "2e0925cc3683e680",
    "var_grad|12,110|0": "adbc6ab144bb2303",
    "var_grad|12,110|2e-07": "6bd92358350d7ebc",
}


def _stage(peak: tuple[float, float], noise_w: float) -> GaussianStage:
    main = Lobe(peak[0], peak[1], 15.0)
    side = Lobe(peak[0] - 40.0, peak[1] + 30.0, 10.0, 2e-5)
    return GaussianStage([main, side], noise_w=noise_w, seed=4)


def _digest(trace) -> str:
    blob = json.dumps([trace.moves_v, trace.powers_w, trace.measured_at]).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


@pytest.mark.parametrize("key", sorted(GOLDEN))
@pytest.mark.parametrize("motion", [None, RESET], ids=["no-motion", "reset"])
def test_plan_moves_off_leaves_the_traces_bit_identical(key: str, motion) -> None:
    name, peak, noise = key.split("|")
    x_v, y_v = (float(v) for v in peak.split(","))
    aligner = make_aligner(name, LISTED_SEED, motion=motion)
    assert not aligner.regime_aware
    assert _digest(aligner.run(_stage((x_v, y_v), float(noise)))) == GOLDEN[key]


@pytest.mark.parametrize("name", ["fix_grad", "var_grad"])
def test_plan_moves_without_hysteresis_changes_nothing(name: str) -> None:
    for motion in (None, COMPENSATED):
        planned = make_aligner(name, {"plan_moves": True, **LISTED_SEED}, motion=motion)
        assert planned.regime_aware  # the harness hands it each regime's motion
        assert _digest(planned.run(_stage((97.0, 23.0), 2e-7))) == GOLDEN[f"{name}|97,23|2e-07"]


@pytest.mark.parametrize("name", ["fix_grad", "var_grad"])
def test_plan_moves_orders_each_stencil_cheapest_under_reset(name: str) -> None:
    stage = _stage((60.0, 60.0), 0.0)
    trace = make_aligner(name, {"plan_moves": True}, motion=RESET).run(stage)
    paper = make_aligner(name).run(_stage((60.0, 60.0), 0.0))
    # Same decisions (noiseless, no ties): same number of measurements and answer.
    assert trace.steps == paper.steps
    assert trace.final_v == paper.final_v
    moves = np.array(trace.moves_v)
    paper_moves = np.array(paper.moves_v)
    assert RESET.move_times_s(moves, trace.start_v).sum() <= (
        RESET.move_times_s(paper_moves, paper.start_v).sum() + 1e-12
    )
