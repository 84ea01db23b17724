"""The gripper controller: the Omega.7's gripper opening to the forceps jaw set-point."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from uadt_drake.config import PAPER_TORQUE_LIMIT, Gripper

# The paper's Maxon motor: 0.5 N·m maximum output torque (section II-A).
MAX_MOTOR_TORQUE = PAPER_TORQUE_LIMIT


class GripperController(LeafSystem):
    """Opening 0..1 -> jaw position set-point, inside the jaw's range, rate-limited.

    .. pydrake_system::

        name: GripperController
        input_ports:
        - gripper_opening
        output_ports:
        - jaw_position_desired

    - ``gripper_opening`` (1): 0 closed, 1 open. Values outside [0, 1] are clipped; a
      non-finite value holds the last set-point.
    - ``jaw_position_desired`` (1): jaw angle set-point (rad), in [jaw_closed, jaw_open];
      what the EPOS4 position controller receives (converted to motor units by its driver).

    The set-point moves toward jaw_closed + opening·(jaw_open - jaw_closed) at no more than
    ``max_jaw_speed`` (rad/s), updated every ``update_period`` s: the fields of ``gripper``,
    the scenario's Gripper section. The motor torque limit
    (``max_motor_torque``, at most the paper's 0.5 N·m) is the drive's current limit; it is
    validated here and applied by whichever drive runs the jaw (the simulated actuator's
    effort limit, or the EPOS4's current limit).
    """

    def __init__(self, gripper: Gripper, *, initial_opening: float = 0.0):
        super().__init__()
        period, jaw_closed, jaw_open = gripper.update_period, gripper.jaw_closed, gripper.jaw_open
        max_jaw_speed, max_motor_torque = gripper.max_jaw_speed, gripper.max_motor_torque
        if not jaw_open > jaw_closed:
            raise ValueError(f"GripperController: jaw_open ({jaw_open}) must exceed jaw_closed ({jaw_closed})")
        if not max_jaw_speed > 0:
            raise ValueError(f"GripperController: max_jaw_speed must be > 0, got {max_jaw_speed}")
        if not 0 < max_motor_torque <= MAX_MOTOR_TORQUE:
            raise ValueError(
                f"GripperController: max_motor_torque must be in (0, {MAX_MOTOR_TORQUE}] N·m, got {max_motor_torque}")
        self.jaw_closed = float(jaw_closed)
        self.jaw_open = float(jaw_open)
        self.max_motor_torque = float(max_motor_torque)
        self._period = float(period)
        self._step = float(max_jaw_speed) * self._period
        self._opening_port = self.DeclareVectorInputPort(name="gripper_opening", size=1)
        q0 = self.jaw_target(initial_opening)
        self._state_index = self.DeclareDiscreteState(np.array([q0]))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._period, offset_sec=0.0, update=self._update)
        self.DeclareStateOutputPort("jaw_position_desired", self._state_index)

    def jaw_target(self, opening: float) -> float:
        opening = min(max(float(opening), 0.0), 1.0)
        return self.jaw_closed + opening * (self.jaw_open - self.jaw_closed)

    def _update(self, context, discrete_state):
        q = context.get_discrete_state(self._state_index).GetAtIndex(0)
        opening = self._opening_port.Eval(context)[0]
        if not np.isfinite(opening):
            return
        dq = min(max(self.jaw_target(opening) - q, -self._step), self._step)
        discrete_state.set_value(self._state_index, [q + dq])
