"""Window classes on hand-made windows."""

from __future__ import annotations

import pytest

from tuner.eval.windows import scan_floor_w, window_class


@pytest.mark.parametrize(
    ("window_max_w", "expected"),
    [
        (100e-9, "lit"),  # the scan's peak itself
        (10e-9, "lit"),  # exactly 10 % of the peak
        (9.9e-9, "ambiguous"),  # just under 10 %
        (0.99e-9, "dark"),  # under 1 % of the peak and under 3x the 0.5 nW floor
    ],
)
def test_window_class_against_peak_and_floor(window_max_w: float, expected: str) -> None:
    assert window_class(window_max_w, scan_peak_w=100e-9, scan_floor_w=0.5e-9) == expected


def test_a_window_under_one_percent_but_above_three_floors_is_ambiguous() -> None:
    # 0.9 nW < 1 % of 100 nW, but the floor is 0.2 nW: 0.9 nW > 3 x 0.2 nW.
    assert window_class(0.9e-9, scan_peak_w=100e-9, scan_floor_w=0.2e-9) == "ambiguous"


def test_scan_floor_is_the_fifth_percentile() -> None:
    readings = [float(i) for i in range(101)]  # 0..100
    assert scan_floor_w(readings) == pytest.approx(5.0)


def test_scan_floor_refuses_no_readings() -> None:
    with pytest.raises(ValueError, match="at least one reading"):
        scan_floor_w([])
