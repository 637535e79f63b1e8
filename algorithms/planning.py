"""Hysteresis-aware ordering of a batch of moves (stencils, scan lines).

In the H regimes every move that lowers x or y costs a reset (or an approach
detour, :mod:`algorithms.motion`), so the order in which a batch of points is
visited matters. A *chain* is a sequence whose x and y never decrease; visiting
a chain costs at most one reset (the move into its first point).

- :func:`forward_order` is pure geometry: it covers the batch with as few
  chains as a greedy pass finds (lexicographic sort, then repeatedly the
  longest run whose y never decreases), chains visited one after the other;
  a batch that is a chain costs at most one reset.
- :func:`plan_order` picks the cheapest visiting order under a
  :class:`~algorithms.motion.MotionModel`: every permutation for small batches
  (exact), else the cheaper of the given and the forward order. Without a
  model, or with hysteresis ``"compensated"``, the given order is kept (so
  callers' traces stay unchanged where planning cannot save anything).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from algorithms.motion import MotionModel

#: Largest batch ordered by exhaustive search over permutations (7! = 5040).
EXACT_MAX_POINTS = 7

Point = tuple[float, float]


def _as_points(points_v: Sequence[Point] | np.ndarray) -> np.ndarray:
    array = np.asarray(points_v, dtype=float).reshape(-1, 2)
    return array


def lowering_moves(points_v: Sequence[Point] | np.ndarray, start_v: Point | None = None) -> int:
    """Number of moves in the visiting sequence that lower x or y (resets in H regimes).

    Args:
        points_v: ``(n, 2)`` points in visiting order, volts.
        start_v: position before the first move (``None``: the first move is free).
    """
    array = _as_points(points_v)
    if start_v is not None:
        array = np.vstack([np.asarray(start_v, dtype=float).reshape(1, 2), array])
    if len(array) < 2:
        return 0
    return int(np.any(np.diff(array, axis=0) < 0.0, axis=1).sum())


def _longest_non_decreasing(values: list[float]) -> list[int]:
    """Positions of one longest non-decreasing subsequence of ``values`` (O(n^2), small n)."""
    n = len(values)
    length = [1] * n
    previous = [-1] * n
    for j in range(n):
        for i in range(j):
            if values[i] <= values[j] and length[i] + 1 > length[j]:
                length[j], previous[j] = length[i] + 1, i
    end = max(range(n), key=lambda k: (length[k], -k))
    chain = []
    while end != -1:
        chain.append(end)
        end = previous[end]
    return chain[::-1]


def forward_order(
    points_v: Sequence[Point] | np.ndarray, start_v: Point | None = None
) -> list[int]:
    """Indices visiting ``points_v`` as a few chains (x and y non-decreasing in each).

    Args:
        points_v: ``(n, 2)`` points, volts, any order.
        start_v: the current position: a chain whose first point does not lower
            either coordinate from it goes first (its entry costs no reset).

    Returns:
        A permutation of ``range(n)``; a batch that is a chain comes out in
        non-decreasing order (at most one reset, the entry).
    """
    array = _as_points(points_v)
    remaining = sorted(range(len(array)), key=lambda i: (array[i, 0], array[i, 1], i))
    chains: list[list[int]] = []
    while remaining:
        picked = _longest_non_decreasing([float(array[i, 1]) for i in remaining])
        chains.append([remaining[k] for k in picked])
        taken = set(picked)
        remaining = [i for k, i in enumerate(remaining) if k not in taken]
    if start_v is not None:
        start = np.asarray(start_v, dtype=float)
        free = [c for c in chains if np.all(array[c[0]] >= start)]
        if free:
            first = max(free, key=len)
            chains.remove(first)
            chains.insert(0, first)
    return [i for chain in chains for i in chain]


def _cost_matrix_s(motion: MotionModel, start: np.ndarray, array: np.ndarray) -> np.ndarray:
    """``(n + 1, n)`` move times: row 0 from ``start``, row ``i + 1`` from point ``i``."""
    origins = np.vstack([start.reshape(1, 2), array])
    return np.vstack([motion.costs_from_s(tuple(o), array) for o in origins])


def order_cost_s(
    points_v: Sequence[Point] | np.ndarray, order: Sequence[int], start_v: Point,
    motion: MotionModel,
) -> float:
    """Motion time (s) of visiting ``points_v`` in ``order`` from ``start_v`` under ``motion``."""
    array = _as_points(points_v)[list(order)]
    return float(motion.move_times_s(array, start_v).sum())


def plan_order(
    points_v: Sequence[Point] | np.ndarray,
    start_v: Point,
    motion: MotionModel | None,
    end_v: Point | None = None,
) -> list[int]:
    """The cheapest visiting order of a batch under ``motion``.

    Args:
        points_v: ``(n, 2)`` points, volts, in the caller's preferred order.
        start_v: the current stage position, volts.
        motion: the card's motion model; ``None`` or ``"compensated"`` keeps
            the given order (no order is cheaper by more than the path length,
            and callers' traces stay as they were).
        end_v: where the stage goes after the batch, if known or expected (a
            stencil's centre: the next batch is built around it); the move
            there is counted, so the batch does not end far past it.

    Returns:
        A permutation of ``range(n)``. For ``n <= EXACT_MAX_POINTS`` it is the
        exact optimum (ties keep the earliest permutation, the given order
        first); above that the cheaper of the given and :func:`forward_order`.
    """
    array = _as_points(points_v)
    n = len(array)
    identity = list(range(n))
    if motion is None or motion.hysteresis == "compensated" or n < 2:
        return identity
    start = np.asarray(start_v, dtype=float)
    costs = _cost_matrix_s(motion, start, array)
    if end_v is None:
        after = np.zeros(n)
    else:
        after = np.array([motion.costs_from_s(tuple(q), np.asarray([end_v]))[0] for q in array])
    if n <= EXACT_MAX_POINTS:
        perms = np.array(list(itertools.permutations(range(n))), dtype=int)
        total = costs[0, perms[:, 0]] + after[perms[:, -1]]
        for k in range(1, n):
            total = total + costs[perms[:, k - 1] + 1, perms[:, k]]
        best = int(np.argmin(total))  # first minimum: the identity wins ties
        return perms[best].tolist()
    candidates = [identity, forward_order(array, tuple(start))]
    totals = [
        costs[0, c[0]] + sum(costs[c[k - 1] + 1, c[k]] for k in range(1, n)) + after[c[-1]]
        for c in candidates
    ]
    return candidates[int(np.argmin(totals))]


__all__ = [
    "EXACT_MAX_POINTS",
    "forward_order",
    "lowering_moves",
    "order_cost_s",
    "plan_order",
]
