"""The lumen fixture: a virtual fixture that keeps the forceps inside the laryngoscope.

It sits between the RCM mapper and the end-effector twist transform and only ever *reduces*
the RCM-constrained twist V_WC_C that the mapper commands.

Frames (monogram notation, all right-handed):

- W   world.
- L   the laryngoscope (``X_WL``, constant): origin at the centre of the entrance, x along
      the lumen axis into the patient. A point's *depth* is its L x coordinate; its *radial
      distance* is its distance from the L x axis.
- C   the mapper's application frame (``X_WC``, per step): origin on the shaft at the point
      nearest the nominal RCM, orientation the fixed view frame. The twist is about C's
      origin, measured in W, expressed in C, Drake order [w; v] (rad/s, m/s).
- F   the forceps tip (``X_WF``, measured): origin at the tip, x along the shaft towards it.

Constraints, each written g(pose) >= 0 with g the distance left to its boundary (m):

1. lumen wall: the part of the shaft inside the tube (depths 0 .. ``lumen_length``) stays
   within ``lumen_radius - shaft_radius - clearance`` of the axis. Along the shaft line the
   radial distance is the norm of an affine function of depth, hence convex, so the worst
   point of that segment is one of its two ends: where the shaft line crosses depth
   ``lumen_length`` (or the tip, if the tip is shallower) and where it crosses the entrance
   plane. Pivoting near the entrance the first one is the one that matters; the entrance
   end is checked too, at no extra cost when it is far from the wall.
2. tip radial workspace: the tip stays within ``tip_radius`` of the axis.
3. tip depth within ``tip_depth_range`` = (min, max) (codes 3: too shallow, 4: too deep).

Reduction rule. In L, the tool's rigid motion moves a material point p with
v_p = v + w x (p - p_C), and a constraint changes at g_dot = -n.v_p, n its outward normal.
(The lumen ends are not material points: they slide along the shaft to stay at their
depth. Their exact rate uses the effective normal n - (n.x_shaft / x_shaft.x_L) x_L, so
that an insertion, which leaves the shaft line in place, is not motion towards the wall.)
The twist is split as V = M x + V_corr with x = [w (3), s], the rotation about C and the
insertion speed along the shaft, M x = [w; s x_shaft], and V_corr = [0; the part of v
across the shaft] (the mapper's drift correction, passed on unchanged). The outward speed
n.v_p is then a.x + u_corr, with a = M^T [(p - p_C) x n; n] = [(p - p_C) x n; n.x_shaft]
and u_corr = n.V_corr's velocity. For every constraint with g < ``margin`` (the others are
skipped, so a command far from every boundary passes bit-for-bit) it is limited to

    allowed = (g / margin) |n| |v_p|        (|v_p| from this step's input command)

and to g / ``period``, so that a very fast command does not cross in one step: full speed
at ``margin``, a proportional slow-down inside it, zero at the boundary. x is projected on
that half space,

    x' = x - max(0, a.x + u_corr - allowed) a / |a|^2,

which changes only x's component along a: the part of the command along the wall (a pivot
tangent to it, the roll, an insertion that does not change g) and any part moving away from
the boundary pass unchanged. With a single active constraint that is all. The constraints
are applied in turn, twice. If some constraint is still not met after that (two active at
an obtuse angle, typically the tip at the wall and at a depth bound, where alternating
projections converge only geometrically), x' is instead the exact nearest x to the input
that meets them all (the KKT point over the active set, found by trying the few subsets),
when that does not make it larger; otherwise the result of the passes is slowed down as a
whole until every constraint with a non-negative bound holds.

Outside a boundary (g < 0) the same formula asks for an *inward* speed of
(|g| / margin) |n| |v_p| (at most |n| |v_p|): a command has no outward speed there and
recovers. When that projection would make the command larger (it adds inward motion the
command did not have), the rest of x is shortened to pay for it, and if even that is not
enough x becomes a pure inward motion of the same norm. This keeps the discretisation from
creeping out: a twist held for one period moves a point along a chord, so riding a curved
wall (the lumen, the tip cylinder, or a depth plane seen by a tip that swings about C) each
step ends about (|v_p| period)^2 / (2 R) outside, R the wall's radius of curvature relative
to the motion. With a boundary that only stops outward motion that adds up for as long as
the tool rides the wall (0.25 mm per second at 5 cm/s, 1 ms, 5 mm allowance); with the
recovery the overshoot settles near margin |v_p| period / (2 R) (5 um there).

Guarantees: |x'| <= |x|, hence |V'| <= |V| (up to rounding; V_corr is orthogonal to M x
and unchanged); V' = V exactly when no constraint is within ``margin``; at and inside a
boundary, V' has no outward speed beyond ``allowed`` for any of the constraints whose bound
is reachable without growing the command (always the case when the drift correction does not
push outward). What it does not guarantee: that the robot stays inside. It bounds the
*commanded* velocity, at first order, from the measured pose; the robot's tracking error,
the one-period delay and the discretisation above can still take the shaft or tip over a
boundary by micrometres to a fraction of a millimetre. It never modifies V_corr: if the
drift correction alone pushes outward faster than the pivot and insertion can cancel
without growing, the excess passes.

The computation is a handful of 3-vector operations; it runs every control step in Python.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem, ValueProducer

from uadt_drake.config import Safety

NONE, LUMEN_WALL, TIP_RADIUS, TIP_TOO_SHALLOW, TIP_TOO_DEEP, TIP_SPEED, ROLL_SPEED = range(7)
"""The ``FixtureStatus.code`` codes (uadt_drake.systems.safety_events.FIXTURE_NAMES)."""
FixtureStatus = namedview("FixtureStatus", ["code", "lumen_margin", "tip_margin"])
"""The ``fixture_status`` output: the code of the constraint that reduced the command most, the
lumen margin and the tip margin (m)."""

_MIN_AXIAL_COSINE = 0.1
"""Below this cosine between the shaft and the axis (84 deg) the shaft line's crossing of a
depth plane is meaningless (and far away); the tip stands in for it."""
_TOLERANCE = 1e-9
"""Slack on a.x <= target, relative to |a| |x| and |target|: rounding is not a violation."""
_MIN_GRAM_RATIO = 1e-10
"""Active sets whose normals' Gram determinant is below this fraction of the product of
their squared lengths (near parallel normals) are not used for the exact projection."""
_MIN_RADIAL = 1e-12
"""A point this close to the axis (m) has no outward direction; its radial constraint is
skipped (it is then ~ the allowance from the wall, far outside any sane margin)."""


class LumenFixture(LeafSystem):
    """Reduces the RCM-constrained twist so the shaft and tip stay inside the laryngoscope.

    .. pydrake_system::

        name: LumenFixture
        input_ports:
        - V_WC_C
        - X_WC
        - X_WF
        output_ports:
        - V_WC_C_admissible
        - fixture_status

    - ``V_WC_C`` (6): the mapper's twist of the tool about {C}'s origin, measured in W,
      expressed in C, [w; v] (rad/s, m/s).
    - ``X_WC`` (RigidTransform): pose of {C} in W (origin on the shaft, view orientation).
    - ``X_WF`` (RigidTransform): measured pose of the tip frame F in W.
    - ``V_WC_C_admissible`` (6): the reduced twist, same point, frames and order as the input.
    - ``fixture_status`` (3): FixtureStatus (code, lumen_margin, tip_margin). code: the constraint that
      reduced the command most this step, 0 none (the command passed unchanged), 1 lumen
      wall, 2 tip radial workspace, 3 tip too shallow, 4 tip too deep. lumen margin (m): the
      distance left between the shaft and the wall allowance (lumen_radius - shaft_radius -
      clearance) over the shaft's segment inside the tube, negative if violated. tip margin
      (m): the smallest of the tip's radial and two depth margins. Codes 5 and 6: no
      boundary reduced the command, the tip speed or the roll speed limit scaled it.

    The rule, its frames and what it does and does not guarantee are in the module
    docstring.

    Surgical speed limits (``safety.max_tip_speed``, m/s, and ``safety.max_roll_speed``,
    rad/s; None: no limit), applied last: the tip's velocity v_F = v + w x p_CF and the roll w.x_F, from the
    admissible twist about C, p_CF the tip from C's origin and x_F the shaft axis (all in
    C). Where either is over its limit the *whole* twist is scaled by the one factor that
    brings both within, so a pivot stays a pivot and its direction is kept.

    Parameters:
        safety: the scenario's Safety section: ``shaft_radius``, the radius of the forceps
            shaft (m); ``lumen_clearance``, the clearance kept from the inner wall (m), >= 0;
            ``lumen_length``, the length of the laryngoscope from its entrance (m);
            ``tip_workspace_radius``, the largest distance of the tip from the axis (m);
            ``tip_depth_range``, (min, max) depth of the tip along the axis from the
            entrance (m); ``fixture_margin``, the distance from a boundary where the
            slow-down starts (m); ``max_tip_speed``, ``max_roll_speed``.
        X_WL: RigidTransform of the laryngoscope frame L in W (origin at the entrance
            centre, x along the lumen into the patient; the registration's).
        lumen_radius: inner radius of the laryngoscope (m; the registered entrance's, else
            ``safety.lumen_radius``: uadt_drake.apps.register.lumen_radius).
        period: the control period the command is held for (s; ``Robot.control_period``).
    """

    def __init__(self, safety: Safety, *, X_WL: RigidTransform, lumen_radius: float, period: float):
        super().__init__()
        shaft_radius, clearance, lumen_length = safety.shaft_radius, safety.lumen_clearance, safety.lumen_length
        tip_radius, tip_depth_range, margin = safety.tip_workspace_radius, safety.tip_depth_range, safety.fixture_margin
        max_tip_speed, max_roll_speed = safety.max_tip_speed, safety.max_roll_speed
        for name, value in (("max_tip_speed", max_tip_speed), ("max_roll_speed", max_roll_speed)):
            if value is not None and not value > 0:
                raise ValueError(f"LumenFixture: {name} must be > 0 or None, got {value}")
        self._max_tip_speed = None if max_tip_speed is None else float(max_tip_speed)
        self._max_roll_speed = None if max_roll_speed is None else float(max_roll_speed)
        for name, value in (("lumen_radius", lumen_radius), ("shaft_radius", shaft_radius),
                            ("lumen_length", lumen_length), ("tip_radius", tip_radius),
                            ("margin", margin), ("period", period)):
            if not value > 0:
                raise ValueError(f"LumenFixture: {name} must be > 0, got {value}")
        if not clearance >= 0:
            raise ValueError(f"LumenFixture: clearance must be >= 0, got {clearance}")
        allowance = float(lumen_radius) - float(shaft_radius) - float(clearance)
        if not allowance > 0:
            raise ValueError(
                f"LumenFixture: the shaft ({shaft_radius} m) plus the clearance ({clearance} m) "
                f"must fit in the lumen ({lumen_radius} m)")
        depth_min, depth_max = (float(d) for d in tip_depth_range)
        if not depth_min < depth_max:
            raise ValueError(f"LumenFixture: tip_depth_range must be (min, max) with min < max, "
                             f"got {tuple(tip_depth_range)}")
        self.params = FixtureParams(
            lumen_allowance=allowance, lumen_length=float(lumen_length),
            tip_radius=float(tip_radius), depth_min=depth_min, depth_max=depth_max,
            margin=float(margin), period=float(period))
        T_WL = X_WL.GetAsMatrix4()
        self._R_LW = T_WL[:3, :3].T.copy()
        self._p_WL = T_WL[:3, 3].copy()
        self._R_LW_rows = tuple(tuple(row) for row in self._R_LW.tolist())
        self._p_WL_tuple = tuple(self._p_WL.tolist())

        self._V_port = self.DeclareVectorInputPort(name="V_WC_C", size=6)
        self._X_WC_port = self.DeclareAbstractInputPort(
            name="X_WC", model_value=AbstractValue.Make(RigidTransform()))
        self._X_WF_port = self.DeclareAbstractInputPort(
            name="X_WF", model_value=AbstractValue.Make(RigidTransform()))
        # Both outputs come from one computation per step.
        self._result_cache = self.DeclareCacheEntry(
            description="admissible twist and status",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make((np.zeros(6), np.zeros(3))),
                calc=self._calc_result),
            prerequisites_of_calc={self.all_input_ports_ticket()})
        self.DeclareVectorOutputPort(
            name="V_WC_C_admissible", size=6,
            calc=lambda context, output: output.SetFromVector(
                self._result_cache.Eval(context)[0]),
            prerequisites_of_calc={self.all_input_ports_ticket()})
        self.DeclareVectorOutputPort(
            name="fixture_status", size=3,
            calc=lambda context, output: output.SetFromVector(
                self._result_cache.Eval(context)[1]),
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc_result(self, context, abstract_value):
        # Scalars from one matrix read each: in the common case (far from every boundary)
        # the step is a few scalar operations, no numpy and no constraint geometry.
        (r00, _, _, px), (r10, _, _, py), (r20, _, _, pz) = self._X_WF_port.Eval(context).GetAsMatrix34().tolist()
        (l00, l01, l02), (l10, l11, l12), (l20, l21, l22) = self._R_LW_rows
        ox, oy, oz = self._p_WL_tuple
        dx, dy, dz = px - ox, py - oy, pz - oz
        p_LF = (l00 * dx + l01 * dy + l02 * dz, l10 * dx + l11 * dy + l12 * dz, l20 * dx + l21 * dy + l22 * dz)
        x_L = (l00 * r00 + l01 * r10 + l02 * r20, l10 * r00 + l11 * r10 + l12 * r20, l20 * r00 + l21 * r10 + l22 * r20)
        margins = constraint_margins(p_LF, x_L, self.params)
        limited = self._max_tip_speed is not None or self._max_roll_speed is not None
        if min(margins) >= self.params.margin:
            result = (self._V_port.Eval(context),   # (a fresh array: Eval copies)
                      np.array([NONE, min(margins[0], margins[1]), min(margins[2:])]))
            if not limited:
                abstract_value.set_value(result)
                return
            T_WC = self._X_WC_port.Eval(context).GetAsMatrix34()
        else:
            T_WC = self._X_WC_port.Eval(context).GetAsMatrix34()
            R_LC = self._R_LW @ T_WC[:3, :3]
            p_LC = self._R_LW @ (T_WC[:3, 3] - self._p_WL)
            result = admissible_twist(self._V_port.Eval(context), R_LC, p_LC, p_LF, x_L, self.params)
        if limited:
            (c00, c01, c02, cx), (c10, c11, c12, cy), (c20, c21, c22, cz) = T_WC.tolist()
            ex, ey, ez = px - cx, py - cy, pz - cz                       # p_CF, in W
            result = speed_limited(result, (c00 * ex + c10 * ey + c20 * ez, c01 * ex + c11 * ey + c21 * ez,
                                            c02 * ex + c12 * ey + c22 * ez),
                                   (c00 * r00 + c10 * r10 + c20 * r20, c01 * r00 + c11 * r10 + c21 * r20,
                                    c02 * r00 + c12 * r10 + c22 * r20),
                                   self._max_tip_speed, self._max_roll_speed)
        abstract_value.set_value(result)


def speed_limited(result, p_CF, x_F, max_tip_speed, max_roll_speed):
    """``result`` = (V_WC_C, status) with the whole twist scaled so that the tip speed
    |v + w x p_CF| and the roll |w.x_F| (all in C) are within their limits (None: none);
    the status code says which limit scaled it, if no boundary did."""
    V, status = result
    wx, wy, wz, vx, vy, vz = V.tolist()
    rx, ry, rz = p_CF
    scale, code = 1.0, NONE
    if max_tip_speed is not None:
        tip = math.sqrt((vx + wy * rz - wz * ry) ** 2 + (vy + wz * rx - wx * rz) ** 2 + (vz + wx * ry - wy * rx) ** 2)
        if tip > max_tip_speed:
            scale, code = max_tip_speed / tip, TIP_SPEED
    if max_roll_speed is not None:
        ax, ay, az = x_F
        roll = abs(wx * ax + wy * ay + wz * az)
        if roll * scale > max_roll_speed:
            scale, code = max_roll_speed / roll, ROLL_SPEED
    if code == NONE:
        return result
    if status[0] == NONE:
        status = np.array([float(code), status[1], status[2]])
    return V * scale, status


class FixtureParams:
    """The fixture's geometry (m) and timing (s), as LumenFixture derives them."""
    __slots__ = ("lumen_allowance", "lumen_length", "tip_radius", "depth_min", "depth_max",
                 "margin", "period")

    def __init__(self, *, lumen_allowance, lumen_length, tip_radius, depth_min, depth_max,
                 margin, period):
        self.lumen_allowance = lumen_allowance
        self.lumen_length = lumen_length
        self.tip_radius = tip_radius
        self.depth_min = depth_min
        self.depth_max = depth_max
        self.margin = margin
        self.period = period


def constraint_margins(p_LF, x_L, params: FixtureParams) -> tuple:
    """The five margins of constraint_geometry (same order), on scalars only (p_LF and x_L
    as arrays or 3-tuples)."""
    x0, y0, z0 = p_LF.tolist() if hasattr(p_LF, "tolist") else p_LF
    cx, cy, cz = x_L.tolist() if hasattr(x_L, "tolist") else x_L
    rhos = []
    for depth in (params.lumen_length, 0.0):
        if x0 <= depth or cx < _MIN_AXIAL_COSINE:
            rhos.append(math.hypot(y0, z0))
        else:
            k = (depth - x0) / cx
            rhos.append(math.hypot(y0 + k * cy, z0 + k * cz))
    return (params.lumen_allowance - rhos[0], params.lumen_allowance - rhos[1],
            params.tip_radius - math.hypot(y0, z0), x0 - params.depth_min, params.depth_max - x0)


def constraint_geometry(p_LF, x_L, params: FixtureParams):
    """The five constraints at a pose, all in L.

    Returns a list of (code, g, p, n) with g the margin to the boundary (m), p the point
    (for the lumen ends, where the shaft line crosses the depth plane, or the tip) and n its
    outward normal (the effective one for the sliding lumen ends; None if the point is on
    the axis), in the order lumen at ``lumen_length``, lumen at the entrance, tip radius,
    tip too shallow, tip too deep. p and n are 3-tuples of floats (p_LF and x_L: arrays or
    3-tuples): this runs every control step near a boundary, where numpy's per-call cost on
    3-vectors would be most of it.
    """
    tip = tuple(p_LF.tolist()) if hasattr(p_LF, "tolist") else tuple(p_LF)
    depth_F, y_F, z_F = tip
    cosine, x1, x2 = x_L.tolist() if hasattr(x_L, "tolist") else x_L
    out = []
    for depth in (params.lumen_length, 0.0):
        if depth_F <= depth or cosine < _MIN_AXIAL_COSINE:
            p = tip                                    # the segment ends at the tip
            sliding = False
        else:
            k = (depth - depth_F) / cosine
            p = (depth_F + k * cosine, y_F + k * x1, z_F + k * x2)
            sliding = True
        y, z = p[1], p[2]
        rho = math.hypot(y, z)
        n = None
        if rho > _MIN_RADIAL:
            ny, nz = y / rho, z / rho
            # The crossing point slides along the shaft to stay at this depth: its radial
            # rate is (n - (n.x / x.e_x) e_x).v_p for the material velocity v_p at p.
            nx = -(ny * x1 + nz * x2) / cosine if sliding else 0.0
            n = (nx, ny, nz)
        out.append((LUMEN_WALL, params.lumen_allowance - rho, p, n))
    rho = math.hypot(y_F, z_F)
    out.append((TIP_RADIUS, params.tip_radius - rho, tip, (0.0, y_F / rho, z_F / rho) if rho > _MIN_RADIAL else None))
    out.append((TIP_TOO_SHALLOW, depth_F - params.depth_min, tip, (-1.0, 0.0, 0.0)))
    out.append((TIP_TOO_DEEP, params.depth_max - depth_F, tip, (1.0, 0.0, 0.0)))
    return out


def _dot4(a, b) -> float:
    """a.b for two 4-tuples of floats."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]


def half_space(code, g, p, n, p_C, x, w, v, v_corr, margin, period):
    """One constraint's half space a.x' <= target on x = [w; s] (the module docstring), on
    floats: (code, a (4-tuple), |a|^2, target), or None if x cannot move the point. All
    3-sequences in one frame: the point p, its outward normal n, C's origin p_C, the shaft
    axis x, the command's w and v and its lateral part v_corr; g the margin left (m)."""
    p0, p1, p2 = p
    n0, n1, n2 = n
    c0, c1, c2 = p_C
    e0, e1, e2 = x
    w0, w1, w2 = w
    v0, v1, v2 = v
    u0, u1, u2 = v_corr
    q0, q1, q2 = p0 - c0, p1 - c1, p2 - c2              # lever r from C's origin
    a = (q1 * n2 - q2 * n1, q2 * n0 - q0 * n2, q0 * n1 - q1 * n0, n0 * e0 + n1 * e1 + n2 * e2)   # [r x n; n.x]
    aa = _dot4(a, a)
    if aa < 1e-24:
        return None                                    # x cannot move this point
    s0, s1, s2 = v0 + w1 * q2 - w2 * q1, v1 + w2 * q0 - w0 * q2, v2 + w0 * q1 - w1 * q0   # v_p = v + w x r
    speed = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) * math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    allowed = min(g / margin * speed, g / period) if g >= 0.0 else max(g / margin, -1.0) * speed
    return code, a, aa, allowed - (n0 * u0 + n1 * u1 + n2 * u2)


def admissible_twist(V_WC_C, R_LC, p_LC, p_LF, x_L, params: FixtureParams):
    """The reduction on plain arrays.

    Args:
        V_WC_C: (6,) [w; v] about C's origin, expressed in C.
        R_LC: (3, 3) orientation of C in L.  p_LC: (3,) C's origin in L.
        p_LF: (3,) the tip in L.  x_L: (3,) the shaft axis (F's x) in L, unit.
        params: FixtureParams.
    Returns:
        (V_WC_C_admissible (6,), status (3,) [code, lumen margin, tip margin]).

    The arithmetic is written out on Python floats, not numpy arrays: it runs every control
    step while the tool is near a boundary, where numpy's cost per call on 3- and 4-vectors
    would be most of it.
    """
    constraints = constraint_geometry(p_LF, x_L, params)
    margin = params.margin
    lumen_margin = min(constraints[0][1], constraints[1][1])
    tip_margin = min(constraints[2][1], constraints[3][1], constraints[4][1])
    near = [c for c in constraints if c[1] < margin and c[3] is not None]
    if not near:
        return np.array(V_WC_C, dtype=float), np.array([NONE, lumen_margin, tip_margin])

    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R_LC, dtype=float).tolist()
    V = np.asarray(V_WC_C, dtype=float).tolist()
    a0, a1, a2, b0, b1, b2 = V
    w0, w1, w2 = r00 * a0 + r01 * a1 + r02 * a2, r10 * a0 + r11 * a1 + r12 * a2, r20 * a0 + r21 * a1 + r22 * a2
    v0, v1, v2 = r00 * b0 + r01 * b1 + r02 * b2, r10 * b0 + r11 * b1 + r12 * b2, r20 * b0 + r21 * b1 + r22 * b2
    e0, e1, e2 = np.asarray(x_L, dtype=float).tolist()
    c0, c1, c2 = np.asarray(p_LC, dtype=float).tolist()
    s = v0 * e0 + v1 * e1 + v2 * e2
    u0, u1, u2 = v0 - s * e0, v1 - s * e1, v2 - s * e2   # lateral: the drift correction
    x0 = (w0, w1, w2, s)
    x = x0
    x_norm = math.sqrt(_dot4(x0, x0))

    # Per constraint: a (4,), |a|^2 and the bound on a.x, from this step's command.
    rows = []
    for code, g, p, n in near:
        row = half_space(code, g, p, n, (c0, c1, c2), (e0, e1, e2), (w0, w1, w2), (v0, v1, v2), (u0, u1, u2),
                         margin, params.period)
        if row is not None:
            rows.append(row + (math.sqrt(row[2]) * x_norm,))

    # The constraints in turn, twice (a projection for one can push x back out of another's
    # half space; the second pass repairs the common cases).
    reduction = {}
    for _ in range(2):
        for code, a, aa, target, scale in rows:
            ax = _dot4(a, x)
            if _satisfied(ax, target, scale):
                continue
            x_new = _project(x, a, aa, ax, target)
            d0, d1, d2, d3 = x_new[0] - x[0], x_new[1] - x[1], x_new[2] - x[2], x_new[3] - x[3]
            step = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3)
            if step > 0.0:                             # 0: already all inward, nothing to take
                reduction[code] = reduction.get(code, 0.0) + step
                x = x_new

    if len(rows) > 1 and not all(_satisfied(_dot4(a, x), t, scale) for _, a, _, t, scale in rows):
        # Two constraints at an obtuse angle (the tip at the wall and at a depth bound):
        # alternating projections only converge geometrically. Take the exact nearest x
        # instead, if it does not grow the command (it cannot when every target >= 0);
        # otherwise slow what the passes left down until every target >= 0 holds.
        exact = _nearest_admissible(np.array(x0), rows)
        if exact is not None and float(exact[0].dot(exact[0])) <= x_norm * x_norm * (1 + 1e-12):
            x, reduction = tuple(exact[0].tolist()), exact[1]
        else:
            scale, binding = 1.0, NONE
            for code, a, _, target, _ in rows:
                ax = _dot4(a, x)
                if target >= 0.0 and ax > target and target < scale * ax:
                    scale, binding = target / ax, code
            if binding != NONE:
                reduction[binding] = reduction.get(binding, 0.0) + (1.0 - scale) * math.sqrt(_dot4(x, x))
                x = (scale * x[0], scale * x[1], scale * x[2], scale * x[3])

    if not reduction:
        return np.array(V_WC_C, dtype=float), np.array([NONE, lumen_margin, tip_margin])
    code = max(reduction, key=reduction.get)
    d0, d1, d2, d3 = x[0] - w0, x[1] - w1, x[2] - w2, x[3] - s
    # dV = [R_CL dx_w; (R_CL x_L) dx_s], R_CL = R_LC^T.
    return (np.array([a0 + (r00 * d0 + r10 * d1 + r20 * d2), a1 + (r01 * d0 + r11 * d1 + r21 * d2),
                      a2 + (r02 * d0 + r12 * d1 + r22 * d2), b0 + (r00 * e0 + r10 * e1 + r20 * e2) * d3,
                      b1 + (r01 * e0 + r11 * e1 + r21 * e2) * d3, b2 + (r02 * e0 + r12 * e1 + r22 * e2) * d3]),
            np.array([float(code), lumen_margin, tip_margin]))


def _satisfied(ax, target, scale):
    """a.x <= target, with a slack for rounding relative to ``scale`` = |a| |x|."""
    return ax <= target + _TOLERANCE * (abs(target) + scale)


def _nearest_admissible(x, rows):
    """The exact nearest point to x with a_i.x' <= target_i for all rows, and how much each
    constraint took ({code: lambda_i |a_i|}); None if the rows admit no well-posed one.

    The KKT point of min |x' - x|^2: x' = x - A_S^T lambda with A_S x' = t_S on an active set
    S, lambda >= 0, every other row satisfied; the sets are tried smallest first.
    """
    k = len(rows)
    A = np.array([row[1] for row in rows])
    t = np.array([row[3] for row in rows])
    scales = [row[4] for row in rows]
    G = A @ A.T
    residual = A @ x - t
    for size in range(1, min(k, 4) + 1):
        for S in itertools.combinations(range(k), size):
            if size == 1:
                i, = S
                lam = (residual[i] / G[i, i],)
            elif size == 2:
                i, j = S
                det = G[i, i] * G[j, j] - G[i, j] * G[i, j]
                if det <= _MIN_GRAM_RATIO * G[i, i] * G[j, j]:
                    continue                           # (near) parallel normals
                lam = ((G[j, j] * residual[i] - G[i, j] * residual[j]) / det,
                       (G[i, i] * residual[j] - G[i, j] * residual[i]) / det)
            else:
                index = list(S)
                G_S = G[np.ix_(index, index)]
                if np.linalg.det(G_S) <= _MIN_GRAM_RATIO * np.prod(np.diag(G_S)):
                    continue
                lam = tuple(np.linalg.solve(G_S, residual[index]))
            if min(lam) < 0.0:
                continue
            y = x.copy()
            for i, l in zip(S, lam):
                y -= l * A[i]
            Ay = A @ y
            if all(_satisfied(Ay[i], t[i], scales[i]) for i in range(k)):
                taken = {}
                for i, l in zip(S, lam):
                    code = rows[i][0]
                    taken[code] = taken.get(code, 0.0) + float(l) * math.sqrt(G[i, i])
                return y, taken
    return None


def _project(x, a, aa, ax, target):
    """The x' nearest x with a.x' <= target and |x'| <= |x| (a.x > target); x and a
    4-sequences of floats, x' a 4-tuple."""
    x0, x1, x2, x3 = x
    a0, a1, a2, a3 = a
    k = (ax - target) / aa
    x_new = (x0 - k * a0, x1 - k * a1, x2 - k * a2, x3 - k * a3)
    if target >= 0.0:
        return x_new                                   # only a.x shrinks: |x'| <= |x|
    xx = x0 * x0 + x1 * x1 + x2 * x2 + x3 * x3
    if _dot4(x_new, x_new) <= xx:
        return x_new
    # Adding inward motion would grow the command: shorten the rest of it to pay.
    normal_sq = target * target / aa                   # |component along a|^2 at a.x' = target
    if normal_sq >= xx:
        k = -math.sqrt(xx / aa)
        return (k * a0, k * a1, k * a2, k * a3)         # all of it inward, same norm
    k = ax / aa
    t0, t1, t2, t3 = x0 - k * a0, x1 - k * a1, x2 - k * a2, x3 - k * a3
    tt = t0 * t0 + t1 * t1 + t2 * t2 + t3 * t3
    beta = min(math.sqrt((xx - normal_sq) / tt) if tt > 0.0 else 0.0, 1.0)
    k = target / aa
    return (k * a0 + beta * t0, k * a1 + beta * t1, k * a2 + beta * t2, k * a3 + beta * t3)
