"""Figures: data profiles (paper Figures 9-10) and search paths (paper Figure 8).

The curves drawn are :func:`tuner.eval.profiles.data_profile`'s, so a figure and
the numbers beside it never disagree.

Figures are built on :class:`matplotlib.figure.Figure` directly (Agg canvas), never
through ``pyplot``, so no global figure state leaks; PNGs are written atomically
(a temporary file in the target folder, then :func:`os.replace`).
"""

from __future__ import annotations

import math
import os
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from algorithms.files import atomic_write
from tuner.eval.profiles import (
    PAPER_ORDER,
    ProfileBy,
    data_profile,
    display_name,
    order_algorithms,
    order_regimes,
    problem_counts,
)

#: Panel order of the paper's Figure 10: (a) LS-H, (b) HS-H, (c) LS-NH, (d) HS-NH.
FIGURE10_REGIMES: tuple[str, ...] = ("LS-H", "HS-H", "LS-NH", "HS-NH")
_BUDGET_LABELS = {
    "steps": "Budget (measurement steps)",
    "time_s": "Alignment time (s)",
    "time_au": "Alignment time (a.u.)",
}
#: At most this many aligners in one search-paths figure (a 3 x 4 grid: nine and more).
_MAX_PANELS = 12


def algorithm_colour(algorithm: str) -> tuple[float, float, float, float]:
    """A colour per aligner that is the same in every figure and every run.

    The paper's seven aligners take the first seven ``tab10`` colours in the
    paper's order; any other name takes a ``tab20`` colour chosen by a CRC32 of
    the name (stable across processes, unlike :func:`hash`).
    """
    if algorithm in PAPER_ORDER:
        return colormaps["tab10"](PAPER_ORDER.index(algorithm))
    return colormaps["tab20"](zlib.crc32(algorithm.encode()) % 20)


def save_png(fig: Figure, path: str | os.PathLike[str], dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` as PNG atomically; return the path.

    The parent folder is created when missing.
    """
    FigureCanvasAgg(fig)
    target = atomic_write(path, lambda stream: fig.savefig(stream, format="png", dpi=dpi))
    return target


# ----------------------------------------------------------------------------- data profiles


def _panel_regimes(results: pd.DataFrame) -> list[str]:
    present = set(results["regime"])
    ordered = [r for r in FIGURE10_REGIMES if r in present]
    return ordered + [r for r in order_regimes(present) if r not in ordered]


def _profile_panel(
    ax: Axes,
    profile: pd.DataFrame,
    algorithms: Sequence[str],
    regime: str,
    n_problems: int,
    by: str,
    bounds_au: tuple[float, float] | None,
) -> None:
    """One regime's curves: the exact step functions of :func:`data_profile`."""
    panel = profile[profile["regime"] == regime]
    budgets = panel["budget"].to_numpy(float)
    positive = budgets[budgets > 0]
    low = positive.min() / 1.5 if positive.size else 1.0
    high = positive.max() * 1.5 if positive.size else 10.0
    if bounds_au is not None:
        low, high = min(low, bounds_au[0] / 1.5), max(high, bounds_au[1] * 1.5)
    for algorithm in algorithms:
        curve = panel[panel["algorithm"] == algorithm]
        fraction = curve["fraction"].to_numpy(float)
        x = np.concatenate([[low], np.maximum(curve["budget"].to_numpy(float), low), [high]])
        y = np.concatenate([[0.0], fraction, fraction[-1:] if fraction.size else [0.0]])
        ax.step(
            x, y, where="post", color=algorithm_colour(algorithm),
            label=display_name(algorithm), linewidth=1.6,
        )
    if bounds_au is not None:
        for bound in bounds_au:
            ax.axvline(bound, color="grey", linestyle=":", linewidth=1.0)
    ax.set_xscale("log")
    ax.set_xlim(low, high)
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{regime} ({n_problems} problems)")
    ax.set_xlabel(_BUDGET_LABELS[by])
    ax.set_ylabel("Fraction of problems solved")
    ax.grid(True, which="both", alpha=0.3)


def plot_data_profiles(
    results: pd.DataFrame,
    path: str | os.PathLike[str],
    by: ProfileBy = "time_au",
    title: str | None = None,
    bounds_au: Mapping[str, tuple[float, float]] | None = None,
) -> Path:
    """Data profiles of every aligner, one panel per regime (paper Figure 10).

    Args:
        results: the benchmark's results frame.
        path: PNG file to write.
        by: budget axis: ``"steps"``, ``"time_s"`` or ``"time_au"`` (log scale).
        title: figure title; default names the budget.
        bounds_au: ``{regime: (low_au, high_au)}`` score bounds drawn as dotted
            lines on ``time_au`` panels (e.g. ``DEFAULT_SCORE_BOUNDS_AU``).

    Returns:
        The written path.
    """
    if by not in _BUDGET_LABELS:
        raise ValueError(f"by={by!r}; expected one of {sorted(_BUDGET_LABELS)}")
    regimes = _panel_regimes(results)
    if not regimes:
        raise ValueError("results frame holds no rows to plot")
    profile = data_profile(results, by)
    n_problems = problem_counts(results)
    algorithms = order_algorithms(results["algorithm"])
    cols = 2 if len(regimes) > 1 else 1
    rows = math.ceil(len(regimes) / cols)
    fig = Figure(figsize=(6.0 * cols, 4.2 * rows + 0.8), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax, regime in zip(axes, regimes):
        bounds = bounds_au.get(regime) if bounds_au is not None and by == "time_au" else None
        _profile_panel(ax, profile, algorithms, regime, int(n_problems[regime]), by, bounds)
    for ax in axes[len(regimes):]:
        ax.set_visible(False)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 4))
    fig.suptitle(title or f"Data profiles: fraction solved vs {_BUDGET_LABELS[by].lower()}")
    return save_png(fig, path)


# ----------------------------------------------------------------------------- search paths


def _path_panel(
    ax: Axes,
    surface_t: np.ndarray,
    extent: tuple[float, float, float, float],
    name: str,
    points_v: np.ndarray,
    powers_w: np.ndarray | None,
) -> None:
    ax.imshow(surface_t, origin="lower", extent=extent, cmap="gray", interpolation="nearest")
    if len(points_v):
        colour = powers_w if powers_w is not None else np.arange(len(points_v))
        cmap = "viridis" if powers_w is not None else "plasma"
        ax.plot(points_v[:, 0], points_v[:, 1], color="white", linewidth=0.4, alpha=0.5)
        ax.scatter(points_v[:, 0], points_v[:, 1], c=colour, cmap=cmap, s=9, zorder=3)
        ax.plot(
            points_v[-1, 0], points_v[-1, 1], marker="*", color="red", markersize=13,
            markeredgecolor="white", zorder=4, linestyle="none",
        )
    ax.set_title(f"{display_name(name)} ({len(points_v)} moves)")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("x (V)")
    ax.set_ylabel("y (V)")


def _powers_for(
    measured_powers: Mapping[str, Sequence[float]] | None, name: str, n: int
) -> np.ndarray | None:
    if measured_powers is None or name not in measured_powers:
        return None
    powers = np.asarray(measured_powers[name], dtype=float)
    if powers.shape != (n,):
        raise ValueError(
            f"measured_powers[{name!r}] has {powers.size} values; expected {n}, one per point"
        )
    return powers


def plot_search_paths(
    surface_grid_w: np.ndarray,
    paths: Mapping[str, Sequence[tuple[float, float]]],
    path: str | os.PathLike[str],
    measured_powers: Mapping[str, Sequence[float]] | None = None,
    title: str = "Search paths on one scenario",
    window_v: tuple[float, float] = (0.0, 120.0),
) -> Path:
    """Each aligner's path over the window's ground-truth power map (paper Figure 8).

    Args:
        surface_grid_w: ``(nx, ny)`` ground-truth power in watts, indexed
            ``grid[ix, iy]`` with x first, grid points evenly spread over
            ``window_v`` (121 x 121 at 1 V for the default window).
        paths: ``{aligner: [(x_v, y_v), ...]}`` in order, the final point last;
            at most 12 aligners (up to 4 per row).
        path: PNG file to write.
        measured_powers: optional ``{aligner: [power_w, ...]}``, one per point;
            those aligners' points are coloured by power, the others by order.
        title: figure title.
        window_v: ``(low, high)`` volts of the first and last grid points.

    Returns:
        The written path.
    """
    grid = np.asarray(surface_grid_w, dtype=float)
    if grid.ndim != 2 or min(grid.shape) < 2:
        raise ValueError(f"surface_grid_w must be a 2-D grid, got shape {grid.shape}")
    if not 0 < len(paths) <= _MAX_PANELS:
        raise ValueError(f"paths holds {len(paths)} aligners; expected 1 to {_MAX_PANELS}")
    low_v, high_v = window_v
    half_x = (high_v - low_v) / (grid.shape[0] - 1) / 2
    half_y = (high_v - low_v) / (grid.shape[1] - 1) / 2
    extent = (low_v - half_x, high_v + half_x, low_v - half_y, high_v + half_y)
    cols = min(len(paths), 4)
    rows = math.ceil(len(paths) / cols)
    fig = Figure(figsize=(3.6 * cols, 3.6 * rows + 0.5), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax, name in zip(axes, order_algorithms(paths)):
        points = np.asarray(paths[name], dtype=float).reshape(-1, 2)
        powers = _powers_for(measured_powers, name, len(points))
        _path_panel(ax, grid.T, extent, name, points, powers)
    for ax in axes[len(paths):]:
        ax.set_visible(False)
    fig.suptitle(title)
    return save_png(fig, path)


# ----------------------------------------------------------------------------- array paths


def plot_array_paths(
    die: object,
    paths: Mapping[str, Sequence[Sequence[float]]],
    path: str | os.PathLike[str],
    title: str | None = None,
) -> Path:
    """Each array aligner's path on one die in x, y and tilt, and its worst channel.

    Panels: x-y (y the mean of Y1 and Y2), y-tilt, x-tilt, with the pose that
    maximises the worst channel starred, and the worst channel's true power (%
    of its own maximum) after each move.

    Args:
        die: the :class:`tuner.sim.array_card.ArrayDie` the paths ran on.
        paths: ``{aligner: [(x_v, y1_v, y2_v), ...]}`` in order.
        path: PNG file to write.
        title: figure title; default names the die, its design and rotation.

    Returns:
        The written path.
    """
    if not paths:
        raise ValueError("paths is empty; expected at least one aligner's moves")
    truth = die.truth  # type: ignore[attr-defined]
    geometry = die.geometry  # type: ignore[attr-defined]
    fig = Figure(figsize=(15, 4.6), layout="constrained")
    axes = fig.subplots(1, 4)
    best_x, best_y, best_d = truth.best_pose_v
    for name in order_algorithms(paths):
        moves = np.asarray(paths[name], dtype=float).reshape(-1, 3)
        x, y, d = moves[:, 0], 0.5 * (moves[:, 1] + moves[:, 2]), moves[:, 2] - moves[:, 1]
        tilt = np.array([geometry.tilt_rad(v) * 1e3 for v in d])
        colour = algorithm_colour(name)
        axes[0].plot(x, y, "-o", ms=2.5, lw=0.8, color=colour,
                     label=f"{display_name(name)} ({len(moves)} moves)")
        axes[1].plot(y, tilt, "-o", ms=2.5, lw=0.8, color=colour)
        axes[2].plot(x, tilt, "-o", ms=2.5, lw=0.8, color=colour)
        poses = np.column_stack([x, y, d])
        worst = (die.readings_at_poses_w(poses)  # type: ignore[attr-defined]
                 / np.asarray(truth.own_max_w)).min(axis=1)
        axes[3].plot(np.arange(1, len(moves) + 1), 100 * worst, "-", lw=1.0, color=colour)
    best_tilt = geometry.tilt_rad(best_d) * 1e3
    for ax, (a, b) in zip(axes[:3], [(best_x, best_y), (best_y, best_tilt), (best_x, best_tilt)]):
        ax.plot([a], [b], "k*", ms=12, label="best worst-channel pose")
    axes[0].set(xlabel="x (V)", ylabel="y = (y1 + y2) / 2 (V)", title="x-y")
    axes[1].set(xlabel="y (V)", ylabel="tilt (mrad)", title="y-tilt")
    axes[2].set(xlabel="x (V)", ylabel="tilt (mrad)", title="x-tilt")
    axes[3].set(xlabel="move", ylabel="worst channel (% of own max)", ylim=(0, 102),
                title="worst channel after each move")
    axes[3].axhline(95, color="grey", lw=0.8, ls="--")
    axes[0].legend(fontsize=7, loc="best")
    rotation_mrad = die.die_rotation_rad * 1e3  # type: ignore[attr-defined]
    name = f"{die.die_id} ({die.design}"  # type: ignore[attr-defined]
    fig.suptitle(title or (
        f"{name}, die rotation {rotation_mrad:+.2f} mrad, "
        f"{geometry.channels} readings): search paths in x, y and tilt"), fontsize=10)
    return save_png(fig, path)
