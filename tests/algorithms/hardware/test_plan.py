"""Planning a bench run: the first moves on a dark card, checked against the bench limits."""

from __future__ import annotations

import pytest

from algorithms import make_aligner
from algorithms.errors import StageLimitError
from algorithms.hardware import check_plan, plan_first_moves
from algorithms.hardware.bench import bench_from_mapping


def bench(max_v: float) -> object:
    return bench_from_mapping({
        "piezo": {"resource": "ASRL1::INSTR", "controller_max_v": 150.0, "hard_limit_v": 120.0},
        "meter": {"resource": "USB0::1::INSTR", "wavelength_nm": 1550.0},
        "axes": {"x": {"channel": "x", "max_v": max_v}, "y": {"channel": "y", "max_v": max_v}},
    })


def test_the_seed_sweep_is_the_plan_of_the_gradient_methods() -> None:
    # Paper seed: x over {0, 20, ..., 120} V (in Python's set order) at y = 60 V, before
    # any measurement matters.
    for name in ("fix_grad", "var_grad", "local_bo"):
        assert plan_first_moves(make_aligner(name)) == [
            (x, 60.0) for x in (0.0, 80.0, 100.0, 20.0, 40.0, 120.0, 60.0)]


def test_the_plan_stops_after_the_asked_moves() -> None:
    assert plan_first_moves(make_aligner("ref_coarse"), n_moves=3) == [
        (0.0, 0.0), (0.0, 4.0), (0.0, 8.0)
    ]


def test_a_plan_inside_the_limits_passes_and_one_outside_is_named() -> None:
    narrow = make_aligner("fix_grad", {"seed_grid_v": (0.0, 25.0, 50.0, 75.0, 100.0)})
    check_plan(bench(100.0), plan_first_moves(narrow))
    with pytest.raises(StageLimitError, match=(
        "planned move 6 x=120 V is outside the bench limits 0-100 V of axis x"
    )):
        check_plan(bench(100.0), plan_first_moves(make_aligner("fix_grad")))
