"""Laws of the timing model (paper Eq. 2-3 and the approach strategy) for all traces.

Hypothesis runs derandomized (a fixed example sequence) with a modest count, so
the suite stays deterministic and fast. Each law follows from the formulas:

* every move costs at least its settle, so times are >= 0;
* a trace's time is the sum of its moves' times, so splitting it at move k
  and timing the tail from move k-1's target gives the same total;
* reset (H) >= approach (A) >= compensated (NH), move by move: the approach
  turn ``a`` lies in the box [0, t] with ``a_i = t_i`` on the axes that do not
  lower, so |t - c| <= |a - c| + |t - a| <= |c| + |t| (checked here for all
  inputs, not assumed), and the settles are 1 <= 1 <= 2;
* with no coordinate lowering every strategy costs the same.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from algorithms.motion import MotionModel
from algorithms.stage import Trace
from tuner.eval.regimes import REGIMES, SECONDS_PER_AU, time_trace

LAWS = settings(derandomize=True, max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])

volts = st.floats(0.0, 120.0, allow_nan=False)
point = st.tuples(volts, volts)
moves = st.lists(point, min_size=1, max_size=25)
regime_name = st.sampled_from(sorted(REGIMES))
slew = st.floats(1.0, 5000.0)
settle = st.floats(0.0, 0.5)
margin = st.floats(0.0, 300.0)


@LAWS
@given(moves, point, regime_name)
def test_every_move_costs_at_least_its_settle(path, start, name) -> None:
    regime = REGIMES[name]
    times = regime.motion.move_times_s(np.array(path), start)
    assert times.shape == (len(path),)
    assert np.all(times >= regime.settle_s - 1e-15)


@LAWS
@given(moves, point, regime_name, st.integers(0, 25))
def test_time_is_additive_over_a_split_of_the_trace(path, start, name, k) -> None:
    model = REGIMES[name].motion
    k = min(k, len(path))
    total = model.move_times_s(np.array(path), start).sum()
    head = model.move_times_s(np.array(path[:k]).reshape(-1, 2), start).sum()
    tail_start = path[k - 1] if k > 0 else start
    tail = model.move_times_s(np.array(path[k:]).reshape(-1, 2), tail_start).sum()
    assert np.isclose(head + tail, total, rtol=1e-12, atol=1e-12)


@LAWS
@given(moves, point, slew, settle, margin)
def test_reset_never_below_approach_never_below_compensated(path, start, v, s, m) -> None:
    targets = np.array(path)
    nh = MotionModel(v, s, "compensated").move_times_s(targets, start)
    ap = MotionModel(v, s, "approach", m).move_times_s(targets, start)
    h = MotionModel(v, s, "reset").move_times_s(targets, start)
    tol = 1e-9 * (1.0 + h)
    assert np.all(nh <= ap + tol)
    assert np.all(ap <= h + tol)


@LAWS
@given(point, st.lists(st.tuples(st.floats(0.0, 20.0), st.floats(0.0, 20.0)), max_size=10),
       slew, settle, margin)
def test_forward_moves_cost_the_same_under_every_strategy(start, steps, v, s, m) -> None:
    xs, ys = start
    path = []
    for dx, dy in steps:  # never lowering a coordinate
        xs, ys = xs + dx, ys + dy
        path.append((xs, ys))
    targets = np.array(path).reshape(-1, 2)
    times = [MotionModel(v, s, h, m if h == "approach" else 0.0).move_times_s(targets, start)
             for h in ("compensated", "approach", "reset")]
    assert np.allclose(times[0], times[1]) and np.allclose(times[0], times[2])
    expected = [np.hypot(b[0] - a[0], b[1] - a[1]) / v + s
                for a, b in zip([start, *path[:-1]], path)]
    assert np.allclose(times[0], expected)


@LAWS
@given(moves, st.sampled_from(["HS-H", "LS-NH", "HS-A"]), st.floats(0.0, 0.01))
def test_time_trace_is_motion_plus_compute_in_both_units(path, name, per_move_s) -> None:
    trace = Trace(start_v=(0.0, 0.0))
    trace.moves_v.extend(path)
    regime = REGIMES[name]
    timing = time_trace(trace, regime, "fixed", per_move_s)
    motion = regime.motion.move_times_s(np.array(path), (0.0, 0.0)).sum()
    assert np.isclose(timing.motion_s, motion)
    assert np.isclose(timing.compute_s, per_move_s * len(path))
    assert np.isclose(timing.time_au * SECONDS_PER_AU, timing.motion_s + timing.compute_s)
    assert time_trace(trace, regime, "excluded").compute_s == 0.0
