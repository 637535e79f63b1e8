"""Render the eight bundled scans as a 2 x 4 grid of power heatmaps (dBm).

Usage: ``.venv/bin/python docs/plot_scans.py [OUT.png]`` (default
``docs/bundled_scans.png``). Reads the CSVs in ``tuner/data`` and labels each
panel with the knobs of its :data:`tuner.sim.synthetic.BUNDLED_SPECS` entry.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tuner.sim.scans import Scan, bundled_scans_dir, read_scan  # noqa: E402
from tuner.sim.synthetic import BUNDLED_SPECS, ScanSpec  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parent / "bundled_scans.png"
#: Colour range of every panel in dBm, so the panels compare directly.
DBM_RANGE = (-62.0, -10.0)
#: Linear contours drawn on each panel, relative to the scan's maximum power.
CONTOUR_LEVELS = (0.3, 0.6, 0.8, 0.95)


def power_dbm(power_w: np.ndarray) -> np.ndarray:
    """Optical power in dBm (``10 log10(P / 1 mW)``); 0 W maps to -inf."""
    with np.errstate(divide="ignore"):
        return 10.0 * np.log10(np.asarray(power_w, dtype=float) / 1e-3)


def knob_title(spec: ScanSpec) -> str:
    """Two short lines naming the scan's main knobs."""
    line1 = (f"{spec.name}: MFD {spec.mfd_um:g} um, e {spec.ellipticity:g}, "
             f"rot {spec.rotation_deg:g} deg")
    lobe = spec.secondary_lobe
    lobe_text = f", lobe {lobe.amplitude_rel:.0%}" if lobe is not None else ""
    line2 = (f"peak ({spec.peak_x_v:g}, {spec.peak_y_v:g}) V, skew {spec.asymmetry:g}, "
             f"ripple {spec.ripple_depth:.0%}/{spec.ripple_period_v:g} V{lobe_text}")
    return f"{line1}\n{line2}"


def plot_panel(ax: plt.Axes, scan: Scan, spec: ScanSpec) -> matplotlib.image.AxesImage:
    """Draw one scan as a heatmap on its raster; mark the spec's peak."""
    xs_v, ys_v = np.unique(scan.x_v), np.unique(scan.y_v)
    grid = np.full((ys_v.size, xs_v.size), np.nan)
    grid[np.searchsorted(ys_v, scan.y_v), np.searchsorted(xs_v, scan.x_v)] = power_dbm(
        scan.power_w
    )
    half_x, half_y = 0.5 * np.diff(xs_v).min(), 0.5 * np.diff(ys_v).min()
    image = ax.imshow(
        grid, origin="lower", cmap="viridis", vmin=DBM_RANGE[0], vmax=DBM_RANGE[1],
        extent=(xs_v[0] - half_x, xs_v[-1] + half_x, ys_v[0] - half_y, ys_v[-1] + half_y),
    )
    linear = np.full_like(grid, np.nan)
    linear[np.searchsorted(ys_v, scan.y_v), np.searchsorted(xs_v, scan.x_v)] = scan.power_w
    ax.contour(xs_v, ys_v, linear / np.nanmax(linear), levels=CONTOUR_LEVELS,
               colors="white", linewidths=0.6)
    ax.plot(spec.peak_x_v, spec.peak_y_v, marker="+", color="red", markersize=10)
    ax.set_title(knob_title(spec), fontsize=7.5)
    ax.set_xlabel("x (V)", fontsize=8)
    ax.set_ylabel("y (V)", fontsize=8)
    ax.tick_params(labelsize=7)
    return image


def render(out: Path = DEFAULT_OUT) -> Path:
    """Render the grid of bundled scans to ``out`` (PNG) and return the path."""
    folder = bundled_scans_dir()
    fig, axes = plt.subplots(2, 4, figsize=(17, 8.6), constrained_layout=True)
    for ax, spec in zip(axes.ravel(), BUNDLED_SPECS):
        scan = read_scan(folder / f"{spec.name}.csv")
        image = plot_panel(ax, scan, spec)
        fig.colorbar(image, ax=ax, shrink=0.85, label="power (dBm)")
    fig.suptitle(
        "Bundled synthetic loopback scans (31 x 31 at 4 V; + = spec peak; "
        "white: 30/60/80/95 % of max, linear)"
    )
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


if __name__ == "__main__":
    print(render(Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_OUT))
