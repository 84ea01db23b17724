"""The view corridor: keeps the forceps shaft out of the microscope's line of sight.

The surgeon looks (and the laser fires) through the laryngoscope at the target. The rays that
form the image converge from the microscope's objective on the point in focus: a cone with
its apex at the ``target`` and its axis toward the ``eye``, of half-angle theta. A shaft inside
that cone occludes the view. This system, after the lumen fixture (and before the haptic
feedback), reduces the RCM-constrained twist so that the shaft stays out of the cone, the same
way the lumen fixture does (uadt_drake/systems/lumen_fixture.py, whose projection it calls):
only ever reducing, within the twists that pivot about the RCM and insert along the shaft.

Frames: W world; C the mapper's application frame (twist V_WC_C about its origin, expressed in
C, [w; v]); F the tip (x along the shaft toward the tip). All geometry here is in W.

Distance to the cone. For a point p, d = p - p_target, h = d.u (u the unit axis toward the
eye), r = |d - h u|; g(p) = r cos(theta) - h sin(theta) is the signed distance to the cone's
surface where that is the nearest point (positive outside), and a lower bound of it where
the nearest point is the apex, so g >= 0 means outside. Along the shaft, p(t) = p_WF - t x_F
for t in [``tip_length``, ``shaft_length``] and h <= |eye - target| (the cone ends at the
objective): the last ``tip_length`` of the shaft is left out,
since the surgeon has to see the tip and the tip works where the line of sight ends. r(t) is
the norm of an affine function, hence convex, and h(t) is affine, so g(t) is convex: its
minimum is at an end or where g'(t) = 0, which is found in closed form: with u_t = A t + B
(A = |q_perp|^2, B = d0_perp.q_perp, q = -x_F, D = |d0_perp|^2 A - B^2), c = cos(theta),
s = sin(theta), g' = 0 at u_t^2 (c^2 A - s^2 h_q^2) = s^2 h_q^2 D, u_t of the sign of h_q. At
that point the derivative along the shaft is zero, so the point can be taken as material.

The constraint, written as the fixture's: g >= 0 with outward normal n = -grad g = s u - c e_r
(e_r the unit radial direction), a = [(p - p_C) x n; n.x_F] on x = [w_W; insertion speed], the
allowed outward speed (g / margin) |v_p| (and g / period) for g >= 0, an inward recovery
speed inside. The lumen fixture's constraints near their boundaries (``constraint_geometry``)
are kept too: if taking out the motion toward the cone would push the shaft faster toward the
laryngoscope wall than the fixture allows, the nearest command that meets all of them is taken
(the fixture's ``_nearest_admissible``), or else the pivot and insertion are stopped. The
drift correction passes unchanged.

Cost: while the shaft is farther than ``margin`` from the cone, a dozen scalar operations and
the command passes bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem, ValueProducer

from uadt_drake.config import FORCEPS_SHAFT_LENGTH
from uadt_drake.config import ViewCorridor as ViewCorridorConfig
from uadt_drake.systems.lumen_fixture import (FixtureParams, _nearest_admissible, _project, _satisfied,
                                              constraint_geometry, half_space)

NONE, VIEW_CORRIDOR = 0, 7
"""The ``CorridorStatus.code`` codes (7 continues the lumen fixture's 0-4 and the speed limits' 5-6)."""
CorridorStatus = namedview("CorridorStatus", ["code", "corridor_margin", "lumen_margin"])
"""The ``corridor_status`` output: code, the shaft's margin from the cone and the lumen margin (m)."""


class ViewCorridor(LeafSystem):
    """Reduces the twist so the shaft stays out of the microscope's line of sight.

    .. pydrake_system::

        name: ViewCorridor
        input_ports:
        - V_WC_C
        - X_WC
        - X_WF
        output_ports:
        - V_WC_C_admissible
        - corridor_status

    - ``V_WC_C`` (6): the lumen fixture's admissible twist about C's origin, in C, [w; v].
    - ``X_WC``, ``X_WF`` (RigidTransform): {C} and the tip in W.
    - ``V_WC_C_admissible`` (6): the reduced twist, same point, frames and order.
    - ``corridor_status`` (3): CorridorStatus: code (0 passed, 7 reduced by the corridor), corridor_margin g
      (m, the shaft's distance from the cone, negative inside), lumen margin (m)].

    Parameters:
        config: the scenario's ViewCorridor section: ``half_angle_deg``, theta (deg), in
            (0, 30); ``tip_length``, the shaft's last stretch before the tip left out of the
            check (m); ``margin``, where the slow-down starts (m). (Its ``eye`` and
            ``target``, or the exoscope's, come resolved in ``p_W_eye``, ``p_W_target``.)
        p_W_target: the cone's apex, where the line of sight ends (W, m).
        p_W_eye: a point on the axis toward the viewer (W, m).
        shaft_length: the shaft's length from the tip (m).
        period: the control period (s; ``Robot.control_period``).
        X_WL, fixture: the laryngoscope frame and the lumen fixture's FixtureParams, whose
            constraints the reduction keeps.
    """

    def __init__(self, config: ViewCorridorConfig, *, p_W_target, p_W_eye, shaft_length: float, period: float,
                 X_WL: RigidTransform, fixture: FixtureParams):
        super().__init__()
        half_angle, tip_length, margin = math.radians(config.half_angle_deg), config.tip_length, config.margin
        target, eye = np.asarray(p_W_target, dtype=float), np.asarray(p_W_eye, dtype=float)
        axis = eye - target
        if not np.linalg.norm(axis) > 1e-6:
            raise ValueError("ViewCorridor: the eye and the target must be distinct points")
        if not 0 < half_angle < math.pi / 6:
            raise ValueError(f"ViewCorridor: half_angle_deg must be in (0, 30) deg, got {config.half_angle_deg}")
        for name, value in (("margin", margin), ("period", period), ("shaft_length", shaft_length)):
            if not value > 0:
                raise ValueError(f"ViewCorridor: {name} must be > 0, got {value}")
        if not 0 <= tip_length < shaft_length:
            raise ValueError(f"ViewCorridor: tip_length must be in [0, shaft_length), got {tip_length}")
        self.cone = Cone(target, axis / np.linalg.norm(axis), half_angle, tip_length, shaft_length,
                         h_max=float(np.linalg.norm(axis)))
        self.margin, self.period = float(margin), float(period)
        T_WL = X_WL.GetAsMatrix4()
        self._R_WL, self._p_WL = T_WL[:3, :3].copy(), T_WL[:3, 3].copy()
        self._fixture = fixture

        self._V = self.DeclareVectorInputPort("V_WC_C", 6)
        self._X_WC = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        self._X_WF = self.DeclareAbstractInputPort("X_WF", AbstractValue.Make(RigidTransform()))
        self._cache = self.DeclareCacheEntry(
            description="corridor result",
            value_producer=ValueProducer(allocate=lambda: AbstractValue.Make((np.zeros(6), np.zeros(3))),
                                         calc=self._calc),
            prerequisites_of_calc={self.all_input_ports_ticket()})
        self.DeclareVectorOutputPort("V_WC_C_admissible", 6,
                                     lambda context, out: out.SetFromVector(self._cache.Eval(context)[0]),
                                     prerequisites_of_calc={self.all_input_ports_ticket()})
        self.DeclareVectorOutputPort("corridor_status", 3,
                                     lambda context, out: out.SetFromVector(self._cache.Eval(context)[1]),
                                     prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc(self, context, abstract_value):
        T_WF = self._X_WF.Eval(context).GetAsMatrix4()
        p_WF, x_F = T_WF[:3, 3], T_WF[:3, 0]
        g, _, _ = self.cone.nearest(p_WF, x_F, geometry=False)
        V = np.asarray(self._V.Eval(context), dtype=float)
        if g >= self.margin:
            abstract_value.set_value((V.copy(), np.array([NONE, g, math.nan])))
            return
        g, p, n = self.cone.nearest(p_WF, x_F)
        X_WC = self._X_WC.Eval(context)
        R_LW = self._R_WL.T
        lumen = [c for c in constraint_geometry(R_LW @ (p_WF - self._p_WL), R_LW @ x_F, self._fixture)[:2]
                 if c[1] < self._fixture.margin and c[3] is not None]
        lumen_W = [(code, g_i, self._p_WL + self._R_WL @ p_i, self._R_WL @ n_i) for code, g_i, p_i, n_i in lumen]
        V_out, reduced = reduce_twist(V, X_WC.rotation().matrix(), X_WC.translation(), x_F,
                                      (VIEW_CORRIDOR, g, p, n), lumen_W, self.margin, self._fixture.margin,
                                      self.period)
        lumen_margin = min((c[1] for c in lumen), default=math.nan)
        abstract_value.set_value((V_out, np.array([VIEW_CORRIDOR if reduced else NONE, g, lumen_margin])))


class Cone:
    """The corridor's geometry in W (module docstring)."""
    __slots__ = ("apex", "axis", "c", "s", "t0", "t1", "h_max", "_apex", "_axis")

    def __init__(self, apex, axis, half_angle, t0, t1, h_max=math.inf):
        self.apex, self.axis = np.asarray(apex, dtype=float), np.asarray(axis, dtype=float)
        self._apex, self._axis = tuple(self.apex.tolist()), tuple(self.axis.tolist())
        self.c, self.s = math.cos(half_angle), math.sin(half_angle)
        self.t0, self.t1 = float(t0), float(t1)
        self.h_max = float(h_max)

    def distance(self, p) -> float:
        """g(p): >= 0 outside the cone (m)."""
        d = np.asarray(p, dtype=float) - self.apex
        h = float(d.dot(self.axis))
        return self.c * math.sqrt(max(float(d.dot(d)) - h * h, 0.0)) - self.s * h

    def nearest(self, p_WF, x_F, geometry: bool = True):
        """(g, p, n): the smallest g over the checked stretch of the shaft, its point, and the
        outward normal n = -grad g there (None on the axis); ``geometry`` False: (g, None, None).
        Scalar arithmetic: it runs every control step."""
        ux, uy, uz = self._axis
        ax_, ay_, az_ = self._apex
        px, py, pz = p_WF.tolist()
        qx, qy, qz = (-float(x_F[0]), -float(x_F[1]), -float(x_F[2]))
        dx, dy, dz = px - ax_, py - ay_, pz - az_
        h0, hq = dx * ux + dy * uy + dz * uz, qx * ux + qy * uy + qz * uz
        d0x, d0y, d0z = dx - h0 * ux, dy - h0 * uy, dz - h0 * uz          # perpendicular parts
        qpx, qpy, qpz = qx - hq * ux, qy - hq * uy, qz - hq * uz
        A = qpx * qpx + qpy * qpy + qpz * qpz
        B = d0x * qpx + d0y * qpy + d0z * qpz
        C = d0x * d0x + d0y * d0y + d0z * d0z
        c, s = self.c, self.s
        t0, t1 = self.t0, self.t1
        if abs(hq) > 1e-12:                         # the cone ends at the eye: h <= h_max
            t_eye = (self.h_max - h0) / hq
            t0, t1 = (t0, min(t1, t_eye)) if hq > 0 else (max(t0, t_eye), t1)
        elif h0 > self.h_max:
            t1 = t0 - 1.0
        if t1 < t0:
            return math.inf, p_WF, None             # the whole stretch is beyond the eye
        best_g, best_t, best_r = math.inf, t0, 0.0
        candidates = [t0, t1]
        if A > 1e-12:
            D = max(C * A - B * B, 0.0)
            denominator = c * c * A - s * s * hq * hq
            if denominator > 0.0:
                u_t = math.copysign(math.sqrt(s * s * hq * hq * D / denominator), hq)
                candidates.append(min(max((u_t - B) / A, t0), t1))
        for t in candidates:
            r = math.sqrt(max(A * t * t + 2 * B * t + C, 0.0))
            g = c * r - s * (h0 + t * hq)
            if g < best_g:
                best_g, best_t, best_r = g, t, r
        if not geometry:
            return best_g, None, None
        p = np.array([px + best_t * qx, py + best_t * qy, pz + best_t * qz])
        if best_r < 1e-12:
            return best_g, p, None
        e_r = np.array([d0x + best_t * qpx, d0y + best_t * qpy, d0z + best_t * qpz]) / best_r
        return best_g, p, s * self.axis - c * e_r


def reduce_twist(V_WC_C, R_WC, p_WC, x_F, corridor, lumen, margin, lumen_margin, period):
    """(V_WC_C reduced, whether it was): the corridor's half space, the lumen's kept."""
    w = R_WC @ V_WC_C[:3]
    v = R_WC @ V_WC_C[3:]
    s = float(v.dot(x_F))
    v_corr = v - s * x_F
    x0 = np.array([w[0], w[1], w[2], s])
    x_norm = math.sqrt(float(x0.dot(x0)))
    code, g, p, n = corridor
    if n is None:
        return np.array(V_WC_C, dtype=float), False
    floats = p_WC.tolist(), x_F.tolist(), w.tolist(), v.tolist(), v_corr.tolist()
    row = half_space(code, g, p.tolist(), n.tolist(), *floats, margin, period)
    if row is None:
        return np.array(V_WC_C, dtype=float), False
    rows = [row + (math.sqrt(row[2]) * x_norm,)]
    for c in lumen:
        lumen_row = half_space(c[0], c[1], c[2].tolist(), c[3].tolist(), *floats, lumen_margin, period)
        if lumen_row is not None:
            rows.append(lumen_row + (math.sqrt(lumen_row[2]) * x_norm,))
    _, a, aa, target, scale = rows[0]
    ax = float(np.dot(a, x0))
    if _satisfied(ax, target, scale):
        return np.array(V_WC_C, dtype=float), False
    x = np.array(_project(x0, a, aa, ax, target))
    # The lumen's half spaces that the input met must still be met.
    kept = [r for r in rows[1:] if _satisfied(float(np.dot(r[1], x0)), r[3], r[4])]
    if not all(_satisfied(float(np.dot(r[1], x)), r[3], r[4]) for r in kept):
        exact = _nearest_admissible(x0, [rows[0]] + kept)
        if exact is not None and float(exact[0].dot(exact[0])) <= x_norm * x_norm * (1 + 1e-12):
            x = exact[0]
        else:
            x = np.zeros(4)                        # stop the pivot and the insertion
    dx = x - x0
    R_CW = R_WC.T
    dV = np.concatenate([R_CW @ dx[:3], (R_CW @ x_F) * dx[3]])
    return np.asarray(V_WC_C, dtype=float) + dV, True


def corridor_points(scenario, exoscope):
    """(eye, target) in W: the scenario's, or ``exoscope``'s, the exoscope camera's (eye,
    target) (uadt_drake.station.camera_poses)."""
    config = scenario.view_corridor
    eye, target = exoscope
    return (np.asarray(config.eye if config.eye is not None else eye, dtype=float),
            np.asarray(config.target if config.target is not None else target, dtype=float))


def corridor_cone(scenario, exoscope) -> Cone:
    """The scenario's corridor geometry (what ViewCorridor checks); ``exoscope`` as in
    ``corridor_points``."""
    eye, target = corridor_points(scenario, exoscope)
    axis = eye - target
    return Cone(target, axis / np.linalg.norm(axis), math.radians(scenario.view_corridor.half_angle_deg),
                scenario.view_corridor.tip_length, FORCEPS_SHAFT_LENGTH, h_max=float(np.linalg.norm(axis)))


def add_view_corridor(builder, scenario, controller, meshcat=None, *, X_WL, exoscope):
    """Inserts the corridor (named ``view_corridor``) between the lumen fixture and the EE twist
    transform; returns it. ``X_WL``: the laryngoscope entrance of the scene; ``exoscope``: the
    exoscope camera's (eye, target) (both from the station). With ``meshcat``, draws the cone
    (``view_corridor/cone``)."""
    config = scenario.view_corridor
    eye, target = corridor_points(scenario, exoscope)
    fixture = controller.lumen_fixture
    corridor = builder.AddNamedSystem("view_corridor", ViewCorridor(
        config, p_W_target=target, p_W_eye=eye, shaft_length=FORCEPS_SHAFT_LENGTH,
        period=scenario.robot.control_period, X_WL=X_WL,
        fixture=fixture.params))
    admissible = fixture.GetOutputPort("V_WC_C_admissible")
    onward = controller.ee_twist_transform.GetInputPort("V_WC_C")
    builder.Disconnect(admissible, onward)
    builder.Connect(admissible, corridor.GetInputPort("V_WC_C"))
    builder.Connect(controller.rcm_mapper.GetOutputPort("X_WC"), corridor.GetInputPort("X_WC"))
    builder.Connect(controller.tool_kinematics.GetOutputPort("X_WF"), corridor.GetInputPort("X_WF"))
    builder.Connect(corridor.GetOutputPort("V_WC_C_admissible"), onward)
    if meshcat is not None:
        draw_corridor(meshcat, corridor.cone, float(np.linalg.norm(eye - target)))
    return corridor


def draw_corridor(meshcat, cone: Cone, length: float, path: str = "view_corridor/cone") -> None:
    """The cone in Meshcat, translucent, from the apex toward the eye over ``length`` (m)."""
    from pydrake.geometry import MeshcatCone, Rgba
    from pydrake.math import RotationMatrix

    radius = length * cone.s / cone.c
    # MeshcatCone's apex is at its frame's origin and it opens along +z.
    R = RotationMatrix.MakeFromOneVector(cone.axis, 2)
    meshcat.SetObject(path, MeshcatCone(length, radius, radius), Rgba(1.0, 0.9, 0.2, 0.25))
    meshcat.SetTransform(path, RigidTransform(R, cone.apex))
