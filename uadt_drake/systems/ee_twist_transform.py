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
        output.SetFromVector(shift_twist_to_ee(self._V_WC_C_port.Eval(context), self._X_WC_port.Eval(context),
                                               self._X_WE_port.Eval(context)))


def shift_twist_to_ee(V_WC_C, X_WC: RigidTransform, X_WE: RigidTransform) -> np.ndarray:
    """Equation (6) through Drake's types: V_WC_C [w; v] about C's origin -> V_WE_E [w; v].

    X_EC = X_WE⁻¹ X_WC; the twist re-expressed in E (R_EC), then shifted from C's origin to
    E's by p_CE_E = -p_EC_E (SpatialVelocity.Shift: v_E = v_C + w x p_CE)."""
    X_EC = X_WE.InvertAndCompose(X_WC)
    return SpatialVelocity(V_WC_C).Rotate(X_EC.rotation()).Shift(-X_EC.translation()).get_coeffs()
