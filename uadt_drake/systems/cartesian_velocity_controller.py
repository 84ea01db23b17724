"""The robot side of the teleoperation: an end-effector twist to joint velocities.

On the real robot the paper uses Franka's Cartesian velocity interface. Here the twist is
resolved by differential inverse kinematics, Drake's program (see uadt_drake.diff_ik), so
the same joint-velocity command can drive the simulated Panda or, over LCM, the real one
in joint-velocity mode.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DifferentialInverseKinematicsStatus,
    DoDifferentialInverseKinematics,
)
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem

from uadt_drake.diff_ik import (min_norm_velocity, null_space_decomposition, solve_two_variable,
                                 velocity_bounds)

SOLVED, NO_SOLUTION, STUCK = 0, 1, 2
_STUCK_SCALING = 0.01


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
        - twist_scaling

    - ``V_WE_E`` (6): desired spatial velocity of the end-effector E in W, expressed in E,
      [w; v] (rad/s, m/s).
    - ``q`` (7): measured joint positions (rad).
    - ``v_commanded`` (7): joint velocity command (rad/s), latched every ``period`` s.
    - ``diff_ik_status`` (1): 0 solved, 1 no solution (braking), 2 stuck (scaling < 1 %).
    - ``twist_scaling`` (1): alpha, the fraction of V_WE_E realized (1 when no limit binds).

    Each period it solves Drake's differential-IK program: the joint velocity whose end-
    effector twist has the direction of V_WE_E and as much of its magnitude as the limits
    allow (a limited command is scaled, never bent, so an RCM pivot stays a pivot), with
    q + v·dt inside the joint limits, |v| within the velocity limits and |v - v_prev|/dt
    within the acceleration limits. If no such velocity exists (a direction change faster
    than the acceleration limits allow), the previous command is braked at the acceleration
    limit. There is no null-space centering, so a zero twist from rest gives v = 0.
    """

    def __init__(self, plant, frame_E, *, period: float, q_lower, q_upper, v_max, a_max):
        super().__init__()
        n = plant.num_velocities()
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._frame_E = frame_E
        self._period = float(period)
        self._q_lower = np.asarray(q_lower, dtype=float)
        self._q_upper = np.asarray(q_upper, dtype=float)
        self._v_max = np.asarray(v_max, dtype=float)
        self._a_max = np.asarray(a_max, dtype=float)
        params = DifferentialInverseKinematicsParameters(plant.num_positions(), n)
        params.set_time_step(self._period)
        params.set_joint_position_limits((self._q_lower, self._q_upper))
        params.set_joint_velocity_limits((-self._v_max, self._v_max))
        params.set_joint_acceleration_limits((-self._a_max, self._a_max))
        params.set_joint_centering_gain(np.zeros((n, n)))
        self._params = params

        self._V_port = self.DeclareVectorInputPort(name="V_WE_E", size=6)
        self._q_port = self.DeclareVectorInputPort(name="q", size=plant.num_positions())
        self._v_index = self.DeclareDiscreteState(n)
        self._status_index = self.DeclareDiscreteState(np.array([SOLVED, 1.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._period, offset_sec=0.0, update=self._update)
        self.DeclareStateOutputPort("v_commanded", self._v_index)
        self.DeclareVectorOutputPort(
            name="diff_ik_status", size=1,
            calc=lambda context, out: out.SetAtIndex(0, context.get_discrete_state(self._status_index).GetAtIndex(0)),
            prerequisites_of_calc={self.discrete_state_ticket(self._status_index)})
        self.DeclareVectorOutputPort(
            name="twist_scaling", size=1,
            calc=lambda context, out: out.SetAtIndex(0, context.get_discrete_state(self._status_index).GetAtIndex(1)),
            prerequisites_of_calc={self.discrete_state_ticket(self._status_index)})

    @property
    def parameters(self) -> DifferentialInverseKinematicsParameters:
        """The limits, as Drake's DifferentialInverseKinematicsParameters."""
        return self._params

    def solve(self, q, v_prev, V_WE_E) -> tuple[np.ndarray, int, float]:
        """One differential-IK step: (v_next, status, alpha)."""
        self._plant.SetPositions(self._plant_context, q)
        J_WE_E = self._plant.CalcJacobianSpatialVelocity(
            self._plant_context, JacobianWrtVariable.kV, self._frame_E, np.zeros(3),
            self._plant.world_frame(), self._frame_E)
        lo, hi = velocity_bounds(q, v_prev, self._period, self._q_lower, self._q_upper,
                                 self._v_max, self._a_max)
        v_star = min_norm_velocity(J_WE_E, V_WE_E)
        if v_star is not None and (v_star >= lo).all() and (v_star <= hi).all():
            return v_star, SOLVED, 1.0
        decomposition = null_space_decomposition(J_WE_E, V_WE_E)
        if decomposition is None:
            result = DoDifferentialInverseKinematics(q, v_prev, V_WE_E, J_WE_E, self._params)
            if result.status == DifferentialInverseKinematicsStatus.kNoSolutionFound:
                return self._brake(v_prev), NO_SOLUTION, 0.0
            status = STUCK if result.status == DifferentialInverseKinematicsStatus.kStuck else SOLVED
            return np.clip(result.joint_velocities, lo, hi), status, float("nan")
        v_star, null = decomposition
        solution = solve_two_variable(v_star, null, lo, hi)
        if solution is None:
            return self._brake(v_prev), NO_SOLUTION, 0.0
        alpha, beta = solution
        v_next = np.clip(alpha * v_star + beta * null, lo, hi)
        return v_next, (STUCK if alpha < _STUCK_SCALING and np.any(V_WE_E) else SOLVED), alpha

    def _brake(self, v_prev):
        step = self._a_max * self._period
        return v_prev - np.clip(v_prev, -step, step)

    def _update(self, context, discrete_state):
        v_next, status, alpha = self.solve(
            self._q_port.Eval(context), context.get_discrete_state(self._v_index).value(),
            self._V_port.Eval(context))
        discrete_state.set_value(self._v_index, v_next)
        discrete_state.set_value(self._status_index, [float(status), alpha])
