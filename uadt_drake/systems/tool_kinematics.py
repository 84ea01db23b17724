"""Forward kinematics of the robot and its forceps from the measured joint positions."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.math import RigidTransform
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem, ValueProducer


class ToolKinematics(LeafSystem):
    """Computes the tip pose X_WF, the end-effector pose X_WE and E's Jacobian from q.

    .. pydrake_system::

        name: ToolKinematics
        input_ports:
        - q
        output_ports:
        - X_WF
        - X_WE
        - J_WE_E

    - ``q`` (7): measured Panda joint positions (rad).
    - ``X_WF`` (RigidTransform): forceps tip frame F in W (x along the shaft).
    - ``X_WE`` (RigidTransform): end-effector frame E in W (the Panda flange).
    - ``J_WE_E`` (6 x 7 array): the Jacobian of E's spatial velocity in W, expressed in E,
      with respect to v (= q̇), [w; v] rows; what differential IK needs, so the controller
      does not compute the kinematics a second time.

    Uses its own context of ``plant`` (one per Context) (the controller's kinematic model: arm + end-effector,
    no scene), so it works the same against the simulated and the real robot.
    """

    def __init__(self, plant, frame_F, frame_E):
        super().__init__()
        self._plant = plant
        self._frame_F = frame_F
        self._frame_E = frame_E
        self._q_port = self.DeclareVectorInputPort(name="q", size=plant.num_positions())
        self._world = plant.world_frame()
        self._origin = np.zeros(3)
        # Both poses and the Jacobian come from one forward-kinematics pass per new q, in a
        # plant context that is part of the cached value (so each Context has its own).
        self._poses = self.DeclareCacheEntry(
            description="X_WF, X_WE, J_WE_E",
            value_producer=ValueProducer(
                allocate=lambda: Value[object]([RigidTransform(), RigidTransform(), None, plant.CreateDefaultContext()]),
                calc=self._calc_poses),
            prerequisites_of_calc={self.input_port_ticket(self._q_port.get_index())})
        self.DeclareAbstractOutputPort(
            name="X_WF", alloc=lambda: AbstractValue.Make(RigidTransform()),
            calc=lambda context, value: value.set_value(self._poses.Eval(context)[0]),
            prerequisites_of_calc={self._poses.ticket()})
        self.DeclareAbstractOutputPort(
            name="X_WE", alloc=lambda: AbstractValue.Make(RigidTransform()),
            calc=lambda context, value: value.set_value(self._poses.Eval(context)[1]),
            prerequisites_of_calc={self._poses.ticket()})
        self.DeclareAbstractOutputPort(
            name="J_WE_E", alloc=lambda: AbstractValue.Make(np.zeros((6, plant.num_velocities()))),
            calc=lambda context, value: value.set_value(self._poses.Eval(context)[2]),
            prerequisites_of_calc={self._poses.ticket()})

    def _calc_poses(self, context, value):
        poses = value.get_mutable_value()
        context_ = poses[3]
        self._plant.SetPositions(context_, self._q_port.Eval(context))
        poses[:3] = (self._frame_F.CalcPoseInWorld(context_), self._frame_E.CalcPoseInWorld(context_),
                     self._plant.CalcJacobianSpatialVelocity(context_, JacobianWrtVariable.kV, self._frame_E,
                                                             self._origin, self._world, self._frame_E))
