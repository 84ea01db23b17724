"""A robot that tracks the commanded tool twist exactly: the forceps tip pose integrated from it.

For closed-loop tests of what sits before the robot (the feedback, the fixtures) at a cost of
microseconds a step instead of a MultibodyPlant's milliseconds. What it leaves out, and the
Diagram's simulated Panda has: differential IK and its limits, the joint controller's
tracking error, the arm's dynamics.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import EventStatus, LeafSystem

from uadt_drake.maths.spatial import cross3


class KinematicTool(LeafSystem):
    """Integrates the tool twist about {C} into the tip pose X_WF.

    .. pydrake_system::

        name: KinematicTool
        input_ports:
        - V_WC_C
        - X_WC
        output_ports:
        - X_WF

    - ``V_WC_C`` (6): the tool's twist about C's origin, measured in W, expressed in C, [w; v].
    - ``X_WC`` (RigidTransform): {C} in W (the RCM mapper's output).
    - ``X_WF`` (RigidTransform): the tip pose, from the state (no direct feedthrough).

    Each ``period``: w_W = R_WC w_C, the tip's velocity v_F = R_WC v_C + w_W x (p_WF - p_WC), then
    p_WF += period v_F and R_WF = exp(period [w_W]x) R_WF (RotationMatrix from an angle-axis).
    """

    def __init__(self, X_WF0: RigidTransform, *, period: float):
        super().__init__()
        self._V = self.DeclareVectorInputPort("V_WC_C", 6)
        self._X_WC = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        self._pose = self.DeclareAbstractState(AbstractValue.Make(RigidTransform(X_WF0)))
        self._period = float(period)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._step)
        self.DeclareAbstractOutputPort(
            "X_WF", lambda: AbstractValue.Make(RigidTransform()),
            lambda context, value: value.set_value(context.get_abstract_state(self._pose).get_value()),
            prerequisites_of_calc={self.all_state_ticket()})

    def _step(self, context, state):
        V = np.asarray(self._V.Eval(context))
        if not V.any():
            return EventStatus.DidNothing()
        X_WF = context.get_abstract_state(self._pose).get_value()
        X_WC = self._X_WC.Eval(context)
        R_WC = X_WC.rotation().matrix()
        w_W = R_WC @ V[:3]
        v_F = R_WC @ V[3:] + cross3(w_W, X_WF.translation() - X_WC.translation())
        angle = float(np.linalg.norm(w_W)) * self._period
        R = X_WF.rotation()
        if angle > 0.0:
            from pydrake.common.eigen_geometry import AngleAxis
            R = RotationMatrix(AngleAxis(angle, w_W / np.linalg.norm(w_W))).multiply(R)
        state.get_mutable_abstract_state(self._pose).set_value(
            RigidTransform(R, X_WF.translation() + self._period * v_F))
        return EventStatus.Succeeded()
