"""Forward kinematics of the robot and its forceps from the measured joint positions."""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem, ValueProducer


class ToolKinematics(LeafSystem):
    """Computes the tip pose X_WF and the end-effector pose X_WE from q.

    .. pydrake_system::

        name: ToolKinematics
        input_ports:
        - q
        output_ports:
        - X_WF
        - X_WE

    - ``q`` (7): measured Panda joint positions (rad).
    - ``X_WF`` (RigidTransform): forceps tip frame F in W (x along the shaft).
    - ``X_WE`` (RigidTransform): end-effector frame E in W (the Panda flange).

    Uses its own context of ``plant`` (the controller's kinematic model: arm + end-effector,
    no scene), so it works the same against the simulated and the real robot.
    """

    def __init__(self, plant, frame_F, frame_E):
        super().__init__()
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._frame_F = frame_F
        self._frame_E = frame_E
        self._q_port = self.DeclareVectorInputPort(name="q", size=plant.num_positions())
        # Both poses come from one forward-kinematics pass per new q.
        self._poses = self.DeclareCacheEntry(
            description="X_WF, X_WE",
            value_producer=ValueProducer(allocate=lambda: AbstractValue.Make([RigidTransform()] * 2),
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

    def _calc_poses(self, context, value):
        self._plant.SetPositions(self._plant_context, self._q_port.Eval(context))
        value.set_value([self._frame_F.CalcPoseInWorld(self._plant_context),
                         self._frame_E.CalcPoseInWorld(self._plant_context)])
