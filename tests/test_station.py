"""The one station builder (uadt_drake/station.py), the LCM buses the builder shares, and the
Panda driver's in-process stand-in (uadt_drake/standins/panda_emulator.py)."""

import copy

import numpy as np
import pytest
from drake import lcmt_panda_command
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.lcm import LcmBuses

from uadt_drake.config import Entrance, KinematicPanda, LcmHaptic, LcmPanda, LcmPedals, load_scenario
from uadt_drake.drivers.panda_lcm import zero_velocity_command
from uadt_drake.standins.panda_driver import ControlLoopException
from uadt_drake.standins.panda_emulator import FrankaDriverEmulator
from uadt_drake.station import TIP_FRAME, Station, make_station, scene_pose, tip_pose
from uadt_drake.teleop import one_lcm_buses

COMMON_INPUTS = {"panda.velocity_commanded", "gripper.position_commanded"}
COMMON_OUTPUTS = {"panda.position_measured", "panda.velocity_estimated", "gripper.position_measured"}


def _ports(diagram):
    inputs = {diagram.get_input_port(i).get_name() for i in range(diagram.num_input_ports())}
    outputs = {diagram.get_output_port(i).get_name() for i in range(diagram.num_output_ports())}
    return inputs, outputs


def test_simulated_and_hardware_stations_are_one_type_with_the_same_ports():
    scenario = load_scenario("default")
    simulated = make_station(scenario)
    hardware_scenario = copy.deepcopy(scenario)
    hardware_scenario.panda = LcmPanda(status_timeout=0.0)
    buses = LcmBuses()
    lcm = DrakeLcm("memq://")
    buses.Add("default", lcm)
    hardware = make_station(hardware_scenario, lcm_buses=buses)
    assert type(simulated) is type(hardware) is Station
    for station in (simulated, hardware):
        inputs, outputs = _ports(station.diagram)
        assert inputs == COMMON_INPUTS and COMMON_OUTPUTS <= outputs
        assert station.diagram.get_name() == "station"
    assert "panda.status_age" in _ports(hardware.diagram)[1] and "query_object" in _ports(simulated.diagram)[1]
    assert simulated.plant is not None and simulated.q0.shape == (7,)
    assert hardware.plant is None and hardware.q0 is None
    # The entrance: the same pose whether read off the simulated plant or parsed for the hardware.
    model = scene_pose(scenario.directives, "entrance").GetAsMatrix4()
    for station in (simulated, hardware):
        np.testing.assert_allclose(station.X_WL_scene.GetAsMatrix4(), model, atol=1e-12)
        np.testing.assert_allclose(station.X_WL.GetAsMatrix4(), model, atol=1e-12)


def _kinematic_scenario():
    scenario = load_scenario("default")
    scenario.panda = KinematicPanda()
    return scenario


def _port_shapes(diagram):
    def shape(port):
        return port.size() if port.get_data_type().name == "kVectorValued" else type(port.Allocate()).__name__
    return ({diagram.get_input_port(i).get_name(): shape(diagram.get_input_port(i))
             for i in range(diagram.num_input_ports())},
            {diagram.get_output_port(i).get_name(): shape(diagram.get_output_port(i))
             for i in range(diagram.num_output_ports())})


def test_the_kinematic_station_has_the_simulated_station_s_ports_and_fields():
    dynamic = make_station(load_scenario("default"))
    kinematic = make_station(_kinematic_scenario())
    assert type(kinematic) is Station and kinematic.diagram.get_name() == "station"
    assert _port_shapes(kinematic.diagram) == _port_shapes(dynamic.diagram)
    for field in ("plant", "scene_graph", "panda", "jaw_joint"):
        assert getattr(kinematic, field) is not None
    np.testing.assert_array_equal(kinematic.q0, dynamic.q0)   # the same initial posture
    np.testing.assert_allclose(kinematic.X_WL.GetAsMatrix4(), dynamic.X_WL.GetAsMatrix4(), atol=1e-12)


def _kinematic_run(station):
    simulator = Simulator(station.diagram)
    context = simulator.get_mutable_context()
    ports = station.diagram.GetInputPort("panda.velocity_commanded"), station.diagram.GetInputPort(
        "gripper.position_commanded")

    def run(T, v, jaw=0.1):
        ports[0].FixValue(context, v)
        ports[1].FixValue(context, [jaw])
        simulator.AdvanceTo(T)
        return [station.diagram.GetOutputPort(name).Eval(context).copy() for name in (
            "panda.position_measured", "panda.velocity_estimated", "gripper.position_measured")]
    return simulator, run


def test_a_commanded_joint_velocity_moves_the_kinematic_joints_by_v_t_and_stops_at_their_limits():
    station = make_station(_kinematic_scenario())
    h = _kinematic_scenario().panda.time_step
    upper = station.plant.GetPositionUpperLimits()[:7]
    lower = station.plant.GetPositionLowerLimits()[:7]
    v = np.array([0.3, -0.2, 0.1, 0.25, -0.4, 0.35, -0.15])
    simulator, run = _kinematic_run(station)
    T = 200 * h
    q, v_measured, jaw = run(T, v)
    np.testing.assert_allclose(q - station.q0, v * T, rtol=0, atol=1e-12)   # v t, to rounding
    np.testing.assert_allclose(v_measured, v, rtol=0, atol=1e-9)
    assert jaw[0] == 0.1                      # the jaw where it was told to be
    # The geometry follows the joints: the scene's tip (SceneGraph's and the body poses) is
    # where the controller's model puts it.
    context = station.diagram.GetMyContextFromRoot(simulator.get_context())
    frame = station.plant.GetFrameByName(TIP_FRAME)
    X_BF = frame.GetFixedPoseInBodyFrame()
    X_WB = station.diagram.GetOutputPort("body_poses").Eval(context)[int(frame.body().index())]
    np.testing.assert_allclose((X_WB @ X_BF).GetAsMatrix4(), tip_pose(q).GetAsMatrix4(), atol=1e-9)
    query = station.diagram.GetOutputPort("query_object").Eval(context)
    frame_id = station.plant.GetBodyFrameIdOrThrow(frame.body().index())
    np.testing.assert_allclose(query.GetPoseInWorld(frame_id).GetAsMatrix4(), X_WB.GetAsMatrix4(), atol=1e-12)
    # Long enough for every joint to reach the limit it is driven at: each stops there.
    t_limit = float(np.max(np.where(v > 0, upper - station.q0, lower - station.q0) / v))
    T_end = T + np.ceil(t_limit / h) * h + 0.1
    q, v_measured, jaw = run(T_end, v, jaw=1.0)
    np.testing.assert_allclose(q, np.where(v > 0, upper, lower), rtol=0, atol=1e-12)
    np.testing.assert_allclose(v_measured, np.zeros(7), rtol=0, atol=1e-9)
    assert jaw[0] == _kinematic_scenario().gripper.jaw_open    # told past its range: held at its stop
    # Told back, each moves off its limit at once, by v t.
    q_back, v_back, _ = run(T_end + T, -v)
    np.testing.assert_allclose(q_back - q, -v * T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v_back, -v, rtol=0, atol=1e-9)


def test_a_registered_entrance_moves_the_controller_s_entrance_not_the_scene_s():
    scenario = load_scenario("default")
    X_WL = scene_pose(scenario.directives, "entrance")
    moved = X_WL.translation() + 0.004 * X_WL.rotation().matrix()[:, 1]
    scenario.entrance = Entrance(center=list(moved), axis=list(X_WL.rotation().matrix()[:, 0]), radius=0.008)
    station = make_station(scenario)
    np.testing.assert_allclose(station.X_WL_scene.translation(), X_WL.translation(), atol=1e-12)
    np.testing.assert_allclose(station.X_WL.translation(), moved, atol=1e-12)


def test_a_hardware_station_needs_the_lcm_buses():
    scenario = load_scenario("default")
    scenario.panda = LcmPanda()
    with pytest.raises(ValueError, match="LCM buses"):
        make_station(scenario)


def test_one_lcm_buses_serves_every_bus_the_scenario_names():
    scenario = load_scenario("default")
    scenario.haptic = LcmHaptic(lcm_bus="surgeon")
    scenario.pedals = LcmPedals(lcm_bus="pedal_bus")
    lcm = DrakeLcm("memq://")
    buses = one_lcm_buses(scenario, lcm)
    assert set(buses.GetAllBusNames()) == {"default", "surgeon", "pedal_bus"}
    with pytest.raises(RuntimeError):
        buses.Find("a test", "not_a_bus")


def _command(utime, **fields):
    message = zero_velocity_command(utime)
    message.joint_velocity = [0.1 * (i + 1) for i in range(7)]
    for name, value in fields.items():
        setattr(message, name, value)
    return message


def _simulator(emulator, message):
    simulator = Simulator(emulator, emulator.CreateDefaultContext())
    emulator.get_input_port().FixValue(simulator.get_mutable_context(), AbstractValue.Make(message))
    simulator.Initialize()
    return simulator


def test_the_emulator_keeps_its_run_state_in_the_context():
    """Two Contexts of one emulator: a command held in one is not in the other; it runs until
    ``expire_sec`` after it arrived, then zero."""
    emulator = FrankaDriverEmulator(expire_sec=0.05, period=0.01)
    a, b = _simulator(emulator, _command(1_000)), _simulator(emulator, lcmt_panda_command())
    velocity = emulator.get_output_port()
    command = [0.1 * (i + 1) for i in range(7)]
    for simulator, t, expected in ((a, 0.005, command), (b, 0.005, np.zeros(7)), (a, 0.055, command),
                                   (a, 0.065, np.zeros(7)), (b, 0.065, np.zeros(7))):
        simulator.AdvanceTo(t)
        np.testing.assert_allclose(velocity.Eval(simulator.get_context()), expected, err_msg=f"t = {t}")


@pytest.mark.parametrize("fields, what", [(dict(control_mode_expected=1), "control_mode_expected"),
                                          (dict(num_joint_velocity=6, joint_velocity=[0.0] * 6), "num_joint_velocity"),
                                          (dict(num_joint_torque=7, joint_torque=[0.0] * 7), "num_joint_torque")])
def test_the_emulator_refuses_what_the_driver_refuses(fields, what):
    simulator = Simulator(FrankaDriverEmulator())
    simulator.get_system().get_input_port().FixValue(simulator.get_mutable_context(),
                                                     AbstractValue.Make(_command(1_000, **fields)))
    with pytest.raises(ControlLoopException, match=what):
        simulator.AdvanceTo(0.01)
