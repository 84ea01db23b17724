"""The robot side of the teleoperation: an end-effector twist to joint velocities.

On the real robot the paper uses Franka's Cartesian velocity interface. Here the twist is
resolved with Drake's differential inverse kinematics (DoDifferentialInverseKinematics), so
the same joint-velocity command can drive the simulated Panda or, over LCM, the real one in
joint-velocity mode.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DifferentialInverseKinematicsStatus,
    DoDifferentialInverseKinematics,
)
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem


class CartesianVelocityController(LeafSystem):
    """Differential IK at a fixed rate, within joint position, velocity and acceleration limits.

    .. pydrake_system::

        name: CartesianVelocityController
        input_ports:
        - V_WE_E
        - q
        output_ports:
        - v_commanded
        - diff_ik_status

    - ``V_WE_E`` (6): desired spatial velocity of the end-effector E in W, expressed in E,
      [w; v] (rad/s, m/s).
    - ``q`` (7): measured joint positions (rad).
    - ``v_commanded`` (7): joint velocity command (rad/s), latched every ``period`` s.
    - ``diff_ik_status`` (1): DifferentialInverseKinematicsStatus of the last solve
      (0 solved, 1 no solution, 2 stuck).

    Each period it solves Drake's differential-IK program: the joint velocity whose end-
    effector twist has the direction of V_WE_E and as much of its magnitude as the limits
    allow (so a limited command is scaled, never bent, and an RCM pivot stays a pivot), with
    q + v·dt inside the joint limits, |v| within the velocity limits and |v - v_prev|/dt
    within the acceleration limits. If no such velocity exists (a direction change faster
    than the acceleration limits allow), the previous command is decelerated at the
    acceleration limit. There is no null-space centering, so a zero twist gives v = 0.
    """

    def __init__(self, plant, frame_E, *, period: float, q_lower, q_upper, v_max, a_max):
        super().__init__()
        n = plant.num_velocities()
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._frame_E = frame_E
        self._period = float(period)
        self._a_step = np.asarray(a_max, dtype=float) * self._period
        params = DifferentialInverseKinematicsParameters(plant.num_positions(), n)
        params.set_time_step(self._period)
        params.set_joint_position_limits((np.asarray(q_lower, float), np.asarray(q_upper, float)))
        params.set_joint_velocity_limits((-np.asarray(v_max, float), np.asarray(v_max, float)))
        params.set_joint_acceleration_limits((-np.asarray(a_max, float), np.asarray(a_max, float)))
        params.set_joint_centering_gain(np.zeros((n, n)))
        self._params = params

        self._V_port = self.DeclareVectorInputPort(name="V_WE_E", size=6)
        self._q_port = self.DeclareVectorInputPort(name="q", size=plant.num_positions())
        self._v_index = self.DeclareDiscreteState(n)
        self._status_index = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._period, offset_sec=0.0, update=self._update)
        self.DeclareStateOutputPort("v_commanded", self._v_index)
        self.DeclareStateOutputPort("diff_ik_status", self._status_index)

    @property
    def parameters(self) -> DifferentialInverseKinematicsParameters:
        return self._params

    def _update(self, context, discrete_state):
        q = self._q_port.Eval(context)
        V = self._V_port.Eval(context)
        v_prev = context.get_discrete_state(self._v_index).value()
        self._plant.SetPositions(self._plant_context, q)
        J_WE_E = self._plant.CalcJacobianSpatialVelocity(
            self._plant_context, JacobianWrtVariable.kV, self._frame_E, np.zeros(3),
            self._plant.world_frame(), self._frame_E)
        result = DoDifferentialInverseKinematics(q, v_prev, V, J_WE_E, self._params)
        if result.status == DifferentialInverseKinematicsStatus.kNoSolutionFound:
            v_next = v_prev - np.clip(v_prev, -self._a_step, self._a_step)
        else:
            v_next = result.joint_velocities
        discrete_state.set_value(self._v_index, v_next)
        discrete_state.set_value(self._status_index, [float(int(result.status))])
