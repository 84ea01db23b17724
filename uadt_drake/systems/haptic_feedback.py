"""Haptic feedback: what the safety layer removes from the command, as a force on the Omega.7.

Patient side. The surgeon commands a twist; the lumen fixture (and the view corridor, when
configured) reduce it to its admissible part, and differential IK may scale it further at a
joint, speed or singularity limit. This system turns the part that was removed into a
spring-damper force on the handle, in the Omega.7's frame {in}, pushing the hand back toward
the motion the robot admitted; and the jaw motor's torque into a gripper force.

Frames and quantities (monogram notation, as in uadt_drake/systems/rcm_mapper.py):

- W, in, C, F as in the RCM mapper: {in} the Omega.7, {C} the application frame (origin on the
  shaft at the point nearest the nominal RCM, orientation the fixed view frame), F the tip.
- V_WC_C = [w_C; v_C] the mapper's command (eq. 1-5), about C's origin, expressed in C.
- V_WC_C_admissible the fixture's (and corridor's) reduction of it; alpha the fraction of it
  that differential IK realises (``twist_scaling``), counted only when ``ik_limit`` names a
  limit (joint position or velocity, singularity, Cartesian speed); the routine smoothing of
  accelerations is not a constraint the surgeon should feel.

The removed twist, and the tip velocity it stands for, expressed in C:

    dV = V_WC_C - alpha V_WC_C_admissible = [dw_C; dv_C]
    dv_tip_C = dv_C + dw_C x p_CF_C,           p_CF_C = R_CW (p_WF - p_WC)

Inverting eq. 1. The mapper builds the tool's motion so that the tip moves at the hand's
scaled velocity: by eq. 1, 4 and 3 the tip velocity in C is v_C = a_t R_C_in v_in (the lateral
part realised as a pivot about the RCM, eq. 3, whose tip velocity w x (l x_F) gives back the
lateral v_F exactly; the axial part is the insertion). The drift correction (eq. 5) is not
hand motion; the fixture passes it unchanged, so it is not in dV unless IK scales the whole
command. The hand velocity that was not executed is therefore

    dv_in = (1 / a_t) R_C_in^T dv_tip_C                                   (m/s, in {in})

Roll (w_in about the shaft, eq. 3's w_x) is not fed back: the Omega.7's wrist is passive; it
renders forces on three translations and the gripper only.

Spring-damper toward the admissible motion. A discrete state e_in (m, in {in}) holds the
hand's excess displacement: what the hand moved that the tool did not follow.

    e_in[n+1] = e_in[n] + dt (dv_in + min(0, v_in . e_hat) e_hat),   |e_in| <= f_max / K

Pushing into a boundary grows it; moving the hand back (v_in against e_hat, with v_in the
gated hand velocity) shrinks it by exactly the distance moved back, as a real wall would, so
the spring stores and returns energy without making any (a lossless spring). It is zero
whenever the pedals are released.

Holding the tool while the hand comes back. Under rate control the tool would follow that
motion back at once, although the hand is still "inside" the wall: the wall would then move
in hand space by every withdrawal (a hand that trembles against it would push it back, and
with it the force). So while e_in is not zero, the part of the admissible command that stands
for the hand's motion back along e_hat (at most |e_in| / dt) is taken out of it, as the RCM
mapper would have built it (``map_twist`` of that hand velocity, eq. 1-4, no drift
correction), and the tool stays at the boundary until the hand is out of the wall. This only
ever removes motion (``V_WC_C_held`` is scaled down if the removal would lengthen it), away
from the boundary at that. The force on the hand, in {in}:

    f_in = -K e_in - B dv_in,   scaled down to |f_in| <= f_max             (N)

Gripper. The jaw motor's torque tau (N·m, ``jaw_torque``; negative closes, jaw_closed <
jaw_open) is mapped to a gripper force fg = -k_g tau clipped to [-fg_max, fg_max] (N); positive
fg is taken to push the Omega.7's fingers open (the SDK's bindings do not state the sign:
check it on the device). A jaw squeezing tissue then pushes back on the surgeon's fingers.

Cost per step: a few 3-vector operations, and none at all beyond a comparison while nothing
is removed and e_in is zero.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from uadt_drake.config import Feedback, Mapping
from uadt_drake.systems.rcm_mapper import R_C_in_from, map_twist
from uadt_drake.systems.cartesian_velocity_controller import (CARTESIAN_SPEED, JOINT_POSITION, JOINT_VELOCITY,
                                                              SINGULARITY)

FELT_LIMITS = (JOINT_POSITION, JOINT_VELOCITY, SINGULARITY, CARTESIAN_SPEED)
"""The differential-IK limits whose scaling of the command is fed back."""


class HapticFeedback(LeafSystem):
    """The removed command as a spring-damper force on the Omega.7, the jaw torque as a
    gripper force.

    .. pydrake_system::

        name: HapticFeedback
        input_ports:
        - V_in
        - enabled
        - V_WC_C
        - V_WC_C_admissible
        - X_WC
        - X_WF
        - twist_scaling (optional)
        - ik_limit (optional)
        - jaw_torque (optional)
        output_ports:
        - V_WC_C_held
        - f_in
        - gripper_force
        - excess_in
        - stored_energy

    - ``V_in`` (6): the gated hand twist in {in}, [w; v] (rad/s, m/s) (the pedal gate's output).
    - ``enabled`` (1): 1 while the pedals engage the arm; at 0 the force is zero and the spring
      is reset.
    - ``V_WC_C`` (6): the mapper's command about C's origin, in C, [w; v].
    - ``V_WC_C_admissible`` (6): the same after the fixture (and corridor).
    - ``X_WC``, ``X_WF`` (RigidTransform): {C} and the tip in W.
    - ``twist_scaling`` (1, optional): differential IK's alpha; with ``ik_limit`` (1) naming one
      of FELT_LIMITS it scales the admissible command. Unconnected: 1.
    - ``jaw_torque`` (1, optional): the jaw motor torque (N·m). Unconnected: no gripper force.
    - ``V_WC_C_held`` (6): the admissible command without the hand's motion back out of the
      wall (see the module docstring), same point, frames and order; it goes on to the robot.
      Equal to ``V_WC_C_admissible`` while e_in is zero.
    - ``f_in`` (3): force on the handle, in {in} (N), |f_in| <= max_force.
    - ``gripper_force`` (1): force on the Omega.7's gripper (N), positive opening.
    - ``excess_in`` (3): the spring's state e_in (m, in {in}).
    - ``stored_energy`` (1): K |e_in|^2 / 2 (J), the passivity observer's reference
      (uadt_drake/maths/passivity.py).

    Parameters:
        feedback: the scenario's Feedback section: ``stiffness`` K (N/m, >= 0), ``damping`` B
            (N·s/m, >= 0), ``max_force`` f_max (N, > 0), ``gripper_force_per_torque`` k_g
            (N/(N·m), >= 0), ``max_gripper_force`` fg_max (N, > 0).
        mapping: the Mapping section, as the RCM mapper reads it: ``alpha_t``, the
            translational scaling of eq. 1 (> 0); R_C_in from {in} to {C} (eq. 1,
            ``R_C_in_from``); ``min_lever``, the smallest lever (m), for the hold.
        period: the control period (s; ``Robot.control_period``).
    """

    def __init__(self, feedback: Feedback, mapping: Mapping, *, period: float):
        super().__init__()
        alpha_t, R_C_in, min_lever = mapping.alpha_t, R_C_in_from(mapping), mapping.min_lever
        stiffness, damping, max_force = feedback.stiffness, feedback.damping, feedback.max_force
        gripper_force_per_torque, max_gripper_force = feedback.gripper_force_per_torque, feedback.max_gripper_force
        for name, value in (("alpha_t", alpha_t), ("max_force", max_force),
                            ("max_gripper_force", max_gripper_force), ("period", period)):
            if not value > 0:
                raise ValueError(f"HapticFeedback: {name} must be > 0, got {value}")
        for name, value in (("stiffness", stiffness), ("damping", damping),
                            ("gripper_force_per_torque", gripper_force_per_torque)):
            if not value >= 0:
                raise ValueError(f"HapticFeedback: {name} must be >= 0, got {value}")
        self.params = FeedbackParams(alpha_t=float(alpha_t), R_in_C=R_C_in.matrix().T.copy(),
                                     stiffness=float(stiffness), damping=float(damping),
                                     max_force=float(max_force), period=float(period))
        self._k_g = float(gripper_force_per_torque)
        self._fg_max = float(max_gripper_force)

        self._V_in = self.DeclareVectorInputPort(name="V_in", size=6)
        self._enabled = self.DeclareVectorInputPort(name="enabled", size=1)
        self._V_cmd = self.DeclareVectorInputPort(name="V_WC_C", size=6)
        self._V_adm = self.DeclareVectorInputPort(name="V_WC_C_admissible", size=6)
        self._X_WC = self.DeclareAbstractInputPort(name="X_WC", model_value=AbstractValue.Make(RigidTransform()))
        self._X_WF = self.DeclareAbstractInputPort(name="X_WF", model_value=AbstractValue.Make(RigidTransform()))
        self._alpha = self.DeclareVectorInputPort(name="twist_scaling", size=1)
        self._limit = self.DeclareVectorInputPort(name="ik_limit", size=1)
        self._jaw_torque = self.DeclareVectorInputPort(name="jaw_torque", size=1)
        self._e_index = self.DeclareDiscreteState(3)
        self.DeclarePeriodicDiscreteUpdateEvent(period_sec=period, offset_sec=0.0, update=self._update)
        self._R_C_in = R_C_in.matrix().copy()
        self._min_lever = float(min_lever)
        self.DeclareVectorOutputPort(name="V_WC_C_held", size=6, calc=self._calc_held)
        self.DeclareVectorOutputPort(name="f_in", size=3, calc=self._calc_f_in)
        self.DeclareVectorOutputPort(name="gripper_force", size=1, calc=self._calc_gripper_force,
                                     prerequisites_of_calc={self._jaw_torque.ticket()})
        self.DeclareStateOutputPort("excess_in", self._e_index)
        self.DeclareVectorOutputPort(
            name="stored_energy", size=1,
            calc=lambda context, output: output.SetAtIndex(0, 0.5 * self.params.stiffness * float(
                np.dot(context.get_discrete_state(self._e_index).get_value(),
                       context.get_discrete_state(self._e_index).get_value()))),
            prerequisites_of_calc={self.discrete_state_ticket(self._e_index)})

    def _removed_in(self, context) -> np.ndarray:
        alpha = 1.0
        if self._alpha.HasValue(context) and self._limit.HasValue(context) and \
                int(self._limit.Eval(context)[0]) in FELT_LIMITS:
            alpha = float(self._alpha.Eval(context)[0])
        V_cmd = self._V_cmd.Eval(context)
        V_adm = self._V_adm.Eval(context)
        if alpha == 1.0 and V_cmd.tolist() == V_adm.tolist():
            return None                                       # nothing removed: the common case
        (r00, r01, r02, cx), (r10, r11, r12, cy), (r20, r21, r22, cz) = \
            self._X_WC.Eval(context).GetAsMatrix34().tolist()
        fx, fy, fz = self._X_WF.Eval(context).translation().tolist()
        dx, dy, dz = fx - cx, fy - cy, fz - cz
        p_CF_C = (r00 * dx + r10 * dy + r20 * dz, r01 * dx + r11 * dy + r21 * dz, r02 * dx + r12 * dy + r22 * dz)
        return removed_hand_velocity(V_cmd, alpha * V_adm if alpha != 1.0 else V_adm, p_CF_C, self.params)

    def _update(self, context, discrete_state):
        e = context.get_discrete_state(self._e_index).get_value()
        if self._enabled.Eval(context)[0] != 1.0:
            if e.any():
                discrete_state.set_value(self._e_index, np.zeros(3))
            return EventStatus.Succeeded()
        dv_in = self._removed_in(context)
        if dv_in is None and not e.any():
            return EventStatus.DidNothing()
        discrete_state.set_value(self._e_index, next_excess(
            e, dv_in, np.asarray(self._V_in.Eval(context))[3:], self.params))
        return EventStatus.Succeeded()

    def _calc_f_in(self, context, output: BasicVector):
        e = context.get_discrete_state(self._e_index).get_value()
        if self._enabled.Eval(context)[0] != 1.0:
            output.SetZero()
            return
        dv_in = self._removed_in(context)
        if dv_in is None and not e.any():
            output.SetZero()
            return
        output.SetFromVector(feedback_force(e, dv_in, self.params))

    def _calc_held(self, context, output: BasicVector):
        e = context.get_discrete_state(self._e_index).get_value()
        V_adm = self._V_adm.Eval(context)
        if not e.any() or self._enabled.Eval(context)[0] != 1.0:
            output.SetFromVector(V_adm)
            return
        v_in = np.asarray(self._V_in.Eval(context))[3:]
        norm = math.sqrt(float(e.dot(e)))
        back = float(v_in.dot(e)) / norm
        if back >= 0.0:
            output.SetFromVector(V_adm)
            return
        back = max(back, -norm / self.params.period)          # no more than what is left of e
        X_WC = self._X_WC.Eval(context)
        T_WF = self._X_WF.Eval(context).GetAsMatrix4()
        R_CF = X_WC.rotation().matrix().T @ T_WF[:3, :3]
        lever = max(float((T_WF[:3, 3] - X_WC.translation()).dot(T_WF[:3, 0])), self._min_lever)
        hold = map_twist(np.concatenate([np.zeros(3), (back / norm) * e]), R_CF, lever, np.zeros(3),
                         self.params.alpha_t, 1.0, self._R_C_in, 0.0)
        V = np.asarray(V_adm) - hold
        n_adm, n_held = float(np.linalg.norm(V_adm)), float(np.linalg.norm(V))
        output.SetFromVector(V if n_held <= n_adm else V * (n_adm / n_held))

    def _calc_gripper_force(self, context, output: BasicVector):
        if not self._jaw_torque.HasValue(context):
            output.SetZero()
            return
        tau = float(self._jaw_torque.Eval(context)[0])
        output.SetAtIndex(0, min(max(-self._k_g * tau, -self._fg_max), self._fg_max))


class FeedbackParams:
    """HapticFeedback's constants: alpha_t, R_in_C (3 x 3, {C} to {in}), K, B, f_max, dt."""
    __slots__ = ("alpha_t", "R_in_C_rows", "stiffness", "damping", "max_force", "period")

    def __init__(self, *, alpha_t, R_in_C, stiffness, damping, max_force, period):
        self.alpha_t, self.R_in_C = alpha_t, R_in_C
        self.stiffness, self.damping, self.max_force, self.period = stiffness, damping, max_force, period

    @property
    def R_in_C(self) -> np.ndarray:
        """The rotation (3 x 3); kept as ``R_in_C_rows``, its rows as tuples of floats, which the
        per-tick path reads (an assignment sets them)."""
        return np.array(self.R_in_C_rows)

    @R_in_C.setter
    def R_in_C(self, R_in_C) -> None:
        self.R_in_C_rows = tuple(tuple(row) for row in np.asarray(R_in_C, dtype=float).tolist())


def removed_hand_velocity(V_cmd, V_realised, p_CF_C, params: FeedbackParams) -> np.ndarray:
    """dv_in (3, m/s, in {in}): the hand velocity whose tip motion was removed (module docstring).

    Args:
        V_cmd, V_realised: (6,) [w; v] about C's origin, in C: the command and what is executed.
        p_CF_C: (3,) the tip from C's origin, in C (m).

    Written out on floats (it runs every step while a boundary removes motion).
    """
    c0, c1, c2, c3, c4, c5 = np.asarray(V_cmd, dtype=float).tolist()
    r0, r1, r2, r3, r4, r5 = np.asarray(V_realised, dtype=float).tolist()
    w0, w1, w2 = c0 - r0, c1 - r1, c2 - r2                 # dw_C
    p0, p1, p2 = np.asarray(p_CF_C, dtype=float).tolist()
    # dv_tip_C = dv_C + dw_C x p_CF_C
    t0, t1, t2 = (c3 - r3) + (w1 * p2 - w2 * p1), (c4 - r4) + (w2 * p0 - w0 * p2), (c5 - r5) + (w0 * p1 - w1 * p0)
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = params.R_in_C_rows
    alpha_t = params.alpha_t
    return np.array([(m00 * t0 + m01 * t1 + m02 * t2) / alpha_t, (m10 * t0 + m11 * t1 + m12 * t2) / alpha_t,
                     (m20 * t0 + m21 * t1 + m22 * t2) / alpha_t])


def next_excess(e_in, dv_in, v_in, params: FeedbackParams) -> np.ndarray:
    """One step of the spring's state e_in (module docstring); dv_in None: nothing removed.
    Written out on floats, as ``removed_hand_velocity``."""
    e0, e1, e2 = np.asarray(e_in, dtype=float).tolist()
    q0, q1, q2 = (0.0, 0.0, 0.0) if dv_in is None else np.asarray(dv_in, dtype=float).tolist()   # the rate
    norm = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    if norm > 0.0:
        h0, h1, h2 = e0 / norm, e1 / norm, e2 / norm    # e_hat
        u0, u1, u2 = np.asarray(v_in, dtype=float).tolist()
        back = u0 * h0 + u1 * h1 + u2 * h2
        if back < 0.0:                               # the hand moving back unloads the spring
            q0, q1, q2 = q0 + back * h0, q1 + back * h1, q2 + back * h2
    dt = params.period
    e0, e1, e2 = e0 + dt * q0, e1 + dt * q1, e2 + dt * q2
    if params.stiffness <= 0.0 or (norm > 0.0 and e0 * h0 + e1 * h1 + e2 * h2 < 0.0):
        return np.zeros(3)                           # no spring, or moved back past where it started
    cap = params.max_force / params.stiffness
    norm = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    if norm > cap:
        k = cap / norm
        e0, e1, e2 = e0 * k, e1 * k, e2 * k
    return np.array([e0, e1, e2])


def feedback_force(e_in, dv_in, params: FeedbackParams) -> np.ndarray:
    """f_in = -K e_in - B dv_in, scaled to |f_in| <= f_max (N, in {in})."""
    f = -params.stiffness * np.asarray(e_in, dtype=float)
    if dv_in is not None:
        f = f - params.damping * np.asarray(dv_in, dtype=float)
    norm = math.sqrt(float(f.dot(f)))
    if norm > params.max_force:
        f *= params.max_force / norm
    return f
