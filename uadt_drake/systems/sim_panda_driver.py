"""The simulated Panda's joint-velocity interface (what the robot does with v_commanded)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class SimPandaVelocityInterface(LeafSystem):
    """Integrates the joint-velocity command into the reference that the joint controller tracks.

    .. pydrake_system::

        name: SimPandaVelocityInterface
        input_ports:
        - v_commanded
        output_ports:
        - x_desired

    - ``v_commanded`` (7): joint velocity command (rad/s), as sent to the robot.
    - ``x_desired`` (14): [q_ref; v_commanded], the joint reference (rad, rad/s) for the
      simulated robot's joint controller.

    q_ref starts at ``q0`` and advances by v_commanded·period every ``period`` s, the way
    the Panda's joint-velocity mode integrates a velocity command on the robot. q_ref is
    kept inside [q_lower, q_upper].
    """

    def __init__(self, q0, *, period: float, q_lower, q_upper):
        super().__init__()
        q0 = np.asarray(q0, dtype=float)
        self._n = q0.size
        self._period = float(period)
        self._q_lower = np.asarray(q_lower, dtype=float)
        self._q_upper = np.asarray(q_upper, dtype=float)
        self._v_port = self.DeclareVectorInputPort(name="v_commanded", size=self._n)
        self._q_index = self.DeclareDiscreteState(q0)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._period, offset_sec=0.0, update=self._update)
        self.DeclareVectorOutputPort(name="x_desired", size=2 * self._n, calc=self._calc_x_desired)

    def set_q_ref(self, context, q) -> None:
        context.SetDiscreteState(self._q_index, np.asarray(q, dtype=float))

    def _update(self, context, discrete_state):
        q = context.get_discrete_state(self._q_index).value()
        q_next = q + self._period * self._v_port.Eval(context)
        discrete_state.set_value(self._q_index, np.clip(q_next, self._q_lower, self._q_upper))

    def _calc_x_desired(self, context, output: BasicVector):
        output.SetFromVector(np.concatenate([
            context.get_discrete_state(self._q_index).value(), self._v_port.Eval(context)]))
