"""Peak-Fit's geometry and fit: the first-light grid and the log-quadratic model.

Log power near a coupling peak is close to a quadratic in the two drive
voltages (a rotated 2-D Gaussian). :func:`fit_log_quadratic` fits it by
weighted least squares, :func:`fit_is_trusted` and :func:`fit_disagreement`
judge it, :func:`maximise_in_box` takes the trust-region step. The grid
helpers lay out Peak-Fit's first-light grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from algorithms.stage import Observation


def grid_points_v(spacing_v: float, bounds_v: tuple[float, float]) -> list[tuple[float, float]]:
    """A square grid of about ``spacing_v`` (V) over the window, half a cell in from the edges."""
    low, high = bounds_v
    n = max(1, math.ceil((high - low) / spacing_v - 1e-9))
    pitch = (high - low) / n
    axis = [low + (i + 0.5) * pitch for i in range(n)]
    return [(x, y) for y in axis for x in axis]


def centre_out(points: list[tuple[float, float]], bounds_v: tuple[float, float]):
    """``points`` sorted by distance from the window centre (then angle): a square spiral."""
    c = 0.5 * (bounds_v[0] + bounds_v[1])
    return sorted(points, key=lambda p: (round(max(abs(p[0] - c), abs(p[1] - c)), 6),
                                         math.atan2(p[1] - c, p[0] - c)))


@dataclass(frozen=True)
class QuadraticFit:
    """log P ~ c + g.d + d.H.d / 2 in scaled offsets ``d = (p - centre) / scale_v``."""

    centre_v: tuple[float, float]
    scale_v: float
    c: float
    g: np.ndarray
    h: np.ndarray

    def log_power(self, point_v: np.ndarray) -> float:
        """Model log power at ``point_v`` (V), relative to the best point's power."""
        d = (np.asarray(point_v, dtype=float) - self.centre_v) / self.scale_v
        return float(self.c + self.g @ d + 0.5 * d @ self.h @ d)

    def peak_v(self) -> np.ndarray:
        """The unconstrained maximum (V)."""
        return np.asarray(self.centre_v) + self.scale_v * np.linalg.solve(self.h, -self.g)


def fit_log_quadratic(
    observations: list[Observation], keep_fraction: float, scale_v: float,
    floor_w: float = 0.0,
) -> QuadraticFit | None:
    """Weighted least squares of log power on a full quadratic (a rotated Gaussian).

    Args:
        observations: measured points.
        keep_fraction: points below this fraction of the best power are dropped.
        scale_v: coordinate scale (V) for conditioning.
        floor_w: points at or below this power are dropped too.

    Rows are weighted by power / best power: the standard deviation of log
    power from additive noise or a dark floor is ~ sigma / P, so the weighted
    residuals have even variance and the tails count little.

    Returns:
        The fit (centred on the best point), or ``None``: the full model needs
        seven usable points and a well-conditioned design; failing that, the
        model without the cross term (six points) is tried.
    """
    data = np.asarray(observations, dtype=float)
    best = data[np.argmax(data[:, 2])]
    keep = (data[:, 2] >= keep_fraction * best[2]) & (data[:, 2] > floor_w)
    data = data[keep]
    if len(data) < 5:
        return None
    centre = best[:2]
    u = (data[:, 0] - centre[0]) / scale_v
    v = (data[:, 1] - centre[1]) / scale_v
    weights = data[:, 2] / best[2]
    target = np.log(data[:, 2] / best[2])
    full = np.column_stack([np.ones_like(u), u, v, u * u, u * v, v * v])
    for columns in ([0, 1, 2, 3, 4, 5], [0, 1, 2, 3, 5]):
        design = full[:, columns] * weights[:, None]
        if len(data) < len(columns) + 1:
            continue
        singular = np.linalg.svd(design, compute_uv=False)
        if singular[-1] < 1e-6 * singular[0]:
            continue
        theta, *_ = np.linalg.lstsq(design, target * weights, rcond=None)
        coef = dict(zip(columns, theta))
        a, b, cc = coef[3], coef.get(4, 0.0), coef[5]
        h = np.array([[2.0 * a, b], [b, 2.0 * cc]])
        g = np.array([coef[1], coef[2]])
        return QuadraticFit((float(centre[0]), float(centre[1])), scale_v, coef[0], g, h)
    return None


def fit_disagreement(
    fit: QuadraticFit, observations: list[Observation], near_fraction: float = 0.5
) -> float:
    """Largest relative miss of the fit on the readings above ``near_fraction`` of the best.

    A log-quadratic fitted through tail and fringe points can be trusted by
    its own curvature yet miss the readings near the top: this is the test.
    """
    data = np.asarray(observations, dtype=float)
    best_w = float(data[:, 2].max())
    near = data[data[:, 2] >= near_fraction * best_w]
    d = (near[:, :2] - np.asarray(fit.centre_v)) / fit.scale_v
    model = fit.c + d @ fit.g + 0.5 * np.einsum("ij,jk,ik->i", d, fit.h, d)
    return float(np.max(np.abs(np.exp(model) * best_w / near[:, 2] - 1.0)))


def fit_is_trusted(fit: QuadraticFit, max_cond: float, max_sigma_per_mode: float) -> bool:
    """Negative definite, curvature not tiny (sigma bounded), condition number bounded."""
    eig = np.linalg.eigvalsh(fit.h)
    if not np.all(np.isfinite(eig)) or eig[-1] >= 0.0:
        return False
    # Curvature -1/sigma^2 in scaled units: sigma = 1/sqrt(-eig) mode diameters.
    if 1.0 / math.sqrt(-eig[-1]) > max_sigma_per_mode:
        return False
    return eig[0] / eig[-1] <= max_cond


def maximise_in_box(
    fit: QuadraticFit, radius_v: float, bounds_v: tuple[float, float]
) -> np.ndarray:
    """The model's maximum over the box, pulled back to ``radius_v`` from the fit centre (V)."""
    low, high = bounds_v
    centre = np.asarray(fit.centre_v)
    peak = fit.peak_v()
    if not np.all((peak >= low) & (peak <= high)):
        # Concave model, optimum off the box: it lies on an edge; best edge maximum.
        candidates = []
        for axis in (0, 1):
            for edge in (low, high):
                # Maximise along the edge where coordinate `axis` is fixed.
                other = 1 - axis
                d_fixed = (edge - centre[axis]) / fit.scale_v
                h_oo = fit.h[other, other]
                t = -(fit.g[other] + fit.h[other, axis] * d_fixed) / h_oo if h_oo < 0 else 0.0
                point = np.empty(2)
                point[axis] = edge
                point[other] = min(max(centre[other] + fit.scale_v * t, low), high)
                candidates.append(point)
        peak = max(candidates, key=fit.log_power)
    step = peak - centre
    length = float(np.hypot(*step))
    if length > radius_v:
        peak = centre + step * (radius_v / length)
    return np.clip(peak, low, high)
