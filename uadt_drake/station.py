"""The patient side: robot, forceps, laryngoscope and phantom, simulated behind device ports.

The simulated station exports the same port names a hardware station does, so the
teleoperation controller never knows which one it drives:

- ``panda.velocity_commanded`` (in, 7): joint velocity command (rad/s).
- ``panda.position_measured`` (out, 7), ``panda.velocity_estimated`` (out, 7).
- ``gripper.position_commanded`` (in, 1): jaw angle set-point (rad).
- ``gripper.position_measured`` (out, 1): jaw angle (rad).
- hardware only: ``panda.status_age`` (out, 1: age of the arm's last status, s);
  with an EPOS4 (either station): ``gripper.status`` (out, 3: [enabled, fault, heartbeat_ok]),
  ``gripper.homing`` (out, 2: [homed, homing runs completed]) and ``gripper.net_actuation`` (out, 1: the torque at the forceps, N·m, from the drive's
  current x torque constant x gear).
- simulation only: ``query_object``, ``body_poses``, ``plant.state``,
  ``panda.net_actuation``, ``gripper.net_actuation`` (the simulated jaw's actuator).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import LoadModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import PdControllerGains, RevoluteJoint
from pydrake.solvers import Solve
from pydrake.systems.controllers import InverseDynamics, InverseDynamicsController
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (Adder, ConstantVectorSource, Demultiplexer,
                                       DiscreteTimeIntegrator, MatrixGain, Multiplexer, PassThrough)

from uadt_drake.config import MODELS_DIR, Scenario, ScenarioError, SimGripper

CONTROLLER_DIRECTIVES = "package://uadt_drake_models/controller.dmd.yaml"
JAW_MODEL = MODELS_DIR / "forceps" / "forceps_jaw.sdf"
TIP_FRAME = "forceps_tip"
EE_FRAME = "panda_link8"

# Franka Emika Panda joint acceleration limits (rad/s²), from Franka's control parameters.
PANDA_ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
# ... their jerk limits (rad/s³), and the Cartesian velocity limits of the flange (m/s, rad/s).
PANDA_JERK_LIMITS = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
PANDA_CARTESIAN_SPEED_LIMITS = (1.7, 2.5)


def configure_parser(parser: Parser) -> Parser:
    """Registers the project's models so ``package://uadt_drake_models/...`` resolves."""
    parser.package_map().AddPackageXml(str(MODELS_DIR / "package.xml"))
    return parser


def _load_directives(plant: MultibodyPlant, url: str) -> None:
    parser = configure_parser(Parser(plant))
    filename = parser.package_map().ResolveUrl(url) if url.startswith("package://") else url
    if not Path(filename).is_file():
        raise ScenarioError(f"field 'directives': {url} does not resolve to a file")
    ProcessModelDirectives(LoadModelDirectives(filename), plant, parser)


def make_controller_plant() -> MultibodyPlant:
    """The controller's model: the Panda and its end-effector, no scene (finalized).

    The jaw is welded shut here: its few grams still count in the gravity compensation
    (left out, they sag the simulated arm by tens of µm), its motion does not."""
    plant = MultibodyPlant(0.0)
    _load_directives(plant, CONTROLLER_DIRECTIVES)
    jaw = configure_parser(Parser(plant)).AddModels(str(JAW_MODEL))[0]
    plant.WeldFrames(plant.GetFrameByName("jaw_hinge"), plant.GetBodyByName("jaw", jaw).body_frame())
    plant.Finalize()
    return plant


@dataclasses.dataclass
class JointLimits:
    q_lower: np.ndarray
    q_upper: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray


def panda_limits(plant: MultibodyPlant) -> JointLimits:
    """The Panda's joint limits, as parsed from its model (position, velocity) and Franka's
    published acceleration limits."""
    return JointLimits(plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits(),
                       plant.GetVelocityUpperLimits(), PANDA_ACCELERATION_LIMITS.copy(),
                       PANDA_JERK_LIMITS.copy())


def scene_pose(directives: str, frame_name: str) -> RigidTransform:
    """Pose in W of a frame of the scene (e.g. ``entrance``), from the directives alone."""
    plant = MultibodyPlant(0.0)
    _load_directives(plant, directives)
    plant.Finalize()
    return plant.GetFrameByName(frame_name).CalcPoseInWorld(plant.CreateDefaultContext())


def solve_initial_posture(controller_plant: MultibodyPlant, X_W_entrance: RigidTransform,
                          scenario: Scenario) -> np.ndarray:
    """Joint angles with the shaft along the laryngoscope axis, the point ``rcm_distance``
    behind the tip at the entrance, the tip inside; closest to the scenario's seed posture
    and ``joint_margin`` inside the joint limits."""
    rcm_distance = scenario.mapping.rcm_distance
    axis_W = X_W_entrance.rotation().matrix()[:, 0].copy()
    p_W_tip = X_W_entrance.translation() + rcm_distance * axis_W
    frame_F = controller_plant.GetFrameByName(TIP_FRAME)
    world = controller_plant.world_frame()
    ik = InverseKinematics(controller_plant, with_joint_limits=False)
    q = ik.q()
    margin = scenario.initial_posture.joint_margin
    lower = controller_plant.GetPositionLowerLimits() + margin
    upper = controller_plant.GetPositionUpperLimits() - margin
    ik.prog().AddBoundingBoxConstraint(lower, upper, q)
    ik.AddPositionConstraint(frame_F, np.zeros(3), world, p_W_tip - 1e-6, p_W_tip + 1e-6)
    p_W_entrance = X_W_entrance.translation()
    ik.AddPositionConstraint(frame_F, [-rcm_distance, 0.0, 0.0], world, p_W_entrance - 1e-6, p_W_entrance + 1e-6)
    seed = np.clip(np.asarray(scenario.initial_posture.q_seed, float), lower, upper)
    ik.prog().AddQuadraticErrorCost(np.eye(7), seed, q)
    ik.prog().SetInitialGuess(q, seed)
    result = Solve(ik.prog())
    if not result.is_success():
        raise ScenarioError(
            "initial_posture: no joint posture puts the shaft through the laryngoscope entrance "
            f"with the RCM {rcm_distance} m behind the tip ({result.get_solution_result()}); "
            "change 'initial_posture.q_seed' or 'mapping.rcm_distance'")
    return result.GetSolution(q)


@dataclasses.dataclass
class SimulatedStation:
    diagram: object
    plant: MultibodyPlant
    scene_graph: object
    panda: object
    jaw_joint: RevoluteJoint


def make_simulated_station(scenario: Scenario, q0: np.ndarray,
                           controller_plant: MultibodyPlant) -> SimulatedStation:
    """Builds the simulated patient side as one Diagram named ``station``."""
    builder = DiagramBuilder()
    config = MultibodyPlantConfig(time_step=scenario.panda.time_step,
                                  discrete_contact_approximation="sap")
    plant, scene_graph = AddMultibodyPlant(config, builder)
    _load_directives(plant, scenario.directives)
    panda = plant.GetModelInstanceByName("panda")
    ee = plant.GetModelInstanceByName("forceps_ee")
    jaw_instance = configure_parser(Parser(plant)).AddModels(str(JAW_MODEL))[0]
    jaw_joint = plant.AddJoint(RevoluteJoint(
        "jaw", plant.GetFrameByName("jaw_hinge", ee), plant.GetBodyByName("jaw", jaw_instance).body_frame(),
        [0.0, 0.0, 1.0], pos_lower_limit=scenario.gripper.jaw_closed,
        pos_upper_limit=scenario.gripper.jaw_open, damping=1e-4))
    jaw_motor = plant.AddJointActuator("jaw_motor", jaw_joint, effort_limit=scenario.gripper.max_motor_torque)
    # The simulated jaw's PD servo (with a real EPOS4 it shows where the drive says the jaw is).
    jaw_gains = scenario.gripper_drive if hasattr(scenario.gripper_drive, "kp") else SimGripper()
    jaw_motor.set_controller_gains(PdControllerGains(p=jaw_gains.kp, d=jaw_gains.kd))
    plant.Finalize()
    plant.SetDefaultPositions(panda, q0)

    n = plant.num_positions(panda)
    # Joint-velocity mode, as the robot runs it: q_ref = q0 + sum(v_commanded * period),
    # tracked by the joint controller. (Drake primitives: nothing of it runs in Python.)
    velocity_input = builder.AddNamedSystem("panda.velocity_commanded", PassThrough(n))
    integrator = builder.AddNamedSystem(
        "panda.velocity_integrator", DiscreteTimeIntegrator(n, scenario.robot.control_period))
    q0_source = builder.AddNamedSystem("panda.q0", ConstantVectorSource(q0))
    q_reference = builder.AddNamedSystem("panda.q_reference", Adder(2, n))
    x_desired = builder.AddNamedSystem("panda.x_desired", Multiplexer([n, n]))
    builder.Connect(velocity_input.get_output_port(), integrator.get_input_port())
    builder.Connect(integrator.get_output_port(), q_reference.get_input_port(0))
    builder.Connect(q0_source.get_output_port(), q_reference.get_input_port(1))
    builder.Connect(q_reference.get_output_port(), x_desired.get_input_port(0))
    builder.Connect(velocity_input.get_output_port(), x_desired.get_input_port(1))
    add_joint_controller(builder, scenario, controller_plant, plant.get_state_output_port(panda),
                         x_desired.get_output_port(), plant.get_actuation_input_port(panda))
    zero_jaw_ff = builder.AddNamedSystem("gripper.zero_feedforward", ConstantVectorSource(np.zeros(1)))
    builder.Connect(zero_jaw_ff.get_output_port(), plant.get_actuation_input_port(jaw_instance))
    jaw_reference = builder.AddNamedSystem("gripper.reference", Multiplexer([1, 1]))
    jaw_zero_velocity = builder.AddNamedSystem("gripper.zero_velocity", ConstantVectorSource(np.zeros(1)))
    builder.Connect(jaw_zero_velocity.get_output_port(), jaw_reference.get_input_port(1))
    builder.Connect(jaw_reference.get_output_port(), plant.get_desired_state_input_port(jaw_instance))
    positions = builder.AddNamedSystem("panda.state_demux", Demultiplexer([n, n]))
    builder.Connect(plant.get_state_output_port(panda), positions.get_input_port())
    jaw_demux = builder.AddNamedSystem("gripper.state_demux", Demultiplexer([1, 1]))
    builder.Connect(plant.get_state_output_port(jaw_instance), jaw_demux.get_input_port())

    builder.ExportInput(velocity_input.get_input_port(), "panda.velocity_commanded")
    builder.ExportOutput(positions.get_output_port(0), "panda.position_measured")
    builder.ExportOutput(positions.get_output_port(1), "panda.velocity_estimated")
    from uadt_drake.config import Epos4Gripper

    if isinstance(scenario.gripper_drive, Epos4Gripper):
        # A real jaw drive beside the simulated arm: the drive takes the set-point, the
        # simulated jaw shows where the drive says the jaw is.
        drive_in, drive_out = add_epos4(builder, scenario)
        builder.Connect(drive_out, jaw_reference.get_input_port(0))
        builder.ExportInput(drive_in, "gripper.position_commanded")
        builder.ExportOutput(drive_out, "gripper.position_measured")
    else:
        builder.ExportInput(jaw_reference.get_input_port(0), "gripper.position_commanded")
        builder.ExportOutput(jaw_demux.get_output_port(0), "gripper.position_measured")
    builder.ExportOutput(plant.get_net_actuation_output_port(panda), "panda.net_actuation")
    if not isinstance(scenario.gripper_drive, Epos4Gripper):  # the EPOS4's own output torque otherwise
        builder.ExportOutput(plant.get_net_actuation_output_port(jaw_instance), "gripper.net_actuation")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(plant.get_state_output_port(), "plant.state")
    diagram = builder.Build()
    diagram.set_name("station")
    return SimulatedStation(diagram, plant, scene_graph, panda, jaw_joint)


def add_joint_controller(builder: DiagramBuilder, scenario: Scenario, controller_plant: MultibodyPlant,
                         x_estimated, x_desired, actuation) -> None:
    """The Panda's joint controller: inverse dynamics on the commanded acceleration
    vd = kp (q_d - q) + kd (v_d - v) + ki ∫(q_d - q), what Drake's InverseDynamicsController
    computes. With ki = 0 (the default) the integral is built out: the PD acceleration is one
    MatrixGain on [x_d; x] and InverseDynamics turns it into torques, the same torques
    without the controller's 7 continuous states, which the Simulator would otherwise
    integrate (three derivative evaluations of the whole Diagram per millisecond)."""
    n = controller_plant.num_positions()
    kp, ki, kd = (np.full(n, g) for g in (scenario.panda.kp, scenario.panda.ki, scenario.panda.kd))
    if scenario.panda.ki != 0.0:
        controller = builder.AddNamedSystem("panda.joint_controller", InverseDynamicsController(
            controller_plant, kp, ki, kd, False))
        builder.Connect(x_estimated, controller.get_input_port_estimated_state())
        builder.Connect(x_desired, controller.get_input_port_desired_state())
        builder.Connect(controller.get_output_port_control(), actuation)
        return
    states = builder.AddNamedSystem("panda.pd_states", Multiplexer([2 * n, 2 * n]))
    Kp, Kd = np.diag(kp), np.diag(kd)
    pd = builder.AddNamedSystem("panda.pd_acceleration", MatrixGain(np.hstack([Kp, Kd, -Kp, -Kd])))
    dynamics = builder.AddNamedSystem("panda.inverse_dynamics", InverseDynamics(controller_plant))
    # InverseDynamics aliases the plant and its binding does not keep it alive (the station's
    # caller may drop its controller plant): the system's Python object, which lives as long
    # as the system does, holds it.
    dynamics.controller_plant = controller_plant
    builder.Connect(x_desired, states.get_input_port(0))
    builder.Connect(x_estimated, states.get_input_port(1))
    builder.Connect(states.get_output_port(), pd.get_input_port())
    builder.Connect(x_estimated, dynamics.get_input_port_estimated_state())
    builder.Connect(pd.get_output_port(), dynamics.get_input_port_desired_acceleration())
    builder.Connect(dynamics.get_output_port_generalized_force(), actuation)


def make_hardware_station(scenario: Scenario, lcm_buses) -> SimpleNamespace:
    """The real patient side behind the simulated station's port names: the Panda over LCM
    (``LcmPanda``) and the jaw drive. ``lcm_buses`` is the LcmBuses of the top builder."""
    from uadt_drake.drivers.panda_lcm import add_lcm_panda

    builder = DiagramBuilder()
    lcm = lcm_buses.Find("panda", scenario.panda.lcm_bus)
    v_in, q_out, v_out, age, robot_status = add_lcm_panda(
        builder, lcm, scenario.panda, command_period=scenario.robot.control_period)
    builder.ExportInput(v_in, "panda.velocity_commanded")
    builder.ExportOutput(q_out, "panda.position_measured")
    builder.ExportOutput(v_out, "panda.velocity_estimated")
    builder.ExportOutput(age, "panda.status_age")   # inf while the robot's status says stop
    builder.ExportOutput(robot_status, "panda.robot_status")
    jaw_in, jaw_out = add_jaw_drive(builder, scenario)
    builder.ExportInput(jaw_in, "gripper.position_commanded")
    builder.ExportOutput(jaw_out, "gripper.position_measured")
    diagram = builder.Build()
    diagram.set_name("station")
    return SimpleNamespace(diagram=diagram, plant=None)


def add_jaw_drive(builder: DiagramBuilder, scenario: Scenario):
    """The jaw drive of a station without a simulated plant: (set-point input, measured
    output). A simulated drive here is ideal (the jaw is where it was told to be)."""
    from uadt_drake.config import Epos4Gripper

    if isinstance(scenario.gripper_drive, Epos4Gripper):
        return add_epos4(builder, scenario)
    jaw = builder.AddNamedSystem("gripper.ideal_drive", PassThrough(1))
    return jaw.get_input_port(), jaw.get_output_port()


def add_epos4(builder: DiagramBuilder, scenario: Scenario):
    """The EPOS4 jaw drive over CANopen: (set-point input, measured output)."""
    from uadt_drake.drivers.epos4 import Epos4GripperDrive

    drive = builder.AddNamedSystem("gripper.epos4", Epos4GripperDrive(
        scenario.gripper_drive, period=scenario.gripper.update_period,
        max_output_torque=scenario.gripper.max_output_torque))
    builder.ExportOutput(drive.GetOutputPort("gripper_status"), "gripper.status")
    builder.ExportOutput(drive.GetOutputPort("gripper_homing"), "gripper.homing")
    # The torque at the forceps (gearhead output) from the drive's current: the session's jaw_torque.
    builder.ExportOutput(drive.GetOutputPort("jaw_output_torque"), "gripper.net_actuation")
    return drive.GetInputPort("jaw_position_desired"), drive.GetOutputPort("jaw_position_measured")
