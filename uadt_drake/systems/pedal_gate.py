"""The dual-pedal gate: motion passes only while both pedals are pressed (paper, II-A)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class PedalGate(LeafSystem):
    """Passes the haptic twist while the both-pedals signal is 1, else outputs zero.

    .. pydrake_system::

        name: PedalGate
        input_ports:
        - V_in
        - pedal
        output_ports:
        - V_in_gated
        - enabled

    - ``V_in`` (6): haptic twist in {in}, [w; v] (rad/s, m/s).
    - ``pedal`` (1): 1 when both pedals are pressed. Anything other than exactly 1 (0, a
      half-pressed analog value, NaN) closes the gate: only a clear "both pressed" moves.
    - ``V_in_gated`` (6): ``V_in`` when the gate is open, zero otherwise. A twist with a
      non-finite component is never passed.
    - ``enabled`` (1): 1 while the gate is open (both pedals pressed), else 0. Downstream
      blocks that would otherwise move the robot on their own (the RCM mapper's drift
      correction) hold still while it is 0: with the pedals released, nothing moves.
    """

    def __init__(self):
        super().__init__()
        self._V_in_port = self.DeclareVectorInputPort(name="V_in", size=6)
        self._pedal_port = self.DeclareVectorInputPort(name="pedal", size=1)
        self.DeclareVectorOutputPort(
            name="V_in_gated", size=6, calc=self._calc_gated,
            prerequisites_of_calc={self.all_input_ports_ticket()})

        self.DeclareVectorOutputPort(
            name="enabled", size=1,
            calc=lambda context, output: output.SetAtIndex(0, float(self._pedal_port.Eval(context)[0] == 1.0)),
            prerequisites_of_calc={self.input_port_ticket(self._pedal_port.get_index())})

    def _calc_gated(self, context, output: BasicVector):
        if self._pedal_port.Eval(context)[0] != 1.0:
            output.SetZero()
            return
        V_in = self._V_in_port.Eval(context)
        if not np.isfinite(V_in).all():
            output.SetZero()
            return
        output.SetFromVector(V_in)
