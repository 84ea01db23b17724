"""What the browser console shows: the RCM point, the shaft line and the RCM error drawn in
Meshcat, the RCM slider, and the live read-outs that the console page polls."""

from __future__ import annotations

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

RCM_SLIDER = "RCM from tip (mm)"
SHAFT_LENGTH = FORCEPS_SHAFT_LENGTH  # drawn from the tip back along the shaft (m)
ERROR_MAGNIFICATION = 100.0
"""The RCM error segment is drawn this many times its length (a tenth of a millimetre is
invisible at the scene's scale)."""
# The RCM point's colour: where it would latch, then by its error (the paper's 0.1 / 0.5 mm).
_PROSPECTIVE_COLOR = Rgba(0.3, 0.7, 1.0, 0.7)
_ERROR_COLORS = ((1e-4, Rgba(0.1, 0.8, 0.2, 1.0)), (5e-4, Rgba(1.0, 0.7, 0.0, 1.0)), (math.inf, Rgba(0.9, 0.1, 0.1, 1.0)))


class RcmDistanceSlider(LeafSystem):
    """The RCM location along the shaft, from a Meshcat slider (the paper's RViz step).

    .. pydrake_system::

        name: RcmDistanceSlider
        output_ports:
        - rcm_distance

    - ``rcm_distance`` (1): the slider's value in m, sampled every ``period`` s; once the
      slider is removed (the RCM has latched) it keeps the last value.
    """

    def __init__(self, meshcat: Meshcat, *, value: float, lower: float, upper: float, period: float = 0.05):
        super().__init__()
        self._meshcat = meshcat
        meshcat.AddSlider(RCM_SLIDER, min=1000 * lower, max=1000 * upper, step=1.0, value=round(1000 * value))
        self._index = self.DeclareDiscreteState([round(1000 * value) / 1000])
        self.DeclareStateOutputPort("rcm_distance", self._index)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._sample)

    def _sample(self, context, discrete_state) -> None:
        if RCM_SLIDER in self._meshcat.GetSliderNames():
            discrete_state.get_mutable_vector(self._index).SetAtIndex(
                0, self._meshcat.GetSliderValue(RCM_SLIDER) / 1000)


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
    the shaft; the RCM point (light blue where it *would* latch, from the tip and the slider;
    once latched green, amber or red for an error under 0.1 mm, under 0.5 mm, or more); and
    the RCM error, the segment from the nominal RCM towards the shaft, drawn
    ``ERROR_MAGNIFICATION`` times its length. When the RCM latches it removes the slider. The read-outs go to the console's ``channel``.
    """

    def __init__(self, meshcat: Meshcat, channel: ConsoleChannel, mapping: Mapping, gripper: Gripper, *,
                 period: float = 1 / 30):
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
        if latched and RCM_SLIDER in m.GetSliderNames():
            m.DeleteSlider(RCM_SLIDER)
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
