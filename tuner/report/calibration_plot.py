"""The figure of a timing calibration: latency against path length, and the residuals."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tuner.eval.motion_fit import MotionFit, MoveSample, path_terms
from tuner.report.plots import save_png


def plot_motion_fit(
    samples: Sequence[MoveSample], fit: MotionFit, path: str | os.PathLike[str],
    title: str = "",
) -> Path:
    """Left: each move's latency (ms) against its path length under the fitted strategy,
    with the fitted lines for one and two settles; right: the residuals (ms) against the
    fitted latency, outliers marked. Written atomically as PNG."""
    from_v = np.array([s.from_v for s in samples], dtype=float).reshape(-1, 2)
    to_v = np.array([s.to_v for s in samples], dtype=float).reshape(-1, 2)
    latency_ms = 1e3 * np.array([s.latency_s for s in samples], dtype=float)
    distance_v, settles = path_terms(from_v, to_v, fit.hysteresis, fit.margin_v)
    fig = Figure(figsize=(10.0, 4.2))
    FigureCanvasAgg(fig)
    left, right = fig.subplots(1, 2)
    inlier = ~fit.outlier
    for n_settles, marker in ((1.0, "o"), (2.0, "s")):
        chosen = settles == n_settles
        if not chosen.any():
            continue
        label = "1 settle" if n_settles == 1 else "2 settles (reset)"
        left.scatter(distance_v[chosen & inlier], latency_ms[chosen & inlier], s=14,
                     marker=marker, label=label)
        line_v = np.linspace(0.0, float(distance_v.max()) * 1.02, 50)
        left.plot(line_v, 1e3 * (line_v / fit.slew_v_per_s + n_settles * fit.settle_s),
                  lw=1.0, color="black")
    if fit.outlier.any():
        left.scatter(distance_v[fit.outlier], latency_ms[fit.outlier], s=30, marker="x",
                     color="red", label="outlier (left out)")
    left.set_xlabel("path length (V)")
    left.set_ylabel("move latency (ms)")
    left.legend(fontsize=8)
    left.set_title(f"slew {fit.slew_v_per_s:.4g} V/s, settle {fit.settle_s * 1e3:.3g} ms "
                   f"({fit.hysteresis})", fontsize=9)
    residual_ms = 1e3 * fit.residuals_s
    right.axhline(0.0, color="black", lw=0.8)
    right.scatter(1e3 * fit.predicted_s[inlier], residual_ms[inlier], s=14)
    if fit.outlier.any():
        right.scatter(1e3 * fit.predicted_s[fit.outlier], residual_ms[fit.outlier], s=30,
                      marker="x", color="red")
    right.set_xlabel("fitted latency (ms)")
    right.set_ylabel("residual: measured - fitted (ms)")
    right.set_title(f"residual RMS {fit.rms_residual_s * 1e3:.3g} ms, "
                    f"{fit.n_outliers} outliers of {fit.n_moves}", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_png(fig, path)
