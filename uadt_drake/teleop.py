"""One builder for the whole teleoperation Diagram (the paper's Fig. 2).

    haptic_source ──V_in──▶ pedal_gate ──▶ rcm_mapper ──V_WC_C──▶ lumen_fixture ──▶ ee_twist_transform
    pedal_source ──pedal──▶  (enabled)▲ X_WF            X_WC ──▶        │ V_WE_E
                       tool_kinematics ◀── q ──┐                        ▼
                                               └── cartesian_velocity_controller
    haptic_source ──gripper_opening──▶ gripper_controller        │ v_commanded
                                               ▼                 ▼
                                      station (simulated or real Panda, jaw drive)

Reading ``build_teleop_diagram`` top to bottom tells the whole program.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Role, Sphere
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from pydrake.systems.lcm import ApplyLcmBusConfig, LcmBuses

from uadt_drake import registry
from uadt_drake.drivers.panda_lcm import RobotStatus, status_event, status_not_ready
from uadt_drake.config import Scenario
from uadt_drake.drivers.lcm_haptic import LinkStatus, link_event
from uadt_drake.station import (EE_FRAME, EXOSCOPE_VIEW, PANDA_CARTESIAN_SPEED_LIMITS, TIP_FRAME, Station,
                                camera_poses, entrance_pose, lumen_radius, make_controller_plant, make_station,
                                panda_limits)
from uadt_drake.systems.haptic_feedback import HapticFeedback
from uadt_drake.console.channel import ConsoleChannel
from uadt_drake.systems.cartesian_velocity_controller import CartesianVelocityController
from uadt_drake.systems.ee_twist_transform import EeTwistTransform
from uadt_drake.systems.gripper_controller import GripperController
from uadt_drake.systems.lumen_fixture import LumenFixture
from uadt_drake.systems.motion_caps import add_cap_approach
from uadt_drake.console.console_display import FRAME_PERIOD, ConsoleDisplay, ConsoleRcmDistance
from uadt_drake.systems.pedal_gate import ROBOT_STALE, PedalGate
from uadt_drake.systems.rcm_mapper import R_C_in_from, RcmMapper
from uadt_drake.systems.safety_events import SafetyEventLog
from uadt_drake.systems.tool_kinematics import ToolKinematics

# What the session log records, port by port (log name -> system name, port name).
LOGGED_PORTS = {
    "q": ("station", "panda.position_measured"),
    "v": ("station", "panda.velocity_estimated"),
    "V_in": ("haptic_source", "V_in"),
    "gripper_opening": ("haptic_source", "gripper_opening"),
    "pedal": ("pedal_source", "pedal"),
    "V_EE_cmd": ("cartesian_velocity_controller", "V_WE_E_used"),   # what the IK solved for
    "v_cmd": ("cartesian_velocity_controller", "v_commanded"),
    "diff_ik_status": ("cartesian_velocity_controller", "diff_ik_status"),
    "gripper_cmd": ("gripper_controller", "jaw_position_desired"),
    "jaw": ("station", "gripper.position_measured"),
    "jaw_torque": ("station", "gripper.net_actuation"),
    "rcm_error": ("rcm_mapper", "rcm_error"),
    "gate_state": ("pedal_gate", "safety_state"),
    "rcm_latched": ("rcm_mapper", "rcm_latched"),
}


@dataclasses.dataclass
class TeleopController:
    """The controller systems, added to a builder; ``q`` is where measured joints go in."""
    haptic_source: object
    pedal_source: object
    pedal_gate: PedalGate
    tool_kinematics: ToolKinematics
    rcm_mapper: RcmMapper
    ee_twist_transform: EeTwistTransform
    cartesian_velocity_controller: CartesianVelocityController
    gripper_controller: GripperController
    R_W_in: np.ndarray
    lumen_fixture: object = None


@dataclasses.dataclass
class TeleopDiagram:
    diagram: Diagram
    scenario: Scenario
    controller: TeleopController
    station: Station
    plant: MultibodyPlant | None
    controller_plant: MultibodyPlant
    q0: np.ndarray | None
    p_W_rcm: np.ndarray | None
    loggers: dict
    meshcat: Meshcat | None
    safety_events: SafetyEventLog | None = None


def view_rotation(scenario: Scenario, X_WL: RigidTransform | None = None) -> RotationMatrix:
    """R_WC: the view frame {C} in W (the laryngoscope frame ``X_WL``, default
    ``entrance_pose(scenario)``, unless the scenario says)."""
    if scenario.mapping.view_rpy_deg is None:
        return (entrance_pose(scenario) if X_WL is None else X_WL).rotation()
    return RotationMatrix(RollPitchYaw(np.deg2rad(scenario.mapping.view_rpy_deg)))


def add_haptic_source(builder: DiagramBuilder, scenario: Scenario, lcm_buses=None,
                      console: ConsoleChannel | None = None):
    """Adds the scenario's haptic device (its registry entry's ``add``), named
    ``haptic_source`` (ports V_in, gripper_opening [, haptic_status])."""
    return registry.add_source(builder, "haptic", registry.Devices(scenario, lcm_buses=lcm_buses, console=console))


def add_pedal_source(builder: DiagramBuilder, scenario: Scenario, lcm_buses=None,
                     console: ConsoleChannel | None = None):
    """Adds the scenario's pedal device (its registry entry's ``add``), named ``pedal_source``
    (port pedal [, pedal_status])."""
    return registry.add_source(builder, "pedals", registry.Devices(scenario, lcm_buses=lcm_buses, console=console))


def add_teleop_controller(builder: DiagramBuilder, scenario: Scenario,
                          controller_plant: MultibodyPlant, lcm_buses=None,
                          console: ConsoleChannel | None = None,
                          X_WL: RigidTransform | None = None) -> TeleopController:
    """Adds and wires the controller chain: haptic and pedal sources, gate, RCM mapper, EE
    twist transform, differential IK and gripper controller. Its open inputs are
    ``tool_kinematics.q`` and ``cartesian_velocity_controller.q`` (measured joints).
    ``X_WL``: the laryngoscope entrance (the station's; default ``entrance_pose(scenario)``)."""
    m, r = scenario.mapping, scenario.robot
    X_WL = entrance_pose(scenario) if X_WL is None else X_WL
    R_WC = view_rotation(scenario, X_WL)
    R_C_in = R_C_in_from(m)

    haptic = add_haptic_source(builder, scenario, lcm_buses, console)
    pedals = add_pedal_source(builder, scenario, lcm_buses, console)
    sf = scenario.safety
    gate = builder.AddNamedSystem("pedal_gate", PedalGate(sf, period=r.control_period))
    kinematics = builder.AddNamedSystem("tool_kinematics", ToolKinematics(
        controller_plant, controller_plant.GetFrameByName(TIP_FRAME), controller_plant.GetFrameByName(EE_FRAME)))
    mapper = builder.AddNamedSystem("rcm_mapper", RcmMapper(m, R_WC=R_WC, period=r.control_period))
    fixture = builder.AddNamedSystem("lumen_fixture", LumenFixture(
        sf, X_WL=X_WL, lumen_radius=lumen_radius(scenario), period=r.control_period))
    transform = builder.AddNamedSystem("ee_twist_transform", EeTwistTransform())
    diff_ik = builder.AddNamedSystem("cartesian_velocity_controller",
                                     make_cartesian_velocity_controller(scenario, controller_plant))
    gripper = builder.AddNamedSystem("gripper_controller", GripperController(scenario.gripper))

    builder.Connect(haptic.GetOutputPort("V_in"), gate.GetInputPort("V_in"))
    builder.Connect(pedals.GetOutputPort("pedal"), gate.GetInputPort("pedal"))
    for source, status in ((haptic, "haptic_status"), (pedals, "pedal_status")):
        if source.HasOutputPort(status):
            builder.Connect(source.GetOutputPort(status), gate.GetInputPort(status))
    builder.Connect(gate.GetOutputPort("V_in_gated"), mapper.GetInputPort("V_in"))
    builder.Connect(gate.GetOutputPort("enabled"), mapper.GetInputPort("enabled"))
    builder.Connect(kinematics.GetOutputPort("X_WF"), mapper.GetInputPort("X_WF"))
    builder.Connect(mapper.GetOutputPort("V_WC_C"), fixture.GetInputPort("V_WC_C"))
    builder.Connect(mapper.GetOutputPort("X_WC"), fixture.GetInputPort("X_WC"))
    builder.Connect(kinematics.GetOutputPort("X_WF"), fixture.GetInputPort("X_WF"))
    builder.Connect(fixture.GetOutputPort("V_WC_C_admissible"), transform.GetInputPort("V_WC_C"))
    builder.Connect(mapper.GetOutputPort("X_WC"), transform.GetInputPort("X_WC"))
    builder.Connect(kinematics.GetOutputPort("X_WE"), transform.GetInputPort("X_WE"))
    builder.Connect(transform.GetOutputPort("V_WE_E"), diff_ik.GetInputPort("V_WE_E"))
    builder.Connect(kinematics.GetOutputPort("J_WE_E"), diff_ik.GetInputPort("J_WE_E"))
    builder.Connect(haptic.GetOutputPort("gripper_opening"), gripper.GetInputPort("gripper_opening"))
    return TeleopController(haptic, pedals, gate, kinematics, mapper, transform, diff_ik, gripper,
                            R_W_in=(R_WC @ R_C_in).matrix(), lumen_fixture=fixture)


def make_cartesian_velocity_controller(scenario: Scenario, controller_plant: MultibodyPlant, *,
                                       jacobian_input: bool = True, tip_stop: bool = True
                                       ) -> CartesianVelocityController:
    """Differential IK within the scenario's fractions of the Panda's limits.

    ``jacobian_input``: E's Jacobian comes in on ``J_WE_E`` (ToolKinematics computes it);
    False: the controller computes it from ``q``. ``tip_stop``: the tool tip's stopping
    distance (``Safety.max_tip_stop_distance``) bounds the command and a release brakes at
    the Panda's full deceleration; False: the joint, Cartesian and singularity limits alone
    (the singularity fault rig, uadt_drake/validation/faults.py, measures those)."""
    r, sf = scenario.robot, scenario.safety
    limits = panda_limits(controller_plant)
    frame_E = controller_plant.GetFrameByName(EE_FRAME)
    tip = {}
    if tip_stop:
        p_EP_E = controller_plant.GetFrameByName(TIP_FRAME).CalcPose(
            controller_plant.CreateDefaultContext(), frame_E).translation()
        tip = dict(stop_distance=(p_EP_E, sf.max_tip_stop_distance), brake_a_max=limits.a_max)
    return CartesianVelocityController(
        controller_plant, frame_E, period=r.control_period,
        q_lower=limits.q_lower + r.position_limit_margin, q_upper=limits.q_upper - r.position_limit_margin,
        v_max=r.velocity_limit_fraction * limits.v_max, a_max=r.acceleration_limit_fraction * limits.a_max,
        j_max=sf.jerk_limit_fraction * limits.j_max,
        cartesian_speed_limits=tuple(sf.cartesian_limit_fraction * x for x in PANDA_CARTESIAN_SPEED_LIMITS),
        singularity_thresholds=(sf.singularity_slowdown, sf.singularity_stop),
        jacobian_input=jacobian_input, **tip)


def one_lcm_buses(scenario: Scenario, lcm) -> LcmBuses:
    """Drake's LcmBuses with one DrakeLcm ``lcm`` under every bus name the scenario uses
    (its ``lcm_buses``, each LCM device's ``lcm_bus``, and "default")."""
    names = {"default", *scenario.lcm_bus_params()}
    names |= {device.lcm_bus for device in (scenario.haptic, scenario.pedals, scenario.panda)
              if hasattr(device, "lcm_bus")}
    buses = LcmBuses()
    for name in sorted(names):
        buses.Add(name, lcm)
    return buses


def build_teleop_diagram(scenario: Scenario, *, meshcat: Meshcat | None = None,
                         log: bool = True, add_extras=None, lcm=None,
                         console: ConsoleChannel | None = None) -> TeleopDiagram:
    """The whole teleoperation system on the scenario's station, in one Diagram.

    ``add_extras(builder, lcm_buses)``, if given, adds more systems before the Diagram is
    built (the fault-injection rigs add device stand-ins there). ``lcm``, if given, is one
    DrakeLcm that serves every bus of the scenario (instead of its ``lcm_buses``).
    ``console`` plays the ``!BrowserHaptic`` / ``!BrowserPedals`` devices; with ``meshcat``
    too, the browser console's RCM control, drawings and read-outs are added (see
    ``uadt_drake.apps.interactive``)."""
    builder = DiagramBuilder()
    controller_plant = make_controller_plant()
    if lcm is not None:
        from pydrake.systems.lcm import LcmInterfaceSystem

        builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
        lcm_buses = one_lcm_buses(scenario, lcm)
    else:
        lcm_buses = ApplyLcmBusConfig(scenario.lcm_bus_params(), builder) if scenario.uses_lcm() else None
    if add_extras is not None:
        add_extras(builder, lcm_buses)
    # The real robot is where it is (q0 None): the mapper latches the RCM from its pose.
    station = make_station(scenario, lcm_buses=lcm_buses, controller_plant=controller_plant)
    q0 = station.q0
    builder.AddSystem(station.diagram)
    controller = add_teleop_controller(builder, scenario, controller_plant, lcm_buses, console, X_WL=station.X_WL)

    q_measured = station.diagram.GetOutputPort("panda.position_measured")
    builder.Connect(q_measured, controller.tool_kinematics.GetInputPort("q"))
    builder.Connect(q_measured, controller.cartesian_velocity_controller.GetInputPort("q"))
    builder.Connect(controller.cartesian_velocity_controller.GetOutputPort("v_commanded"),
                    station.diagram.GetInputPort("panda.velocity_commanded"))
    builder.Connect(controller.gripper_controller.GetOutputPort("jaw_position_desired"),
                    station.diagram.GetInputPort("gripper.position_commanded"))
    for station_port, gate_port in (("panda.status_age", "robot_status"), ("gripper.status", "gripper_status")):
        if station.diagram.HasOutputPort(station_port):
            builder.Connect(station.diagram.GetOutputPort(station_port),
                            controller.pedal_gate.GetInputPort(gate_port))
    for source_port, station_port in (("pedal", "gripper.pedal"), ("pedal_status", "gripper.pedal_status")):
        if station.diagram.HasInputPort(station_port) and controller.pedal_source.HasOutputPort(source_port):
            # The jaw drive's fault reset on a fresh press (uadt_drake/drivers/epos4.py).
            builder.Connect(controller.pedal_source.GetOutputPort(source_port), station.diagram.GetInputPort(station_port))
    corridor = None
    if scenario.view_corridor is not None:
        from uadt_drake.systems.view_corridor import add_view_corridor
        corridor = add_view_corridor(builder, scenario, controller, meshcat, X_WL=station.X_WL_scene,
                                     exoscope=camera_poses(scenario, station.X_WL_scene)[EXOSCOPE_VIEW])
    if scenario.feedback is not None:
        add_haptic_feedback(builder, scenario, controller, station, lcm_buses,
                            admissible_port=corridor.GetOutputPort("V_WC_C_admissible") if corridor else None,
                            meshcat=meshcat, console=console)
    add_cap_approach(builder, scenario, controller)   # the caps held on the measured motion
    safety_events = add_safety_event_log(builder, scenario, controller, station)
    if corridor is not None:
        builder.Connect(corridor.GetOutputPort("corridor_status"), safety_events.GetInputPort("corridor_status"))

    loggers = {}
    if log:
        for name, (system_name, port_name) in LOGGED_PORTS.items():
            system = builder.GetSubsystemByName(system_name)
            if not system.HasOutputPort(port_name):
                continue  # e.g. the jaw torque, which only a simulated drive reports
            port = system.GetOutputPort(port_name)
            loggers[name] = LogVectorOutput(port, builder, scenario.log_period)
            loggers[name].set_name(f"log.{name}")

    p_W_rcm = None if q0 is None else controller.rcm_mapper.nominal_rcm_from_tip(
        controller_plant.GetFrameByName(TIP_FRAME).CalcPoseInWorld(_context_at(controller_plant, q0)))
    if meshcat is not None and station.plant is not None:
        params = MeshcatVisualizerParams(role=Role.kIllustration)
        if console is not None:
            params.publish_period = FRAME_PERIOD   # what the console's page draws; more is not seen
        MeshcatVisualizer.AddToBuilder(builder, station.diagram.GetOutputPort("query_object"), meshcat, params)
        if console is None:
            meshcat.SetObject("rcm/nominal_point", Sphere(0.003), Rgba(1.0, 0.1, 0.1, 1.0))
            meshcat.SetTransform("rcm/nominal_point", RigidTransform(p_W_rcm))
    if meshcat is not None and console is not None:
        add_console_display(builder, scenario, controller, station, meshcat, console)

    diagram = builder.Build()
    diagram.set_name("uadt_teleop")
    return TeleopDiagram(diagram, scenario, controller, station, station.plant, controller_plant,
                         q0, p_W_rcm, loggers, meshcat, safety_events)


def add_console_display(builder: DiagramBuilder, scenario: Scenario, controller: TeleopController, station,
                        meshcat: Meshcat, console: ConsoleChannel) -> ConsoleDisplay:
    """Adds the browser console's RCM control (the page's, feeding the mapper's ``rcm_distance``)
    and its drawings and read-outs."""
    mapper = controller.rcm_mapper
    slider = builder.AddNamedSystem("rcm_control", ConsoleRcmDistance(
        console, value=scenario.mapping.rcm_distance, lower=max(0.05, scenario.mapping.min_lever), upper=0.2))
    builder.Connect(controller.pedal_gate.GetOutputPort("enabled"), slider.GetInputPort("enabled"))
    display = builder.AddNamedSystem("console_display", ConsoleDisplay(
        meshcat, console, scenario.mapping, scenario.gripper))
    builder.Connect(slider.GetOutputPort("rcm_distance"), mapper.GetInputPort("rcm_distance"))
    builder.Connect(slider.GetOutputPort("rcm_distance"), display.GetInputPort("rcm_distance"))
    builder.Connect(controller.tool_kinematics.GetOutputPort("X_WF"), display.GetInputPort("X_WF"))
    for port in ("p_W_rcm", "X_WC", "rcm_latched", "rcm_error"):
        builder.Connect(mapper.GetOutputPort(port), display.GetInputPort(port))
    builder.Connect(controller.pedal_gate.GetOutputPort("safety_state"), display.GetInputPort("safety_state"))
    builder.Connect(controller.pedal_source.GetOutputPort("pedal"), display.GetInputPort("pedal"))
    builder.Connect(controller.haptic_source.GetOutputPort("gripper_opening"), display.GetInputPort("gripper_opening"))
    builder.Connect(station.diagram.GetOutputPort("gripper.position_measured"), display.GetInputPort("jaw"))
    return display


def add_safety_event_log(builder: DiagramBuilder, scenario: Scenario, controller: TeleopController,
                         station) -> SafetyEventLog:
    """Adds the event log, watching the gate, differential IK, fixture, sources and jaw drive."""
    has_robot_status = station.diagram.HasOutputPort("panda.robot_status")   # the LCM Panda's monitor
    watch = ({"robot_status": (len(RobotStatus._fields), status_event, (ROBOT_STALE, status_not_ready))}
             if has_robot_status else {})
    links = [(source, f"{port}_link", channel) for source, port, channel in (
        (controller.haptic_source, "haptic", getattr(scenario.haptic, "channel", "")),
        (controller.pedal_source, "pedal", getattr(scenario.pedals, "channel", ""))) if source.HasOutputPort("link_status")]
    for _, name, channel in links:   # the LCM receivers' second voices (uadt_drake/drivers/lcm_haptic.py)
        watch[name] = (len(LinkStatus._fields), link_event(channel))
    if station.diagram.HasOutputPort("gripper.resets"):   # the jaw drive's fault resets (drivers/epos4.py)
        drive = station.diagram.GetSubsystemByName("gripper.epos4")
        watch["gripper_resets"] = (station.diagram.GetOutputPort("gripper.resets").size(), drive.reset_events)
    log = builder.AddNamedSystem("safety_events", SafetyEventLog(period=scenario.robot.control_period, watch=watch))
    builder.Connect(controller.pedal_gate.GetOutputPort("safety_state"), log.GetInputPort("safety_state"))
    builder.Connect(controller.cartesian_velocity_controller.GetOutputPort("limit"), log.GetInputPort("ik_limit"))
    for source, port in ((controller.haptic_source, "haptic_status"), (controller.pedal_source, "pedal_status")):
        if source.HasOutputPort(port):
            builder.Connect(source.GetOutputPort(port), log.GetInputPort(port))
    if station.diagram.HasOutputPort("gripper.status"):
        builder.Connect(station.diagram.GetOutputPort("gripper.status"), log.GetInputPort("gripper_status"))
    if has_robot_status:
        builder.Connect(station.diagram.GetOutputPort("panda.robot_status"), log.GetInputPort("robot_status"))
    for source, name, _ in links:
        builder.Connect(source.GetOutputPort("link_status"), log.GetInputPort(name))
    if station.diagram.HasOutputPort("gripper.homing"):
        builder.Connect(station.diagram.GetOutputPort("gripper.homing"), log.GetInputPort("gripper_homing"))
    if "gripper_resets" in watch:
        builder.Connect(station.diagram.GetOutputPort("gripper.resets"), log.GetInputPort("gripper_resets"))
    builder.Connect(controller.lumen_fixture.GetOutputPort("fixture_status"), log.GetInputPort("fixture_status"))
    return log


def add_haptic_feedback(builder, scenario, controller, station, lcm_buses=None, admissible_port=None,
                        robot_limits: bool = True, meshcat=None, console=None):
    """Adds HapticFeedback (named ``haptic_feedback``) fed by the controller chain, and what
    takes the force back to the haptic device (its entry's ``add_feedback``: the LCM
    publisher of ``!LcmHaptic``). ``admissible_port``: the output carrying
    the twist that goes on to the robot (the fixture's, or the view corridor's);
    ``robot_limits`` False leaves differential IK's scaling out (a robot stand-in without it);
    with ``meshcat`` and the browser ``console``, the feedback is drawn and shown there
    (uadt_drake/console/feedback_display.py)."""
    config = scenario.feedback
    m = scenario.mapping
    feedback = builder.AddNamedSystem("haptic_feedback", HapticFeedback(
        config, m, period=scenario.robot.control_period))
    gate, mapper = controller.pedal_gate, controller.rcm_mapper
    builder.Connect(gate.GetOutputPort("V_in_gated"), feedback.GetInputPort("V_in"))
    builder.Connect(gate.GetOutputPort("enabled"), feedback.GetInputPort("enabled"))
    builder.Connect(mapper.GetOutputPort("V_WC_C"), feedback.GetInputPort("V_WC_C"))
    # The command goes on to the robot through the feedback's hold (see HapticFeedback).
    admissible = admissible_port or controller.lumen_fixture.GetOutputPort("V_WC_C_admissible")
    onward = controller.ee_twist_transform.GetInputPort("V_WC_C")
    builder.Disconnect(admissible, onward)
    builder.Connect(feedback.GetOutputPort("V_WC_C_held"), onward)
    builder.Connect(admissible, feedback.GetInputPort("V_WC_C_admissible"))
    builder.Connect(mapper.GetOutputPort("X_WC"), feedback.GetInputPort("X_WC"))
    builder.Connect(controller.tool_kinematics.GetOutputPort("X_WF"), feedback.GetInputPort("X_WF"))
    if robot_limits:
        ik = controller.cartesian_velocity_controller
        builder.Connect(ik.GetOutputPort("twist_scaling"), feedback.GetInputPort("twist_scaling"))
        builder.Connect(ik.GetOutputPort("limit"), feedback.GetInputPort("ik_limit"))
    if station is not None and station.diagram.HasOutputPort("gripper.net_actuation"):
        builder.Connect(station.diagram.GetOutputPort("gripper.net_actuation"), feedback.GetInputPort("jaw_torque"))
    if controller.haptic_source.HasInputPort("f_in"):       # a simulated hand feels the force
        builder.Connect(feedback.GetOutputPort("f_in"), controller.haptic_source.GetInputPort("f_in"))
    if meshcat is not None and console is not None:
        from uadt_drake.console.feedback_display import FeedbackDisplay
        display = builder.AddNamedSystem("feedback_display", FeedbackDisplay(
            meshcat, console, config, R_W_in=controller.R_W_in))
        builder.Connect(feedback.GetOutputPort("f_in"), display.GetInputPort("f_in"))
        builder.Connect(feedback.GetOutputPort("gripper_force"), display.GetInputPort("gripper_force"))
        builder.Connect(controller.tool_kinematics.GetOutputPort("X_WF"), display.GetInputPort("X_WF"))
    haptic = registry.role_entry(scenario, "haptic")
    if haptic.add_feedback is not None and lcm_buses is not None:   # the force goes back to the device
        haptic.add_feedback(builder, feedback, gate, scenario.haptic, registry.Devices(scenario, lcm_buses=lcm_buses))
    return feedback


def _context_at(plant: MultibodyPlant, q: np.ndarray):
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    return context
