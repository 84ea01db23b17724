"""What the browser console shows: the RCM point, the shaft line and the RCM error drawn in
Meshcat, the page's RCM control, and the live read-outs that the console page polls."""

from __future__ import annotations

import logging
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem

from uadt_drake.config import FORCEPS_SHAFT_LENGTH
from uadt_drake.console.channel import ConsoleChannel
from uadt_drake.config import Gripper, Mapping
from uadt_drake.systems.pedal_gate import ENGAGED, FAULT_NAMES, LATCHED, SafetyState

_LOG = logging.getLogger("uadt_drake.console")
SHAFT_LENGTH = FORCEPS_SHAFT_LENGTH  # drawn from the tip back along the shaft (m)
ERROR_MAGNIFICATION = 100.0
FRAME_PERIOD = 1 / 30
"""The console's drawing period (s): console.js draws at most 30 frames a second unless the
page's ``?fps=`` says otherwise, so the scene (MeshcatVisualizer) and the drawings here are
published at that rate, not at Meshcat's default 64 Hz (which the page would not show, and
which costs the simulation and the browser a message each)."""
"""The RCM error segment is drawn this many times its length (a tenth of a millimetre is
invisible at the scene's scale)."""
# The RCM point's colour: where it would latch, then by its error (the paper's 0.1 / 0.5 mm).
_PROSPECTIVE_COLOR = Rgba(0.3, 0.7, 1.0, 0.7)
_ERROR_COLORS = ((1e-4, Rgba(0.1, 0.8, 0.2, 1.0)), (5e-4, Rgba(1.0, 0.7, 0.0, 1.0)), (math.inf, Rgba(0.9, 0.1, 0.1, 1.0)))


class ConsoleRcmDistance(LeafSystem):
    """The RCM location along the shaft, from the console page's RCM control (the paper's
    RViz step), behind the console's token and origin checks (server.py). Meshcat carries no
    control: its websocket answers any origin, so it is a view only.

    .. pydrake_system::

        name: ConsoleRcmDistance
        input_ports:
        - enabled
        output_ports:
        - rcm_distance

    - ``enabled`` (1): the pedal gate's; the page's value is taken only while it is 0 (the
      pedals released), so nothing the page says moves the RCM under a moving arm.
    - ``rcm_distance`` (1): in m, starting at ``value``; every ``period`` s the page's latest
      ``rcm_mm`` is clamped to [``lower``, ``upper``] and taken. Each change is logged
      (``changes``, and the ``uadt_drake.console`` logger).
    """

    def __init__(self, channel: ConsoleChannel, *, value: float, lower: float, upper: float, period: float = 0.05):
        super().__init__()
        self._channel = channel
        self.lower, self.upper = self._lower, self._upper = float(lower), float(upper)
        self._enabled = self.DeclareVectorInputPort("enabled", 1)
        self._index = self.DeclareDiscreteState([min(max(float(value), self._lower), self._upper)])
        self._changes = self.DeclareAbstractState(AbstractValue.Make(()))
        self.DeclareStateOutputPort("rcm_distance", self._index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._sample)

    def changes(self, context) -> tuple:
        """((t, requested mm, taken m), ...) in this Context, from the root's or the system's."""
        return context.get_abstract_state(self._changes).get_value()

    def _sample(self, context, state):
        if self._enabled.HasValue(context) and self._enabled.Eval(context)[0] != 0.0:
            return EventStatus.DidNothing()
        requested = self._channel.latest()[0].rcm_mm
        if requested is None or not math.isfinite(requested):
            return EventStatus.DidNothing()
        taken = min(max(requested / 1000.0, self._lower), self._upper)
        if taken == context.get_discrete_state(self._index).GetAtIndex(0):
            return EventStatus.DidNothing()
        state.get_mutable_discrete_state(self._index).SetAtIndex(0, taken)
        state.get_mutable_abstract_state(self._changes).set_value(
            self.changes(context) + ((context.get_time(), requested, taken),))
        _LOG.info("console: RCM %.1f mm from the tip (asked %.1f mm, range %.0f-%.0f mm) at t = %.3f s",
                  1000 * taken, requested, 1000 * self._lower, 1000 * self._upper, context.get_time())
        return EventStatus.Succeeded()


class ConsoleDisplay(LeafSystem):
    """Draws the RCM, the shaft and the RCM error in Meshcat and fills the console read-outs.

    .. pydrake_system::

        name: ConsoleDisplay
        input_ports:
        - X_WF
        - p_W_rcm
        - X_WC
        - rcm_latched
        - rcm_error
        - rcm_distance
        - safety_state
        - pedal
        - gripper_opening
        - jaw

    Every ``period`` s it draws, under ``/console``: the shaft line from the tip back along
    the shaft; the RCM point (light blue where it *would* latch, from the tip and the page's RCM control;
    once latched green, amber or red for an error under 0.1 mm, under 0.5 mm, or more); and
    the RCM error, the segment from the nominal RCM towards the shaft, drawn
    ``ERROR_MAGNIFICATION`` times its length. The read-outs go to the console's ``channel``.
    """

    def __init__(self, meshcat: Meshcat, channel: ConsoleChannel, mapping: Mapping, gripper: Gripper, *,
                 period: float = FRAME_PERIOD):
        super().__init__()
        self._meshcat, self._channel = meshcat, channel
        self._alpha_t, self._alpha_r, self._jaw_open = mapping.alpha_t, mapping.alpha_r, gripper.jaw_open
        self._X_WF = self.DeclareAbstractInputPort("X_WF", AbstractValue.Make(RigidTransform()))
        self._p_W_rcm = self.DeclareVectorInputPort("p_W_rcm", 3)
        self._X_WC = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        self._latched = self.DeclareVectorInputPort("rcm_latched", 1)
        self._rcm_error = self.DeclareVectorInputPort("rcm_error", 1)
        self._rcm_distance = self.DeclareVectorInputPort("rcm_distance", 1)
        self._safety = self.DeclareVectorInputPort("safety_state", len(SafetyState._fields))
        self._pedal = self.DeclareVectorInputPort("pedal", 1)
        self._gripper = self.DeclareVectorInputPort("gripper_opening", 1)
        self._jaw = self.DeclareVectorInputPort("jaw", 1)
        # The colour the RCM point has in the Meshcat scene: a mirror of that scene (outside
        # the Diagram, shared by every Context that draws into it), not of the run.
        self._drawn_color = None
        meshcat.SetLine("console/shaft", np.array([[0.0, -SHAFT_LENGTH], [0.0, 0.0], [0.0, 0.0]]),
                        line_width=2.0, rgba=Rgba(0.1, 0.6, 1.0, 1.0))
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareInitializationPublishEvent(self._publish)

    def _publish(self, context) -> EventStatus:
        X_WF = self._X_WF.Eval(context)
        p_WF, x_F = X_WF.translation(), X_WF.rotation().matrix()[:, 0]
        latched = bool(self._latched.Eval(context)[0] == 1.0)
        distance = float(self._rcm_distance.Eval(context)[0])
        p_W_rcm = self._p_W_rcm.Eval(context) if latched else p_WF - distance * x_F
        on_shaft = self._X_WC.Eval(context).translation() if latched else p_W_rcm  # {C}: the nearest shaft point
        rcm_error = float(self._rcm_error.Eval(context)[0]) if latched else 0.0
        safety = SafetyState(self._safety.Eval(context))
        mode = safety.mode

        m = self._meshcat
        color = next(c for bound, c in _ERROR_COLORS if rcm_error < bound) if latched else _PROSPECTIVE_COLOR
        if color is not self._drawn_color:
            m.SetObject("console/rcm", Sphere(0.0025), color)
            self._drawn_color = color
        m.SetTransform("console/rcm", RigidTransform(p_W_rcm))
        m.SetTransform("console/shaft", X_WF)
        m.SetLine("console/rcm_error", np.column_stack([p_W_rcm, p_W_rcm + ERROR_MAGNIFICATION * (on_shaft - p_W_rcm)]),
                  line_width=4.0, rgba=Rgba(1.0, 0.2, 0.8, 1.0))

        state = "engaged" if mode == ENGAGED else "latched" if mode == LATCHED else "idle"
        self._channel.update_status(
            t=context.get_time(), p_WF=p_WF.tolist(), x_F=x_F.tolist(), p_W_rcm=np.asarray(p_W_rcm).tolist(),
            rcm_latched=latched, rcm_distance_mm=1000 * (float(np.dot(p_WF - p_W_rcm, x_F)) if latched else distance),
            rcm_error_mm=1000 * rcm_error, pedal=bool(self._pedal.Eval(context)[0] == 1.0), gate=state,
            ramp=float(safety.ramp), fault=FAULT_NAMES.get(int(safety.fault), "unknown") if mode == LATCHED else "",
            rejected_inputs=int(safety.dropped), alpha_t=self._alpha_t, alpha_r=self._alpha_r,
            gripper_opening=float(self._gripper.Eval(context)[0]),
            jaw_opening=float(self._jaw.Eval(context)[0]) / self._jaw_open if self._jaw_open else math.nan)
        return EventStatus.Succeeded()
