"""Conformance of `uadt-drake panda-sim-driver` with drake-franka-driver's source, one test per
behaviour (see uadt_drake/standins/panda_driver.py for the source line each follows): the
driver runs in a second process, over UDP-multicast LCM on loopback."""

import math
import signal
import subprocess
import sys
import time
import uuid

import lcm
import numpy as np
import pytest
from drake import lcmt_panda_status

from uadt_drake.drivers.panda_lcm import zero_velocity_command
from uadt_drake.config import DEFAULT_HARDWARE_LCM_URL
from uadt_drake.standins.panda_driver import (MAX_JOINT_ACCELERATION, MAX_JOINT_JERK, MAX_JOINT_VELOCITY,
                                              K_DELTA_T)

URL = DEFAULT_HARDWARE_LCM_URL
LOWPASS_GAIN = K_DELTA_T / (K_DELTA_T + 1.0 / (2.0 * math.pi * 30.0))   # libfranka lowpassFilter at 30 Hz


class Driver:
    """The stand-in in its own process, and this side's bus (statuses kept in order)."""

    def __init__(self, *flags):
        tag = uuid.uuid4().hex[:8]
        self.command, self.status = f"CONF_CMD_{tag}", f"CONF_STATUS_{tag}"
        self.process = subprocess.Popen(
            [sys.executable, "-m", "uadt_drake.cli", "panda-sim-driver", "--lcm-url", URL,
             "--command-channel", self.command, "--status-channel", self.status, "--duration", "60", *flags],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.bus = lcm.LCM(URL)
        self.statuses = []
        # No bound on the queue (LCM's default keeps 30 and drops the rest): a loaded host holds
        # this process back, and the statuses it then missed spanned 2 robot ticks at the median.
        self.bus.subscribe(self.status,
                           lambda _, data: self.statuses.append(lcmt_panda_status.decode(data))).set_queue_capacity(0)
        assert self.wait(lambda: self.statuses, 60), "no status from the driver"

    def wait(self, predicate, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.bus.handle_timeout(5)
            if predicate():
                return True
        return bool(predicate())

    def send(self, v=None, *, utime=None, **fields):
        message = zero_velocity_command(int(time.time() * 1e6) if utime is None else utime)
        if v is not None:
            message.joint_velocity = [float(x) for x in v]
        for name, value in fields.items():
            setattr(message, name, value)
        self.bus.publish(self.command, message.encode())

    def stream(self, v, seconds, **fields):
        """Commands at about 200 Hz for ``seconds`` of wall time, each stamped as sent."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.send(v, **fields)
            self.bus.handle_timeout(5)

    def ended(self, timeout=20):
        assert self.wait(lambda: self.process.poll() is not None, timeout), "the driver did not end"
        return self.process.returncode, self.process.stdout.read()

    def stop(self):
        if self.process.poll() is None:
            self.process.terminate()
        try:
            return self.process.communicate(timeout=20)[0]
        except subprocess.TimeoutExpired:
            self.process.kill()
            return ""


@pytest.fixture
def driver():
    drivers = []

    def start(*flags):
        drivers.append(Driver(*flags))
        return drivers[-1]

    yield start
    for d in drivers:
        d.stop()


def joint7(v):
    return [0, 0, 0, 0, 0, 0, v]


def test_status_fields_as_the_driver_fills_them(driver):
    """DFD 690-739: utime the host's epoch µs, robot_mode kMove, robot_utime the robot's ms
    clock (x 1000), control_mode never filled."""
    d = driver()
    assert d.wait(lambda: len(d.statuses) > 50, 10)
    status = d.statuses[-1]
    assert status.num_joints == 7 and len(status.joint_position) == 7
    assert status.robot_mode == lcmt_panda_status.kMove
    assert status.control_mode == 0
    assert abs(status.utime * 1e-6 - time.time()) < 1.0
    steps = np.diff([s.robot_utime for s in d.statuses[-50:]])
    # One status per 1 ms tick, the robot's ms clock times 1000. A status this side's socket
    # lost (UDP: a receiver descheduled on a loaded machine overflows its buffer) shows as a
    # step of 2000 or more, still whole milliseconds.
    assert np.all(steps > 0) and np.all(steps % 1000 == 0), steps
    assert np.median(steps) == 1000, steps


def test_one_command_is_held_between_ticks_until_it_expires(driver):
    """DFD 405 (the command is never cleared after use) and 383-390 (expiry by utime, here at
    the driver's own default --expire_sec 0.1): a single command runs on every tick until the
    driver's clock is 0.1 s past its utime, then the velocity is zero. Judged on the driver's
    clock (each status's utime), as the 20 ms test below, not by counting statuses: a loaded
    host runs fewer, late ticks in those 0.1 s (44 instead of ~100, once in CI)."""
    d = driver("--expire-sec", "0.1")
    first = len(d.statuses)
    stamp = int(time.time() * 1e6)
    d.send(joint7(0.05), utime=stamp)
    assert d.wait(lambda: len(d.statuses) > first + 400, 10)
    statuses = d.statuses[first:]
    dq_d = np.array([s.joint_velocity_desired[6] for s in statuses])
    peak = int(np.argmax(dq_d))
    # As below: status k carries tick k - 1's filter output. The command still ran at tick
    # peak - 1 (clock within 0.1 s), no more at tick peak (clock past it).
    used, cut = statuses[peak - 1].utime - stamp, statuses[peak + 1].utime - stamp
    assert used <= 100_000 < cut, (used, cut)
    # Held, not used once: the 30 Hz filter reaches 0.04 of the command's 0.05 only after 10
    # or more ticks of it.
    assert dq_d.max() > 0.04, dq_d.max()
    assert abs(dq_d[-1]) < 1e-6                        # expired: commanded zero, filtered out


def test_by_default_a_command_expires_after_20_ms_as_the_bring_up_sets_it(driver):
    """The bring-up's --expire_sec 0.02 is panda-sim-driver's default: one command runs until
    the driver's clock is 20 ms past its utime, then zero is commanded: the filtered velocity
    peaks at the last tick within those 20 ms. Judged on the driver's clock (each status's
    utime, DFD 383-384), not by counting statuses: a loaded host runs late ticks back to back."""
    d = driver()
    first = len(d.statuses)
    stamp = int(time.time() * 1e6)
    d.send(joint7(0.05), utime=stamp)
    assert d.wait(lambda: len(d.statuses) > first + 200, 10)
    statuses = d.statuses[first:]
    dq_d = np.array([s.joint_velocity_desired[6] for s in statuses])
    peak = int(np.argmax(dq_d))
    # Status k carries the filter's output of tick k - 1, which read the clock after status
    # k - 1 went out and before status k did: the command still ran at tick peak - 1 (its
    # clock within 20 ms, so status peak - 1's utime too), no more at tick peak (its clock, so
    # status peak + 1's utime, past 20 ms).
    used, cut = statuses[peak - 1].utime - stamp, statuses[peak + 1].utime - stamp
    assert used <= 20_000 < cut, (used, cut)
    assert dq_d.max() < 0.05 * (1 - (1 - LOWPASS_GAIN) ** 23)    # never near 0.05: cut off after 20 ticks
    assert abs(dq_d[-1]) < 1e-6
    assert "expire_sec 0.02" in d.stop()


def test_expiry_is_by_the_commands_utime_not_by_its_arrival(driver):
    """DFD 383-390: abs(now_us - utime) > expire_usec gives zero velocity, however fresh the
    arrival: commands stamped 0.2 s in the past (or in the future) never move the arm."""
    d = driver()
    for offset in (-0.2, +0.2):
        # Until 50 of the driver's ticks have answered such commands (20 s at most: a test
        # process that a loaded host descheduled takes its statuses in late; 32 came in a
        # fixed 0.3 s once).
        first = len(d.statuses)
        end = time.monotonic() + 20.0
        while time.monotonic() < end and len(d.statuses) <= first + 50:
            d.send(joint7(0.2), utime=int((time.time() + offset) * 1e6))
            d.bus.handle_timeout(5)
        assert len(d.statuses) > first + 50
        assert max(abs(s.joint_velocity_desired[6]) for s in d.statuses[first:]) == 0.0
    first = len(d.statuses)
    d.stream(joint7(0.05), 0.3)                        # stamped as sent: executed
    assert max(s.joint_velocity_desired[6] for s in d.statuses[first:]) > 0.04


def test_libfranka_low_pass_at_30_hz(driver):
    """libfranka control_loop.cpp convertMotion + lowpass_filter.cpp: a small step (below the
    rate limits) comes in as y_k = y_(k-1) + gain (step - y_(k-1)), gain = dt / (dt + 1/(2 pi 30))."""
    d = driver()
    first = len(d.statuses)
    d.stream(joint7(0.02), 0.2)
    dq_d = [s.joint_velocity_desired[6] for s in d.statuses[first:]]
    k = next(i for i, v in enumerate(dq_d) if v != 0.0)
    expected = [0.02 * (1 - (1 - LOWPASS_GAIN) ** n) for n in range(1, 6)]
    assert dq_d[k:k + 5] == pytest.approx(expected, rel=1e-9)


def test_libfranka_rate_limits_a_command_beyond_them(driver):
    """libfranka rate_limiting.cpp limitRate with rate_limiting.h's limits: a 50 rad/s command
    is neither executed as is nor refused: velocity, acceleration and jerk stay within the
    limits while the joint ramps up towards the velocity limit."""
    d = driver()
    first = len(d.statuses)
    d.stream(joint7(50.0), 0.25)
    d.stream(joint7(0.0), 0.1)
    window = d.statuses[first:]
    dq = np.array([s.joint_velocity_desired[6] for s in window])
    ddq = np.array([s.joint_acceleration_desired[6] for s in window])
    assert dq.max() <= MAX_JOINT_VELOCITY[6] + 1e-12
    assert dq.max() > 1.0                              # it did run the command, limited
    assert np.abs(ddq).max() <= MAX_JOINT_ACCELERATION[6] + 1e-9
    # The jerk between the robot ticks the statuses carry (robot_utime, 1 ms a tick): a
    # status this process missed on a loaded host spans more than one tick.
    ticks = np.diff(np.array([s.robot_utime for s in window]) // 1000)
    assert (ticks >= 1).all() and np.median(ticks) == 1
    assert (np.abs(np.diff(ddq)) / (ticks * K_DELTA_T)).max() <= MAX_JOINT_JERK[6] * (1 + 1e-9)
    assert d.process.poll() is None                    # no exception, the loop runs on


def test_a_command_into_a_joint_limit_is_the_robots_reflex_and_the_driver_ends(driver):
    """The robot's joint_position_limits_violation reflex ends libfranka's control loop with an
    exception; the driver logs it, recovers and returns 0 (DFD 317-330, 823-825)."""
    d = driver()
    d.stream(joint7(2.0), 3.0)
    code, out = d.ended()
    assert code == 0
    assert "Control loop exception" in out and "reflex" in out and "Running recovery" in out
    # The reflex reaches the host as silence: the status is published only from the control
    # callback (DFD 361-363), which libfranka no longer calls; no status ever said kReflex.
    d.bus.handle_timeout(50)
    assert d.statuses and all(s.robot_mode == lcmt_panda_status.kMove for s in d.statuses)


@pytest.mark.parametrize("bad, what", [(dict(control_mode_expected=1), "control_mode_expected"),
                                       (dict(num_joint_position=7, joint_position=[0.0] * 7), "num_joint_position"),
                                       (dict(num_joint_velocity=6, joint_velocity=[0.0] * 6), "num_joint_velocity")])
def test_a_wrong_mode_or_size_ends_the_driver_as_its_source_does(driver, bad, what):
    """DFD 377-381 (DRAKE_THROW_UNLESS) and 392-395 (runtime_error): the control loop ends,
    error recovery runs, main returns 0 and no status follows."""
    d = driver()
    d.send(**bad)
    code, out = d.ended()
    assert code == 0
    assert "Control loop exception" in out and what in out


def test_a_non_finite_command_ends_the_driver(driver):
    """libfranka checkFinite / limitRate: std::invalid_argument, then as above."""
    d = driver()
    d.send(joint7(float("nan")))
    code, out = d.ended()
    assert code == 0 and "infinite or NaN" in out


def test_undecodable_datagrams_are_dropped_and_counted(driver):
    """lcm-cpp's typed handler returns on a decode error: the driver keeps running."""
    d = driver()
    for garbage in (b"", b"\x00" * 3, b"not an lcmt_panda_command at all"):
        d.bus.publish(d.command, garbage)
    first = len(d.statuses)
    # Commands until the filtered velocity is near the command's, within a deadline (not a
    # fixed 0.2 s of wall time: beside two CPU-bound processes that was too few ticks once).
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and not any(s.joint_velocity_desired[6] > 0.04 for s in d.statuses[first:]):
        d.stream(joint7(0.05), 0.05)
    assert max(s.joint_velocity_desired[6] for s in d.statuses[first:]) > 0.04
    out = d.stop()
    assert "3 undecodable datagrams dropped" in out


def test_in_lockstep_one_status_per_tick_while_commands_come_and_repeats_while_none_do(driver):
    """--lockstep-origin-us: before the first command the clock stands still and the same
    status goes out every ms of wall time (a sender's start-up check sees the arm); while
    commands come, one status per tick of their stamps, however slowly they come (here one
    every 10 ms of wall time, a sender at a tenth of real time); once none came for
    LOCKSTEP_IDLE, the repeats resume."""
    from uadt_drake.standins.panda_driver import LOCKSTEP_IDLE

    origin = int(time.time() * 1e6)
    d = driver("--lockstep-origin-us", str(origin))
    assert d.wait(lambda: len(d.statuses) > 20, 10)
    assert {s.utime for s in d.statuses} == {origin}          # standing still, repeated
    first = len(d.statuses)
    for k in range(1, 31):
        d.send(joint7(0.0), utime=origin + 1000 * k)
        end = time.monotonic() + 0.01
        while time.monotonic() < end:
            d.bus.handle_timeout(2)
    assert d.wait(lambda: any(s.utime == origin + 30_000 for s in d.statuses), 10)
    ticking = [s.utime for s in d.statuses[first:] if s.utime > origin]
    assert ticking == sorted(set(ticking)), "a status repeated between ticks"
    assert len(ticking) >= 25 and ticking[-1] == origin + 30_000
    seen = len(d.statuses)
    assert d.wait(lambda: len(d.statuses) > seen + 20, 10 + LOCKSTEP_IDLE)   # idle again: repeats
    assert {s.utime for s in d.statuses[seen:]} == {origin + 30_000}


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("lockstep", [False, True], ids=["wall-clock", "lockstep"])
def test_ctrl_c_or_sigterm_ends_the_driver_cleanly(driver, sig, lockstep):
    """Ctrl-C or SIGTERM, while the loop waits on LCM (in lockstep, lcm_handle_timeout almost
    all the time, which a signal interrupts with -1), ends the driver at the loop's next turn:
    exit 0 as DFD's main returns (823-825), its closing count printed, no traceback. Each
    signal is sent once the driver's statuses flow, so that it lands in the loop."""
    flags = ("--lockstep-origin-us", str(int(time.time() * 1e6))) if lockstep else ()
    d = driver(*flags)
    assert d.wait(lambda: len(d.statuses) > 20, 10)
    d.process.send_signal(sig)
    code, out = d.ended()
    assert code == 0, out
    assert "Traceback" not in out and "commands received" in out.splitlines()[-1], out
