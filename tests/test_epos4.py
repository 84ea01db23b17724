"""The EPOS4 jaw driver against the simulated EPOS4, over python-can's virtual bus.

The driver and the simulated drive each have their own bus object on one virtual channel
(unique per test), so every frame crosses the bus: SDO, NMT, heartbeat, EMCY and TxPDO.
The simulated drive moves only when the test steps it; conditions that depend on other
threads (EMCY, heartbeat) are polled with a bounded wait, never slept on.
"""

import itertools
import math
import time

import can
import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource

from uadt_drake.drivers.epos4 import (
    MAX_MOTOR_TORQUE, Epos4Driver, Epos4Gripper, Epos4GripperSystem, check)
from uadt_drake.drivers.epos4_sim import SimulatedEpos4

_channels = itertools.count()

# Set-points are held after heartbeat_timeout; a loaded 2-core machine can delay a thread
# by tens of ms, so the tests give the heartbeat more slack than the 0.1 s default.
TEST_HEARTBEAT_TIMEOUT = 0.4


def wait_for(condition, timeout=3.0, poll=0.005, what="condition"):
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


def virtual_bus(channel):
    return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)


def run_drive(drive, seconds, dt=0.01):
    for _ in range(int(round(seconds / dt))):
        drive.step(dt)


@pytest.fixture
def channel(request):
    return f"epos4-{request.node.name}-{next(_channels)}"


@pytest.fixture
def drive(channel):
    sim = SimulatedEpos4(virtual_bus(channel), node_id=1)
    yield sim
    sim.close()


@pytest.fixture
def config(channel):
    return Epos4Gripper(interface="virtual", channel=channel, node_id=1,
                        heartbeat_timeout=TEST_HEARTBEAT_TIMEOUT)


@pytest.fixture
def driver(drive, config):
    d = Epos4Driver(config)
    yield d
    d.close()


def test_config_loads_from_yaml_and_converts_units():
    config = yaml_load_typed(schema=Epos4Gripper, data="""
        interface: socketcan
        channel: can1
        node_id: 3
        jaw_open: 0.3
        profile_velocity: 1.0
    """)
    assert (config.channel, config.node_id, config.jaw_open) == ("can1", 3, 0.3)
    assert config.counts_per_rad == pytest.approx(4096 * 84 / (2 * math.pi))
    # 1 jaw rad/s = 84 motor rad/s = 802.1 rpm.
    assert config.to_rpm(1.0) == round(84 * 60 / (2 * math.pi))
    assert config.current_limit_ma * 1e-3 * config.torque_constant <= MAX_MOTOR_TORQUE
    with pytest.raises(ValueError, match="max_motor_torque"):
        Epos4Gripper(max_motor_torque=0.8).validate()
    with pytest.raises(ValueError, match="jaw_open"):
        Epos4Gripper(jaw_open=-0.1).validate()


def test_connect_starts_node_and_enables_profile_position(drive, driver):
    assert drive.nmt_state == "OPERATIONAL"
    assert drive.state == "OPERATION ENABLED"
    assert drive.statusword & 0x6F == 0x27
    assert drive.mode == 1
    assert drive.value(0x6060) == 1
    status = driver.status()
    assert (status.state, status.enabled, status.fault, status.heartbeat_ok) == (
        "OPERATION ENABLED", True, False, True)
    assert status.nmt_state == "OPERATIONAL"
    # The heartbeat producer was set to a quarter of the timeout.
    assert drive.value(0x1017) == int(TEST_HEARTBEAT_TIMEOUT * 1000 / 4)


def test_configuration_lands_in_the_drive(drive, driver, config):
    assert drive.value(0x6081) == config.to_rpm(config.profile_velocity)
    assert drive.value(0x6083) == config.to_rpm(config.profile_acceleration)
    assert drive.value(0x6084) == config.to_rpm(config.profile_acceleration)
    assert drive.value(0x6085) == config.to_rpm(config.quick_stop_deceleration)
    low, high = drive.value(0x607D, 1), drive.value(0x607D, 2)
    assert (low, high) == (math.ceil(config.jaw_closed * config.counts_per_rad),
                           math.floor(config.jaw_open * config.counts_per_rad))
    assert config.jaw_closed <= low / config.counts_per_rad < config.jaw_closed + 1.0 / config.counts_per_rad
    assert config.jaw_open - 1.0 / config.counts_per_rad < high / config.counts_per_rad <= config.jaw_open
    current_limit_ma = drive.value(0x3001, 2)
    assert current_limit_ma == config.current_limit_ma > 0
    assert current_limit_ma * 1e-3 * config.torque_constant <= 0.5


def test_move_reaches_target(drive, driver, config):
    assert driver.set_jaw(0.2)
    target = round(0.2 * config.counts_per_rad)
    assert drive.target == target
    run_drive(drive, 0.6)
    assert drive.position == target
    assert drive.statusword & (1 << 10)  # target reached
    assert driver.jaw_angle() == pytest.approx(0.2, abs=1.0 / config.counts_per_rad)


def test_set_point_is_clamped_to_the_jaw_range(drive, driver, config):
    assert driver.set_jaw(5.0)
    open_counts = math.floor(config.jaw_open * config.counts_per_rad)
    assert drive.value(0x607A) == open_counts
    run_drive(drive, 1.0)
    assert drive.position == open_counts
    assert driver.jaw_angle() <= config.jaw_open + 1e-9
    assert driver.set_jaw(-1.0)
    assert drive.value(0x607A) == math.ceil(config.jaw_closed * config.counts_per_rad)


def test_the_simulated_drive_clamps_to_its_software_limits(drive, driver, config):
    # Even a target written behind the driver's back stays inside 0x607D.
    driver.node.sdo[0x607A].raw = 10 * math.floor(config.jaw_open * config.counts_per_rad)
    driver.node.sdo[0x6040].raw = 0x3F
    driver.node.sdo[0x6040].raw = 0x0F
    assert drive.target == math.floor(config.jaw_open * config.counts_per_rad)


def test_fault_holds_the_jaw_until_reset(drive, driver, config):
    assert driver.set_jaw(0.1)
    run_drive(drive, 0.5)
    held = drive.position
    drive.inject_fault(0x2320)
    wait_for(lambda: driver.status(refresh=False).fault, what="EMCY at the driver")
    status = driver.status()
    assert status.fault and not status.enabled
    assert status.state == "FAULT"
    assert status.fault_code == 0x2320
    assert "0x2320" in status.message
    assert drive.value(0x603F) == 0x2320
    assert drive.value(0x1001) & 0x01

    assert not driver.set_jaw(0.3)
    run_drive(drive, 0.5)
    assert drive.position == held
    assert drive.value(0x607A) == round(0.1 * config.counts_per_rad)

    status = driver.reset_fault()
    assert status.enabled and not status.fault
    assert drive.state == "OPERATION ENABLED"
    assert drive.value(0x603F) == 0
    assert "0x2320" in status.last_error
    assert driver.set_jaw(0.3)
    run_drive(drive, 0.5)
    assert drive.position == round(0.3 * config.counts_per_rad)


def test_heartbeat_loss_stops_set_points(drive, driver, config):
    assert driver.heartbeat_ok()
    drive.stop_heartbeat()
    wait_for(lambda: not driver.heartbeat_ok(), timeout=TEST_HEARTBEAT_TIMEOUT + 3.0,
             what="heartbeat timeout")
    status = driver.status()
    assert not status.heartbeat_ok and not status.enabled
    assert status.heartbeat_age > TEST_HEARTBEAT_TIMEOUT
    before = drive.value(0x607A)
    assert not driver.set_jaw(0.25)
    assert drive.value(0x607A) == before
    assert drive.target is None

    drive.resume_heartbeat()
    wait_for(driver.heartbeat_ok, what="heartbeat back")
    assert driver.status().enabled
    assert driver.set_jaw(0.25)
    run_drive(drive, 0.6)
    assert drive.position == round(0.25 * config.counts_per_rad)


def test_close_quick_stops_and_disables(drive, config):
    d = Epos4Driver(config)
    assert drive.state == "OPERATION ENABLED"
    d.close()
    assert drive.state == "SWITCH ON DISABLED"
    d.close()  # idempotent


def test_check_reports_found_missing_and_wrong_mode(drive, config, channel):
    ok, line = check(config)
    assert ok, line
    assert line == f"gripper: EPOS4 node 1 on {channel} found, state OPERATION ENABLED"

    missing = Epos4Gripper(interface="virtual", channel=channel + "-empty", node_id=1)
    started = time.monotonic()
    ok, line = check(missing)
    assert not ok
    assert line == f"gripper: EPOS4 node 1 on {channel}-empty missing (no heartbeat in 0.5 s)"
    assert time.monotonic() - started < 3.0

    other = channel + "-csv"
    with SimulatedEpos4(virtual_bus(other), node_id=1, modes=(3, 9)):
        ok, line = check(Epos4Gripper(interface="virtual", channel=other, node_id=1))
    assert not ok
    assert line.startswith(f"gripper: EPOS4 node 1 on {other} wrong mode"), line


def test_driver_on_a_given_bus_object(drive, channel):
    config = Epos4Gripper(interface="socketcan", channel="unused", node_id=1,
                          heartbeat_timeout=TEST_HEARTBEAT_TIMEOUT)
    with Epos4Driver(config, bus=virtual_bus(channel)) as d:
        assert d.status().enabled
    assert drive.state == "SWITCH ON DISABLED"


def test_system_in_a_simulator_moves_the_jaw(drive, driver, config):
    builder = DiagramBuilder()
    gripper = builder.AddSystem(Epos4GripperSystem(driver, period=0.01))
    source = builder.AddSystem(ConstantVectorSource([0.2]))
    builder.Connect(source.get_output_port(), gripper.GetInputPort("jaw_position_desired"))
    builder.ExportOutput(gripper.GetOutputPort("jaw_position_measured"), "jaw")
    builder.ExportOutput(gripper.GetOutputPort("gripper_status"), "status")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    # The drive advances with simulated time, one period per simulator step.
    def advance_drive(context):
        drive.step(0.01)
        return EventStatus.Succeeded()

    simulator.set_monitor(advance_drive)
    simulator.AdvanceTo(0.8)
    context = simulator.get_context()
    assert diagram.GetOutputPort("jaw").Eval(context)[0] == pytest.approx(
        0.2, abs=2.0 / config.counts_per_rad)
    np.testing.assert_array_equal(diagram.GetOutputPort("status").Eval(context), [1.0, 0.0, 1.0])
    assert drive.position == round(0.2 * config.counts_per_rad)


def test_system_holds_the_set_point_on_a_fault(drive, driver, config):
    system = Epos4GripperSystem(driver, period=0.01)
    context = system.CreateDefaultContext()
    measured = system.GetOutputPort("jaw_position_measured")
    status = system.GetOutputPort("gripper_status")

    def tick(desired):
        system.GetInputPort("jaw_position_desired").FixValue(context, [desired])
        context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context))

    tick(0.15)
    np.testing.assert_array_equal(status.Eval(context), [1.0, 0.0, 1.0])
    assert system.last_setpoint(context) == pytest.approx(0.15)
    run_drive(drive, 0.5)
    tick(0.15)
    assert measured.Eval(context)[0] == pytest.approx(0.15, abs=1.0 / config.counts_per_rad)

    drive.inject_fault(0x8611)
    wait_for(lambda: driver.status(refresh=False).fault, what="EMCY at the driver")
    tick(0.3)
    np.testing.assert_array_equal(status.Eval(context), [0.0, 1.0, 1.0])
    assert system.last_setpoint(context) == pytest.approx(0.15)
    run_drive(drive, 0.5)
    tick(0.3)
    assert drive.value(0x607A) == round(0.15 * config.counts_per_rad)
    assert measured.Eval(context)[0] == pytest.approx(0.15, abs=1.0 / config.counts_per_rad)

    drive.stop_heartbeat()
    wait_for(lambda: not driver.heartbeat_ok(), timeout=TEST_HEARTBEAT_TIMEOUT + 3.0,
             what="heartbeat timeout")
    tick(0.3)
    np.testing.assert_array_equal(status.Eval(context), [0.0, 1.0, 0.0])
