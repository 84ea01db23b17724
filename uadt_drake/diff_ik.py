"""Drake's differential-IK program, solved exactly for one redundant degree of freedom.

The program is the one DoDifferentialInverseKinematics solves (with no joint centering and
no end-effector velocity limits)::

    min_{v, alpha}  -100 alpha + |P v|^2
    s.t.            J v = alpha V,   0 <= alpha <= 1,   lo <= v <= hi

where lo/hi intersect the joint position (one step ahead), velocity and acceleration
limits, and P projects onto the null space of J. For a 7-joint arm and a full-rank 6-D
twist, every feasible v is ``alpha v* + beta n`` (v* = J⁺V, n the unit null vector), and
``|P v| = |beta|``, so the program is a quadratic program in two variables over a polygon,
solved here exactly by checking its vertices and the stationary point of each edge.

Why not call DoDifferentialInverseKinematics every tick: on this machine it costs ~60 µs
when the limits are inactive and 1.5-2 ms when they are active, and OSQP then often
reports no solution for programs that are feasible (alpha = 0 from rest, say). The 1 kHz
loop has ~300 µs. The exact solution here is checked against Drake's in the tests, and
Drake's solver is still used whenever the null space is not one-dimensional.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

ALPHA_WEIGHT = 100.0
_FEASIBILITY_TOLERANCE = 1e-9


def velocity_bounds(q, v_prev, dt, q_lower, q_upper, v_max, a_max) -> tuple[np.ndarray, np.ndarray]:
    """Box on the next joint velocity from the position, velocity and acceleration limits.

    The position bound never asks for motion: a joint at or past a limit may stop or move
    back, but it is not pushed back by the bound itself."""
    lo = np.maximum(np.maximum(np.minimum((q_lower - q) / dt, 0.0), -v_max), v_prev - a_max * dt)
    hi = np.minimum(np.minimum(np.maximum((q_upper - q) / dt, 0.0), v_max), v_prev + a_max * dt)
    return lo, hi


def solve_two_variable(s: np.ndarray, n: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """min -100 alpha + beta^2 over {0 <= alpha <= 1, lo <= alpha s + beta n <= hi}.

    Returns (alpha, beta), or None when the polygon is empty."""
    # Constraint rows a1 alpha + a2 beta <= b.
    a1 = np.concatenate([s, -s, [1.0, -1.0]])
    a2 = np.concatenate([n, -n, [0.0, 0.0]])
    b = np.concatenate([hi, -lo, [1.0, 0.0]])
    candidates = []
    # Vertices: intersections of every pair of constraint lines.
    i, j = np.triu_indices(len(b), k=1)
    det = a1[i] * a2[j] - a1[j] * a2[i]
    ok = np.abs(det) > 1e-12
    i, j, det = i[ok], j[ok], det[ok]
    candidates.append(np.stack([(b[i] * a2[j] - b[j] * a2[i]) / det,
                                (a1[i] * b[j] - a1[j] * b[i]) / det], axis=1))
    # Stationary point of the objective along each line.
    with np.errstate(divide="ignore", invalid="ignore"):
        vertical = np.abs(a2) <= 1e-12          # alpha = b / a1: best beta is 0
        alpha_v = b[vertical] / a1[vertical]
        candidates.append(np.stack([alpha_v, np.zeros_like(alpha_v)], axis=1))
        sloped = (~vertical) & (np.abs(a1) > 1e-12)
        A1, A2, B = a1[sloped], a2[sloped], b[sloped]
        alpha_s = (B + ALPHA_WEIGHT / 2 * A2 ** 2 / A1) / A1
        candidates.append(np.stack([alpha_s, (B - A1 * alpha_s) / A2], axis=1))
    points = np.concatenate(candidates)
    points = points[np.all(np.isfinite(points), axis=1)]
    slack = np.outer(points[:, 0], a1) + np.outer(points[:, 1], a2) - b
    feasible = np.all(slack <= _FEASIBILITY_TOLERANCE * (1.0 + np.abs(b)), axis=1)
    if not np.any(feasible):
        return None
    points = points[feasible]
    cost = -ALPHA_WEIGHT * points[:, 0] + points[:, 1] ** 2
    best = points[int(np.argmin(cost))]
    return float(np.clip(best[0], 0.0, 1.0)), float(best[1])


def min_norm_velocity(J: np.ndarray, V: np.ndarray):
    """v* = J⁺V = Jᵀ(JJᵀ)⁻¹V for a 6 x 7 J, the velocity the program picks when no limit
    binds; None if JJᵀ is not positive definite. A Cholesky solve through LAPACK costs ~1.5
    µs (np.linalg.solve ~12 µs, an SVD ~20 µs), so this is tried first each tick."""
    _, y, info = lapack.dposv(J @ J.T, V)
    return J.T @ y if info == 0 else None


def null_space_decomposition(J: np.ndarray, V: np.ndarray, rank_tolerance: float = 1e-6):
    """(v*, n) with v* = J⁺V and n the unit null vector of J, or None if J (6 x 7) is not
    of full row rank."""
    U, sigma, Vt, info = lapack.dgesdd(J)
    if info != 0 or sigma[-1] < rank_tolerance * sigma[0] or J.shape[1] - J.shape[0] != 1:
        return None
    return Vt[:-1].T @ ((U.T @ V) / sigma), Vt[-1]
