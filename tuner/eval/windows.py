"""The class of a window from its ground truth: lit, dark or ambiguous.

A window is judged against the scan it was cut from, never shown to an aligner:

- ``lit``: the window's ground-truth maximum is at least :data:`LIT_FRACTION` of
  the scan's brightest reading (there is light to align on);
- ``dark``: below :data:`DARK_FRACTION` of it *and* below :data:`DARK_FLOOR_FACTOR`
  times the scan's floor (the window's "maximum" is a bump of the floor);
- ``ambiguous``: anything in between.

The floor of a scan is a low percentile of its readings
(:data:`FLOOR_PERCENTILE`), robust to the peak and to a few low outliers.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: A window is lit when its maximum reaches this fraction of the scan's peak.
LIT_FRACTION = 0.10
#: A window is dark when its maximum is below this fraction of the scan's peak ...
DARK_FRACTION = 0.01
#: ... and below this many times the scan's floor.
DARK_FLOOR_FACTOR = 3.0
#: Percentile of a scan's readings taken as its floor.
FLOOR_PERCENTILE = 5.0

WINDOW_CLASSES: tuple[str, ...] = ("lit", "dark", "ambiguous")


def scan_floor_w(power_w: Sequence[float] | np.ndarray) -> float:
    """The floor of a scan in watts: the :data:`FLOOR_PERCENTILE` percentile of its readings.

    Args:
        power_w: the scan's readings in watts (any shape).

    Raises:
        ValueError: no readings.
    """
    values = np.asarray(power_w, dtype=float).ravel()
    if values.size == 0:
        raise ValueError("a scan floor needs at least one reading, got none")
    return float(np.percentile(values, FLOOR_PERCENTILE))


def window_class(window_max_w: float, scan_peak_w: float, scan_floor_w: float) -> str:
    """Classify a window as ``lit``, ``dark`` or ``ambiguous`` (see the module docstring).

    Args:
        window_max_w: the maximum of the window's ground-truth grid in watts.
        scan_peak_w: the brightest reading of the scan the window was cut from, in watts.
        scan_floor_w: that scan's floor in watts (:func:`scan_floor_w`).
    """
    if window_max_w >= LIT_FRACTION * scan_peak_w:
        return "lit"
    if (
        window_max_w < DARK_FRACTION * scan_peak_w
        and window_max_w < DARK_FLOOR_FACTOR * scan_floor_w
    ):
        return "dark"
    return "ambiguous"
