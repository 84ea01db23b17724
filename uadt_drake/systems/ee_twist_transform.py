"""The end-effector twist transform: equation (6) of the paper, section II-B."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.framework import BasicVector, LeafSystem



class EeTwistTransform(LeafSystem):
    """Expresses the RCM-constrained twist about {C} as the twist of the end-effector E.

    .. pydrake_system::

        name: EeTwistTransform
        input_ports:
        - V_WC_C
        - X_WC
        - X_WE
        output_ports:
        - V_WE_E

    - ``V_WC_C`` (6): tool spatial velocity about {C}'s origin, in W, expressed in C, [w; v].
    - ``X_WC`` (RigidTransform): pose of {C} in W.
    - ``X_WE`` (RigidTransform): measured pose of the Panda end-effector frame E in W.
    - ``V_WE_E`` (6): the same rigid-body motion as the spatial velocity of E's origin,
      expressed in E, [w; v] (rad/s, m/s); what the robot's velocity controller takes.

    Equation (6): w_E = R_EC w_C; v_E = R_EC v_C + t x w_E, with t = p_EC_E the position of
    {C}'s origin from E's origin, expressed in E. (This is SpatialVelocity.Shift by
    p_CE = -t: v_E = v_C + w x p_CE = v_C + t x w.)
    """

    def __init__(self):
        super().__init__()
        self._V_WC_C_port = self.DeclareVectorInputPort(name="V_WC_C", size=6)
        self._X_WC_port = self.DeclareAbstractInputPort(
            name="X_WC", model_value=AbstractValue.Make(RigidTransform()))
        self._X_WE_port = self.DeclareAbstractInputPort(
            name="X_WE", model_value=AbstractValue.Make(RigidTransform()))
        self.DeclareVectorOutputPort(
            name="V_WE_E", size=6, calc=self._calc_V_WE_E,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc_V_WE_E(self, context, output: BasicVector):
        output.SetFromVector(shift_twist_to_ee_scalar(self._V_WC_C_port.Eval(context), self._X_WC_port.Eval(context),
                                                      self._X_WE_port.Eval(context)))


def shift_twist_to_ee(V_WC_C, X_WC: RigidTransform, X_WE: RigidTransform) -> np.ndarray:
    """Equation (6): V_WC_C [w; v] about C's origin -> V_WE_E [w; v].

    Through Drake's types this is X_EC = X_WE⁻¹ X_WC; the twist re-expressed in E (R_EC),
    then shifted from C's origin to E's by p_CE_E = -p_EC_E (SpatialVelocity.Shift:
    v_E = v_C + w x p_CE) (``shift_twist_to_ee_drake``); computed on floats
    (``shift_twist_to_ee_scalar``), equal up to rounding."""
    return np.array(shift_twist_to_ee_scalar(V_WC_C, X_WC, X_WE))


def shift_twist_to_ee_drake(V_WC_C, X_WC: RigidTransform, X_WE: RigidTransform) -> np.ndarray:
    """shift_twist_to_ee through Drake's RigidTransform and SpatialVelocity."""
    X_EC = X_WE.InvertAndCompose(X_WC)
    return SpatialVelocity(V_WC_C).Rotate(X_EC.rotation()).Shift(-X_EC.translation()).get_coeffs()


def shift_twist_to_ee_scalar(V_WC_C, X_WC: RigidTransform, X_WE: RigidTransform) -> tuple:
    """shift_twist_to_ee on Python floats, as a tuple (the same rigid-body motion as
    shift_twist_to_ee_drake, equal up to rounding), for the per-tick path: two matrix reads
    and some 60 multiplications cost about half of the five Drake calls (each ~1 µs from
    Python).

    The twist is expressed in W (R_WC), shifted from C's origin to E's (v += w x p_CE_W, with
    p_CE_W = p_WE - p_WC), then expressed in E (R_EW = R_WEᵀ)."""
    (c00, c01, c02, cx), (c10, c11, c12, cy), (c20, c21, c22, cz) = X_WC.GetAsMatrix34().tolist()
    (e00, e01, e02, ex), (e10, e11, e12, ey), (e20, e21, e22, ez) = X_WE.GetAsMatrix34().tolist()
    w0, w1, w2, v0, v1, v2 = V_WC_C.tolist() if hasattr(V_WC_C, "tolist") else V_WC_C
    a0, a1, a2 = c00 * w0 + c01 * w1 + c02 * w2, c10 * w0 + c11 * w1 + c12 * w2, c20 * w0 + c21 * w1 + c22 * w2
    b0, b1, b2 = c00 * v0 + c01 * v1 + c02 * v2, c10 * v0 + c11 * v1 + c12 * v2, c20 * v0 + c21 * v1 + c22 * v2
    r0, r1, r2 = ex - cx, ey - cy, ez - cz
    b0, b1, b2 = b0 + a1 * r2 - a2 * r1, b1 + a2 * r0 - a0 * r2, b2 + a0 * r1 - a1 * r0
    return (e00 * a0 + e10 * a1 + e20 * a2, e01 * a0 + e11 * a1 + e21 * a2, e02 * a0 + e12 * a1 + e22 * a2,
            e00 * b0 + e10 * b1 + e20 * b2, e01 * b0 + e11 * b1 + e21 * b2, e02 * b0 + e12 * b1 + e22 * b2)
