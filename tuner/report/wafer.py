"""Wafer reports: die maps of alignment time, final coupling and the predictor's error.

One PNG per wafer (three panels, each die a cell at its ``(col, row)``; dies
the aligner failed are outlined in red), plus the CSV files of a campaign.
Figures use :class:`matplotlib.figure.Figure` directly (no pyplot state) and
are written atomically (:func:`tuner.report.plots.save_png`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from tuner.report.plots import save_png

#: Panels of a wafer map: (column, title, colour map).
MAP_PANELS = (
    ("time_au", "alignment time (a.u.)", "viridis"),
    ("accuracy", "final coupling / max", "magma"),
    ("pred_error_v", "prediction error (V)", "cividis"),
)


def die_grid(dies: pd.DataFrame, column: str) -> np.ndarray:
    """``column`` on the die grid, ``grid[row, col]`` (NaN where there is no die)."""
    grid = np.full((int(dies["row"].max()) + 1, int(dies["col"].max()) + 1), np.nan)
    grid[dies["row"].to_numpy(int), dies["col"].to_numpy(int)] = dies[column].to_numpy(float)
    return grid


def wafer_map_figure(dies: pd.DataFrame, title: str) -> Figure:
    """The three-panel die map of one wafer's rows of ``dies.csv``."""
    fig = Figure(figsize=(13.5, 4.6), layout="constrained")
    failed = dies[~dies["success"].astype(bool)]
    for k, (column, label, cmap) in enumerate(MAP_PANELS):
        ax = fig.add_subplot(1, len(MAP_PANELS), k + 1)
        grid = die_grid(dies, column)
        if column == "accuracy":
            image = ax.imshow(grid, cmap=cmap, vmin=min(0.9, np.nanmin(grid)), vmax=1.0)
        else:
            image = ax.imshow(grid, cmap=cmap)
        for _, die in failed.iterrows():
            ax.add_patch(Rectangle((die["col"] - 0.5, die["row"] - 0.5), 1, 1,
                                   fill=False, edgecolor="red", linewidth=1.5))
        ax.set_title(label)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(image, ax=ax, shrink=0.8)
    fig.suptitle(title)
    return fig


def write_wafer_maps(dies: pd.DataFrame, out_dir: Path) -> list[Path]:
    """``out_dir/wafer_map_w<k>.png`` for each wafer (and each algorithm/regime/prior)."""
    paths = []
    keys = ["algorithm", "regime", "prior", "wafer"]
    groups = list(dies.groupby(keys, sort=False))
    for key, group in groups:
        algorithm, regime, prior, wafer = key
        suffix = f"w{wafer}" if len(groups) == len({k[3] for k, _ in groups}) else (
            f"{algorithm}_{regime}_{prior}_w{wafer}")
        total = group["time_au"].sum()
        failures = int((~group["success"].astype(bool)).sum())
        title = (f"{algorithm}, {regime}, prior {prior}, wafer {wafer}: {len(group)} dies, "
                 f"{total:.1f} a.u., {failures} failed")
        paths.append(save_png(wafer_map_figure(group, title), out_dir / f"wafer_map_{suffix}.png"))
    return paths
