"""The Panda's driver played in process, for the fault-injection rigs, which run in simulated time.

``build_panda_sim_driver`` is a lighter, in-process stand-in for drake-franka-driver than the
process ``uadt-drake panda-sim-driver`` (uadt_drake/standins/panda_driver.py, where each
behaviour names the driver's source line): the simulated station (``make_station``),
commanded over LCM by ``FrankaDriverEmulator``, its state reported on LCM at the control rate
by ``PandaStatusEncoder`` and ``StatusPublisher``, which fault injection can make report a
reflex or fall silent.

The emulator checks the commands with the process stand-in's functions (``check_control_mode``,
``check_joint_velocities``: franka_driver.cc 377-381, 392-395), so both refuse the same commands
with the same ``ControlLoopException``. One difference, for the rigs' clocks: it expires the held
command ``expire_sec`` after it *arrived*, in simulated time, where the driver compares the
command's ``utime`` with its own clock (franka_driver.cc 383-390): the rig's commands are
stamped with the wall clock while the rig runs in simulated time.
"""

import numpy as np
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.lcm import LcmInterfaceSystem, LcmSubscriberSystem
from pydrake.systems.primitives import ConstantVectorSource

from uadt_drake.standins.panda_driver import (NUM_JOINTS, arm_scenario, check_control_mode,
                                              check_joint_velocities, status_message)
from uadt_drake.station import make_station


class FrankaDriverEmulator(LeafSystem):
    """What drake-franka-driver does with a velocity command, for the simulated arm.

    .. pydrake_system::

        name: FrankaDriverEmulator
        input_ports:
        - lcmt_panda_command
        output_ports:
        - velocity

    - ``lcmt_panda_command`` (abstract): the latest command message received.
    - ``velocity`` (7): joint velocity the arm runs (rad/s): the held command's, or zero when
      no command arrived within ``expire_sec`` (the driver's watchdog; measured in the
      simulation's time, which is wall-clock time when it runs in real time).

    Every ``period`` s: a message with a new ``utime`` replaces the held command (the driver's
    ``HandleCommandMessage``, franka_driver.cc 684-688) and is checked as the driver checks it
    (``check_control_mode``, ``check_joint_velocities``); a command that fails stops the
    simulation with ControlLoopException, as it ends the driver's control loop.

    State (discrete, in the Context): the velocity run (7), and the held command's
    [utime (µs, NaN before the first), arrival time (s, -inf before the first)].
    """

    def __init__(self, *, expire_sec: float = 0.1, period: float = 0.001):
        super().__init__()
        self._expire_sec = float(expire_sec)
        self._message_port = self.DeclareAbstractInputPort(
            "lcmt_panda_command", AbstractValue.Make(lcmt_panda_command()))
        self._v_index = self.DeclareDiscreteState(NUM_JOINTS)
        self._held_index = self.DeclareDiscreteState(np.array([np.nan, -np.inf]))
        self.DeclarePeriodicDiscreteUpdateEvent(period_sec=period, offset_sec=0.0, update=self._update)
        self.DeclareStateOutputPort("velocity", self._v_index)

    def _update(self, context, discrete_state):
        message = self._message_port.Eval(context)
        now = context.get_time()
        last_utime, last_arrival = context.get_discrete_state(self._held_index).value()
        if message.utime != last_utime and (message.num_joint_velocity or message.control_mode_expected):
            check_control_mode(message)
            check_joint_velocities(message)
            last_utime, last_arrival = float(message.utime), now
            discrete_state.set_value(self._held_index, [last_utime, last_arrival])
        if now - last_arrival > self._expire_sec:
            discrete_state.set_value(self._v_index, np.zeros(NUM_JOINTS))
        else:
            discrete_state.set_value(self._v_index, np.asarray(message.joint_velocity, dtype=float))
        return EventStatus.Succeeded()


def build_panda_sim_driver(scenario, lcm, *, command_channel: str = "PANDA_COMMAND",
                           status_channel: str = "PANDA_STATUS", expire_sec: float = 0.1):
    """The in-process stand-in driver's Diagram: the simulated station, commanded over LCM,
    reporting status over LCM at 1 kHz. Returns (diagram, station)."""
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    station = make_station(arm_scenario(scenario), hardware=False)
    builder.AddSystem(station.diagram)
    subscriber = builder.AddNamedSystem("panda.command_subscriber", LcmSubscriberSystem.Make(
        channel=command_channel, lcm_type=lcmt_panda_command, lcm=lcm))
    emulator = builder.AddNamedSystem("panda.driver", FrankaDriverEmulator(
        expire_sec=expire_sec, period=scenario.robot.control_period))
    builder.Connect(subscriber.get_output_port(), emulator.get_input_port())
    builder.Connect(emulator.get_output_port(), station.diagram.GetInputPort("panda.velocity_commanded"))
    jaw_hold = builder.AddNamedSystem("gripper.hold", ConstantVectorSource(np.zeros(1)))
    builder.Connect(jaw_hold.get_output_port(), station.diagram.GetInputPort("gripper.position_commanded"))

    encoder = builder.AddNamedSystem("panda.status_encoder", PandaStatusEncoder())
    builder.Connect(station.diagram.GetOutputPort("panda.position_measured"), encoder.GetInputPort("q"))
    builder.Connect(station.diagram.GetOutputPort("panda.velocity_estimated"), encoder.GetInputPort("v"))
    builder.Connect(emulator.get_output_port(), encoder.GetInputPort("v_commanded"))
    status_publisher = builder.AddNamedSystem("panda.status_publisher", StatusPublisher(
        lcm, status_channel, period=scenario.robot.control_period))
    builder.Connect(encoder.get_output_port(), status_publisher.get_input_port())
    builder.ExportOutput(station.diagram.GetOutputPort("panda.position_measured"), "panda.position_measured")
    return builder.Build(), station


class StatusPublisher(LeafSystem):
    """Publishes the status message every ``period`` s; ``silence(t0, t1)`` keeps it quiet
    between simulation times t0 and t1 (fault injection: the driver or its network goes
    quiet, then comes back). The window is a fault schedule set before the simulation starts
    (like a scripted source's table); the system has no state."""

    def __init__(self, lcm, channel: str, *, period: float):
        super().__init__()
        self._lcm = lcm
        self._channel = channel
        self._silent = (np.inf, np.inf)
        self._in = self.DeclareAbstractInputPort("lcmt_panda_status", AbstractValue.Make(lcmt_panda_status()))
        self.DeclarePeriodicPublishEvent(period_sec=period, offset_sec=0.0, publish=self._publish)

    def silence(self, t0: float, t1: float = np.inf) -> None:
        self._silent = (t0, t1)

    def _publish(self, context):
        if not self._silent[0] <= context.get_time() < self._silent[1]:
            self._lcm.Publish(self._channel, self._in.Eval(context).encode())
        return EventStatus.Succeeded()


class PandaStatusEncoder(LeafSystem):
    """Encodes the simulated arm's state as drake-franka-driver's lcmt_panda_status, for the
    in-process fault rigs.

    .. pydrake_system::

        name: PandaStatusEncoder
        input_ports:
        - q
        - v
        - v_commanded
        output_ports:
        - lcmt_panda_status

    As the driver fills it (franka_driver.cc 690-739): ``robot_mode`` kMove, ``control_mode``
    never filled (0), a full command success rate; ``utime`` is the simulation's time here (the
    rig's clock). ``override(t0, t1, robot_mode=..., success_rate=...)`` reports something else
    between simulation times t0 and t1 (fault injection: a reflex, lost packets), a fault
    schedule set before the simulation starts; the system has no state.
    """

    def __init__(self):
        super().__init__()
        self._q = self.DeclareVectorInputPort("q", NUM_JOINTS)
        self._v = self.DeclareVectorInputPort("v", NUM_JOINTS)
        self._v_commanded = self.DeclareVectorInputPort("v_commanded", NUM_JOINTS)
        self._overrides = []
        self.DeclareAbstractOutputPort(
            "lcmt_panda_status", lambda: AbstractValue.Make(lcmt_panda_status()), self._calc)

    def override(self, t0: float, t1: float, **fields) -> None:
        self._overrides.append((t0, t1, fields))

    def _calc(self, context, value):
        utime = int(round(context.get_time() * 1e6))
        q = self._q.Eval(context)
        message = status_message(utime, q, q, self._v.Eval(context), self._v_commanded.Eval(context),
                                 np.zeros(NUM_JOINTS), success_rate=1.0, robot_mode=lcmt_panda_status.kMove,
                                 robot_utime=utime)
        for t0, t1, fields in self._overrides:
            if t0 <= context.get_time() < t1:
                for name, field_value in fields.items():
                    setattr(message, name, field_value)
        value.set_value(message)
