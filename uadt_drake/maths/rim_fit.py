"""The registered laryngoscope entrance's fit: a circle through points touched on its rim.

``fit_rim(points_W, shaft_directions_W)``, on >= 4 points (N x 3, m, in W):

- the rim's plane by least squares (the smallest singular vector of the centred points is
  its normal: the laryngoscope's axis, signed to point the way the shafts pointed, into it);
- the circle in that plane by the algebraic least-squares fit (Kåsa's: x^2 + y^2 = 2 a x +
  2 b y + c in the plane's coordinates, c = r^2 - a^2 - b^2), centre and radius;
- the residual: the RMS distance of the points from the fitted circle, in 3-D (m).
"""

from __future__ import annotations

import typing

import numpy as np

MIN_POINTS = 4


class RimFit(typing.NamedTuple):
    center: np.ndarray
    """Centre of the rim (m, in W)."""
    axis: np.ndarray
    """Unit normal of the rim's plane, pointing the way the shafts pointed."""
    radius: float
    """Radius of the rim (m)."""
    residual: float
    """RMS distance of the points from the fitted circle (m)."""


def fit_rim(points_W, shaft_directions_W=None) -> RimFit:
    """Fits the rim circle to >= 4 points (N x 3, m); see the module docstring. Raises
    ValueError for too few, non-finite or collinear points."""
    p = np.asarray(points_W, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < MIN_POINTS or not np.isfinite(p).all():
        raise ValueError(f"registration needs at least {MIN_POINTS} finite 3-D points, got {p.shape}")
    mean = p.mean(axis=0)
    _, singular, vt = np.linalg.svd(p - mean)
    axis = vt[2]
    if singular[1] < 1e-3 * max(singular[0], 1e-12):
        raise ValueError("the touched points lie on a line: touch points spread around the rim")
    if shaft_directions_W is not None and np.dot(np.mean(shaft_directions_W, axis=0), axis) < 0:
        axis = -axis
    u, v = vt[0], vt[1]
    x, y = (p - mean) @ u, (p - mean) @ v
    # x^2 + y^2 = 2 a x + 2 b y + c, c = r^2 - a^2 - b^2.
    A = np.c_[2 * x, 2 * y, np.ones_like(x)]
    (a, b, c), *_ = np.linalg.lstsq(A, x * x + y * y, rcond=None)
    radius = float(np.sqrt(c + a * a + b * b))
    center = mean + a * u + b * v
    d = p - center
    out_of_plane = d @ axis
    in_plane = np.linalg.norm(d - np.outer(out_of_plane, axis), axis=1)
    residual = float(np.sqrt(np.mean(out_of_plane ** 2 + (in_plane - radius) ** 2)))
    return RimFit(center, axis, radius, residual)
