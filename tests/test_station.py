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

from uadt_drake.config import Entrance, LcmHaptic, LcmPanda, LcmPedals, load_scenario
from uadt_drake.drivers.panda_lcm import zero_velocity_command
from uadt_drake.standins.panda_driver import ControlLoopException
from uadt_drake.standins.panda_emulator import FrankaDriverEmulator
from uadt_drake.station import Station, make_station, scene_pose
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
