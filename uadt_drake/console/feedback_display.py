"""The haptic feedback in the browser console: an arrow at the tip and a read-out bar.

Without an Omega.7 the surgeon at the browser cannot feel the feedback, so the console shows
it: the force, mapped from {in} into W with the same rotation as the command
(R_W_in = R_WC R_C_in, eq. 1), drawn as an arrow from the tip (``ARROW_SCALE`` m per N), and
its size against the cap in the read-outs, where the page draws a bar and, on a gamepad whose
browser offers a vibration actuator, plays it as a rumble of that strength.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat, Rgba
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem

from uadt_drake.config import Feedback
from uadt_drake.console.channel import ConsoleChannel

ARROW_SCALE = 0.01
"""Arrow length per newton of feedback (m/N): the 3 N cap is 3 cm at the tip."""


class FeedbackDisplay(LeafSystem):
    """Draws the feedback force at the tip in Meshcat and puts it in the console's read-outs.

    .. pydrake_system::

        name: FeedbackDisplay
        input_ports:
        - f_in
        - gripper_force
        - X_WF

    - ``f_in`` (3): the force on the handle in {in} (N) (HapticFeedback's output).
    - ``gripper_force`` (1): N.
    - ``X_WF`` (RigidTransform): the tip.

    Every ``period`` s: the line ``console/feedback`` from the tip along R_W_in f_in, and the
    read-outs ``feedback_N`` (|f_in|), ``feedback_max_N``, ``feedback_W`` (the arrow's
    direction in W, unit or zero) and ``gripper_force_N``. ``feedback`` is the scenario's
    Feedback section (its ``max_force`` is the read-out's full scale); ``R_W_in`` takes {in}
    into W.
    """

    def __init__(self, meshcat: Meshcat, channel: ConsoleChannel, feedback: Feedback, *, R_W_in: np.ndarray,
                 period: float = 1 / 30):
        super().__init__()
        self._meshcat, self._channel = meshcat, channel
        self._R_W_in = np.asarray(R_W_in, dtype=float)
        self._max_force = float(feedback.max_force)
        self._f = self.DeclareVectorInputPort("f_in", 3)
        self._fg = self.DeclareVectorInputPort("gripper_force", 1)
        self._X_WF = self.DeclareAbstractInputPort("X_WF", AbstractValue.Make(RigidTransform()))
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareInitializationPublishEvent(self._publish)

    def _publish(self, context) -> EventStatus:
        f_W = self._R_W_in @ np.asarray(self._f.Eval(context))
        p_WF = self._X_WF.Eval(context).translation()
        size = float(np.linalg.norm(f_W))
        self._meshcat.SetLine("console/feedback", np.column_stack([p_WF, p_WF + ARROW_SCALE * f_W]),
                              line_width=6.0, rgba=Rgba(1.0, 0.45, 0.0, 1.0))
        self._channel.update_status(
            feedback_N=size, feedback_max_N=self._max_force,
            feedback_W=(f_W / size).tolist() if size > 0 else [0.0, 0.0, 0.0],
            gripper_force_N=float(self._fg.Eval(context)[0]) if math.isfinite(self._fg.Eval(context)[0]) else 0.0)
        return EventStatus.Succeeded()
