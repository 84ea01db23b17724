"""The Panda over real UDP-multicast LCM on loopback, against `uadt-drake panda-sim-driver`
running in a second process (the stand-in for drake-franka-driver)."""

import subprocess
import sys
import time
import uuid

import lcm
import numpy as np
import pytest
from drake import lcmt_panda_command, lcmt_panda_status

from uadt_drake.hardware_run import run
from uadt_drake.panda_lcm import LcmPanda, check_panda, zero_velocity_command
from uadt_drake.scenario import DEFAULT_HARDWARE_LCM_URL, load_scenario
from uadt_drake.session import simulate
from uadt_drake.teleop import build_teleop_diagram

URL = DEFAULT_HARDWARE_LCM_URL


def wait_until(predicate, timeout, bus=None):
    """Polls ``predicate`` (handling LCM traffic on ``bus``) until true or ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if bus is not None:
            bus.handle_timeout(5)
        else:
            time.sleep(0.005)
        if predicate():
            return True
    return predicate()


@pytest.fixture
def channels():
    tag = uuid.uuid4().hex[:8]
    return f"TEST_PANDA_COMMAND_{tag}", f"TEST_PANDA_STATUS_{tag}"


@pytest.fixture
def start_driver(channels):
    """start_driver(*flags) -> the `uadt-drake panda-sim-driver` process (stopped at teardown)."""
    command, status = channels
    processes = []

    def start(*flags):
        process = subprocess.Popen(
            [sys.executable, "-m", "uadt_drake.cli", "panda-sim-driver", "--lcm-url", URL,
             "--command-channel", command, "--status-channel", status, "--duration", "60", *flags],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        processes.append(process)
        return process

    yield start
    for process in processes:
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(10)
            except subprocess.TimeoutExpired:
                process.kill()


@pytest.fixture
def sim_driver(start_driver):
    return start_driver()


class StatusListener:
    def __init__(self, bus, channel):
        self.messages = []
        bus.subscribe(channel, lambda _, data: self.messages.append(lcmt_panda_status.decode(data)))


def velocity_command(v, mode=2, n=7):
    message = zero_velocity_command(int(time.time() * 1e6))
    message.num_joint_velocity = n
    message.joint_velocity = list(v)[:n]
    message.control_mode_expected = mode
    return message


def test_sim_driver_reports_status_runs_commands_and_expires_them(sim_driver, channels):
    command, status = channels
    bus = lcm.LCM(URL)
    listener = StatusListener(bus, status)
    assert wait_until(lambda: listener.messages, 30, bus), "no status from the driver"
    first = listener.messages[-1]
    assert first.num_joints == 7 and first.robot_mode == lcmt_panda_status.kMove
    assert first.control_mode == 0          # drake-franka-driver never fills it
    v = [0, 0, 0, 0, 0, 0, 0.2]
    sent_until = time.monotonic() + 0.3
    while time.monotonic() < sent_until:               # stream commands at ~200 Hz
        bus.publish(command, velocity_command(v).encode())
        bus.handle_timeout(5)
    moving = listener.messages[-1]
    assert moving.joint_velocity_desired[6] == pytest.approx(0.2)
    assert moving.joint_position[6] - first.joint_position[6] > 0.03
    # No command for longer than expire_sec (0.1 s): the driver commands zero velocity.
    assert wait_until(lambda: abs(listener.messages[-1].joint_velocity_desired[6]) < 1e-6, 2.0, bus)
    held = listener.messages[-1].joint_position[6]
    assert wait_until(lambda: len(listener.messages) > 200, 2.0, bus)
    assert listener.messages[-1].joint_position[6] == pytest.approx(held, abs=1e-3)


@pytest.mark.parametrize("bad", [dict(mode=1), dict(n=6)])
def test_sim_driver_rejects_a_wrong_mode_or_array_size(sim_driver, channels, bad):
    command, status = channels
    bus = lcm.LCM(URL)
    listener = StatusListener(bus, status)
    assert wait_until(lambda: listener.messages, 30, bus)
    bus.publish(command, velocity_command([0.0] * 7, **bad).encode())
    assert wait_until(lambda: sim_driver.poll() is not None, 10)
    assert sim_driver.returncode == 0            # the driver's main returns 0 after the loop ends
    assert "Control loop exception" in sim_driver.stdout.read()


def test_start_up_check_says_missing_and_run_refuses_to_move(channels, tmp_path):
    command, status = channels
    ok, line = check_panda(URL, LcmPanda(status_channel=status, status_timeout=0.3))
    assert not ok and line.startswith("panda: missing")
    scenario = load_scenario("default")
    scenario.panda = LcmPanda(command_channel=command, status_channel=status, status_timeout=0.3)
    bus = lcm.LCM(URL)
    commands = []
    bus.subscribe(command, lambda _, data: commands.append(data))
    lines = []
    assert run(scenario, duration=1.0, log_path=str(tmp_path / "log.npz"), out=lines.append) == 2
    assert any(line.startswith("panda: missing") for line in lines)
    assert "not starting" in lines[-1]
    bus.handle_timeout(50)
    assert commands == []


def test_start_up_check_says_wrong_mode(channels):
    command, status = channels
    bus = lcm.LCM(URL)
    message = lcmt_panda_status()
    message.num_joints = 7
    for name in ("joint_position", "joint_position_desired", "joint_velocity", "joint_velocity_desired",
                 "joint_acceleration_desired", "joint_torque", "joint_torque_desired", "joint_torque_external"):
        setattr(message, name, [0.0] * 7)
    message.robot_mode = lcmt_panda_status.kIdle   # the driver runs, its velocity loop does not
    message.control_mode = 2                       # (never filled by the driver: not looked at)

    import threading
    stop = threading.Event()
    publisher = threading.Thread(target=lambda: [bus.publish(status, message.encode()) or time.sleep(0.01)
                                                 for _ in iter(lambda: stop.is_set(), True)], daemon=True)
    publisher.start()
    try:
        ok, line = check_panda(URL, LcmPanda(status_channel=status, status_timeout=2.0))
    finally:
        stop.set()
        publisher.join(2)
    assert not ok and line.startswith("panda: wrong mode")


def _distance_to_path(points, path):
    """Distance (m) from each of ``points`` to the polyline ``path`` (N x 3 each)."""
    a, b = path[:-1], path[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30)
    s = np.clip(np.einsum("kij,ij->ki", points[:, None, :] - a[None], ab) / length2, 0.0, 1.0)
    nearest = a[None] + s[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - nearest, axis=2).min(axis=1)


class LockstepClock:
    """A clock the test controls, for both sides: ORIGIN + the Diagram's time, in epoch s.
    The driver runs in lockstep with the stamps (``--lockstep-origin-us``); and before it
    stamps the command of tick k, the Diagram waits (up to 2 s) until the driver's status
    of tick k-1 is on the wire, so the Diagram never runs ahead of the arm. The status of
    each tick therefore reaches the Diagram one tick later, however fast this host is."""

    def __init__(self, origin_us: int, status_channel: str):
        import threading

        self.origin_us = origin_us
        self._latest = -1
        self._condition = threading.Condition()
        self._bus = lcm.LCM(URL)
        self._bus.subscribe(status_channel, self._on_status)
        self._running = True
        self._thread = threading.Thread(target=self._listen, daemon=True)
        self._thread.start()

    def _on_status(self, _, data):
        with self._condition:
            self._latest = max(self._latest, lcmt_panda_status.decode(data).utime)
            self._condition.notify_all()

    def _listen(self):
        while self._running:
            self._bus.handle_timeout(20)

    def close(self):
        self._running = False
        self._thread.join(2)

    def __call__(self, context):
        if context is None:
            return self.origin_us * 1e-6
        stamp_us = self.origin_us + round(context.get_time() * 1e6)
        with self._condition:
            self._condition.wait_for(lambda: self._latest >= stamp_us - 1000, timeout=2.0)
        return stamp_us * 1e-6


def test_scripted_session_over_lcm_matches_the_pure_simulation(start_driver, channels, tmp_path):
    """The whole hardware path on one machine: the Diagram in this process, the arm in the
    sim driver's. The tool must trace the pure simulation's path (within 0.3 mm) and get as
    far along it (up to 0.3 s of progress, within 0.1 mm); RCM error within 0.1 mm.

    This test is about the LCM path, not about real time, so it gives both sides a clock it
    controls (LockstepClock): the arm runs each command for exactly the time the Diagram says
    passed, and the Diagram never runs ahead of the arm, however fast this host is. (On the
    wall clock, a Diagram below real time lets the arm run each command longer: a slow host
    moved the tool further along the path. Real time has its own tests.) The path is
    compared, not the position at each instant: the status reaches the Diagram a tick late."""
    command, status = channels
    origin_us = int(time.time() * 1e6)
    start_driver("--lockstep-origin-us", str(origin_us))
    duration = 3.5
    scenario = load_scenario("default")
    # A scheduling hiccup must not end this comparison, and the lockstep driver's status is
    # not real time (the status watchdogs and the start-up rate check have their own tests,
    # with their real limits).
    scenario.panda = LcmPanda(command_channel=command, status_channel=status, status_timeout=30.0,
                              status_loss_timeout=1.0, min_status_rate=0.0)
    scenario.safety.robot_timeout = 0.5
    bus = lcm.LCM(URL)
    commands = []
    bus.subscribe(command, lambda _, data: commands.append(lcmt_panda_command.decode(data)))
    lines = []
    clock = LockstepClock(origin_us, status)
    try:
        code = run(scenario, duration=duration, log_path=str(tmp_path / "hw.npz"), out=lines.append, clock=clock)
    finally:
        clock.close()
    assert code == 0, lines
    assert any(line.startswith("panda: found") for line in lines)
    assert any("zero velocity sent" in line for line in lines)
    hardware = dict(np.load(tmp_path / "hw.npz"))

    reference_scenario = load_scenario("default")
    reference_scenario.duration = duration
    reference = simulate(build_teleop_diagram(reference_scenario)).log
    p_reference, p_hardware = reference["p_WF"], hardware["p_WF"]
    assert np.linalg.norm(p_reference[-1] - p_reference[0]) > 2e-3   # it did move
    off_path = _distance_to_path(p_hardware, p_reference)
    worst = int(np.argmax(off_path))
    progress = reference["t"] <= duration - 0.3
    not_reached = _distance_to_path(p_reference[progress], p_hardware)
    context = (f"off the path by up to {off_path[worst] * 1e3:.4f} mm (t={hardware['t'][worst]:.3f} s); "
               f"path not reached by {not_reached.max() * 1e3:.4f} mm; {lines[-1]}")
    assert off_path.max() < 0.3e-3, context
    assert not_reached.max() < 0.1e-3, context
    assert hardware["rcm_error"].max() < 0.1e-3, context
    # Shutdown left a zero-velocity command as the last word on the channel.
    wait_until(lambda: False, 0.2, bus)
    assert commands and np.all(np.array(commands[-1].joint_velocity) == 0.0)
    assert all(c.utime >= origin_us for c in commands)   # stamped with the clock given


def test_losing_the_arms_status_ends_the_run_with_zero_velocity(sim_driver, channels, tmp_path):
    command, status = channels
    scenario = load_scenario("default")
    scenario.panda = LcmPanda(command_channel=command, status_channel=status, status_timeout=30.0)
    bus = lcm.LCM(URL)
    commands = []
    bus.subscribe(command, lambda _, data: commands.append(lcmt_panda_command.decode(data)))
    import threading

    killer = threading.Timer(0.0, lambda: None)

    def kill_driver_when_moving():
        # The driver dies once the run is under way (SIGKILL: no goodbye).
        wait_until(lambda: len(commands) > 1500, 30, bus)
        sim_driver.kill()

    killer = threading.Thread(target=kill_driver_when_moving, daemon=True)
    killer.start()
    lines = []
    code = run(scenario, duration=20.0, log_path=str(tmp_path / "hw.npz"), out=lines.append)
    killer.join(5)
    assert code == 1, lines
    assert any(line.startswith("stopped: device error: panda: no status") for line in lines), lines
    assert any("zero velocity sent" in line for line in lines)
    log = dict(np.load(tmp_path / "hw.npz"))
    assert log["t"][-1] < 10.0           # it stopped at the fault, not at the end of the run
