"""Surgeon side and patient side as two processes over UDP-multicast LCM on loopback:
`uadt-drake surgeon-bridge` replays a session (haptic + pedals) and the patient-side Diagram
receives it with the LCM haptic and pedal sources and drives the simulated Panda."""

import subprocess
import sys
import time
import uuid

import lcm

import numpy as np
import pytest

from uadt_drake.config import DEFAULT_HARDWARE_LCM_URL, LcmHaptic, LcmPedals, load_scenario
from uadt_drake.hardware_run import run

from conftest import angle_between, write_session


@pytest.fixture
def channels():
    tag = uuid.uuid4().hex[:8]
    return f"TEST_HAPTIC_{tag}", f"TEST_PEDALS_{tag}"


def start_bridge(csv, haptic_channel, pedal_channel, duration, pedals=None):
    """Starts the surgeon side and returns once its first message is on the wire."""
    process = subprocess.Popen(
        [sys.executable, "-m", "uadt_drake.cli", "surgeon-bridge", "--haptic", str(csv),
         "--lcm-url", DEFAULT_HARDWARE_LCM_URL, "--haptic-channel", haptic_channel,
         "--pedal-channel", pedal_channel, "--duration", str(duration)]
        + ([] if pedals is None else ["--pedals", pedals]),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    bus = lcm.LCM(DEFAULT_HARDWARE_LCM_URL)
    received = []
    bus.subscribe(pedal_channel, lambda *_: received.append(True))
    deadline = time.monotonic() + 30
    while not received and time.monotonic() < deadline and process.poll() is None:
        bus.handle_timeout(20)
    assert received, "the surgeon bridge published nothing"
    return process


def patient_scenario(haptic_channel, pedal_channel):
    scenario = load_scenario("default")
    scenario.haptic = LcmHaptic(channel=haptic_channel)
    scenario.pedals = LcmPedals(channel=pedal_channel)
    return scenario


# The Arduino Nano's side of a pty, in a process of its own (so that the Diagram in this
# process, which holds the GIL, cannot delay its lines): a line with the pedal state every
# 5 ms (the firmware sends every 50 ms; the bridge's reader reads 100 ms of silence as
# released, and a loaded host can hold this process back that long) and at once on a
# change, the state read from stdin ("0" or "1").
NANO = r"""
import os, select, sys, tty
master, slave = os.openpty()
tty.setraw(slave)
print(os.ttyname(slave), flush=True)
state = b"0"
while True:
    ready, _, _ = select.select([sys.stdin], [], [], 0.005)
    if ready:
        line = sys.stdin.readline()
        if not line:
            break
        state = line.strip().encode()
    os.write(master, state + b"\n")
"""


class PedalPresser:
    """The test's foot on the pedals, timed in the patient side's simulated time: ``out``
    takes the run's lines (a report every second of wall time says the simulated time), presses
    at ``press_at`` s (once the bridge's reader has passed its reset grace), releases once ``hold`` s have passed since the press was reported, and
    ends the run ``tail`` s after the release. So the press lasts at least ``hold`` s of
    simulated time however fast this host runs the Diagram (and at most one report more)."""

    def __init__(self, nano, *, press_at=1.0, hold=1.0, tail=0.5, let_go=None):
        import threading

        from uadt_drake.config import SerialPedals

        self.nano = nano
        # The bridge's reader discards what the Nano sends for reset_grace s after opening it.
        self.not_before = time.monotonic() + SerialPedals.reset_grace + 0.5
        self.let_go = let_go or (lambda: self._set(0))   # what ends the hold
        self.stop = threading.Event()
        self.lines = []
        self.press_at, self.hold, self.tail = press_at, hold, tail
        self.pressed_at = self.released_at = None

    def _set(self, state):
        self.nano.stdin.write(f"{state}\n")
        self.nano.stdin.flush()

    def __call__(self, line):
        self.lines.append(line)
        if not line.startswith("run: t = "):
            return
        t = float(line.split()[3])
        if self.pressed_at is None and t >= self.press_at and time.monotonic() >= self.not_before:
            self._set(1)
            self.pressed_at = t
        elif self.pressed_at is not None and self.released_at is None and t >= self.pressed_at + self.hold:
            self.let_go()
            self.released_at = t
        elif self.released_at is not None and t >= self.released_at + self.tail:
            self.stop.set()


@pytest.fixture
def nano():
    process = subprocess.Popen([sys.executable, "-c", NANO], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    process.path = process.stdout.readline().strip()
    yield process
    process.kill()
    process.wait(10)


def test_surgeon_bridge_drives_the_patient_side_over_lcm(tmp_path, channels, nano):
    """The bridge replays the hand moving right and reads the pedals from the Arduino (a pty);
    the test presses them once the patient side runs and lets go after 1 s of its simulated
    time. The tool must move right, as far as the log says the gate was engaged: what is
    checked does not depend on how fast this host is."""
    haptic_channel, pedal_channel = channels
    vy = 0.01
    csv = write_session(tmp_path / "surgeon.csv", [dict(t=0.0, vy=vy), dict(t=600.0, vy=vy)])
    bridge = start_bridge(csv, haptic_channel, pedal_channel, duration=600, pedals=f"serial:{nano.path}")
    presser = PedalPresser(nano)
    try:
        code = run(patient_scenario(haptic_channel, pedal_channel), duration=30.0,   # (the presser stops it sooner)
                   log_path=str(tmp_path / "patient.npz"), out=presser, stop=presser.stop)
    finally:
        bridge.terminate()
        bridge.wait(10)
    lines = presser.lines
    assert code == 0 and presser.stop.is_set(), lines
    assert lines[0].startswith("haptic: found") and lines[1].startswith("pedals: found")
    log = dict(np.load(tmp_path / "patient.npz"))
    v_y = log["V_in"][log["t"] > 0.1, 4]                               # vy, as sent ...
    assert np.all((v_y == vy) | (v_y == 0.0)) and (v_y == vy).mean() > 0.9   # (... or 0 if stale)
    pressed = log["pedal"] == 1.0
    assert pressed.any() and not pressed[0] and not pressed[-1]
    # What the log says was engaged (the gate's mode): a starved link on a loaded host reads
    # as released and stops the gate until a fresh press, so the motion is measured against
    # the gate's engaged stretches, not the test's press. Within a stretch the gate's output
    # is the twist smoothed by the first-order filter (restarted from zero at each engage)
    # times the smoothstep of the ramp (pedal_gate.py's behaviour as documented), and the tip
    # moves at a_t times it; a stretch lasts as many log samples as it spans.
    engaged = log["gate_state"][:, 0] == 1.0
    edges = np.flatnonzero(np.diff(np.r_[0, engaged.astype(int), 0]))
    stretches = [(i0, i1) for i0, i1 in zip(edges[::2], edges[1::2])]
    assert stretches
    log_period = float(np.median(np.diff(log["t"])))
    assert sum(i1 - i0 for i0, i1 in stretches) * log_period >= 0.3, stretches  # (motion enough to tell its direction)
    scenario = patient_scenario(haptic_channel, pedal_channel)
    period = scenario.robot.control_period
    ramp, tau = scenario.safety.engage_ramp, scenario.safety.command_filter_time_constant
    expected = 0.0
    for i0, i1 in stretches:
        k = np.arange(1, round((i1 - i0) * log_period / period) + 1)
        r = np.minimum(k * period / ramp, 1.0)
        filtered = 1.0 - (1.0 - min(1.0, period / tau)) ** k
        expected += scenario.mapping.alpha_t * vy * period * np.sum(filtered * r * r * (3.0 - 2.0 * r))
    d_C = log["R_WC"].T @ (log["p_WF"][-1] - log["p_WF"][0])
    assert np.linalg.norm(d_C) == pytest.approx(expected, rel=0.1), (d_C, expected, edges, lines[-1])
    assert angle_between(d_C, [0.0, -1.0, 0.0]) < 0.05                  # hand right -> tip right
    assert np.nanmax(log["rcm_error"]) < 0.1e-3                       # (NaN until the RCM latches)


def test_lost_link_stops_the_patient_side(tmp_path, channels, nano):
    """The bridge dies mid-motion (SIGKILL: no goodbye message), the pedals still held: its
    last message said 'pressed, moving', but a stale pedal message reads as released, so the
    arm stops. Timed in the patient side's simulated time, as above."""
    haptic_channel, pedal_channel = channels
    csv = write_session(tmp_path / "surgeon.csv", [dict(t=0.0, vy=0.01), dict(t=600.0, vy=0.01)])
    bridge = start_bridge(csv, haptic_channel, pedal_channel, duration=600, pedals=f"serial:{nano.path}")
    presser = PedalPresser(nano, let_go=bridge.kill, tail=1.0)
    try:
        code = run(patient_scenario(haptic_channel, pedal_channel), duration=30.0,   # (the presser stops it sooner)
                   log_path=str(tmp_path / "patient.npz"), out=presser, stop=presser.stop)
    finally:
        bridge.kill()
        bridge.wait(10)
    assert code == 0 and presser.stop.is_set(), presser.lines
    log = dict(np.load(tmp_path / "patient.npz"))
    pressed = log["pedal"] == 1.0
    assert pressed.any() and not pressed[0] and not pressed[-1]
    first, last = np.flatnonzero(pressed)[[0, -1]]
    released_at = log["t"][last]
    # It was moving (about 2 mm/s once ramped in) ... A starved link on a loaded host can cut
    # the engaged time short (a stale pedal reads as released), so "moving" is at least 0.1 mm
    # while the gate was engaged, not a distance that assumes the whole hold engaged.
    engaged = np.flatnonzero(log["gate_state"][:, 0] == 1.0)
    assert engaged.size, "the gate never engaged"
    assert np.linalg.norm(log["p_WF"][engaged[-1]] - log["p_WF"][engaged[0]]) > 0.1e-3
    speed = np.linalg.norm(np.diff(log["p_WF"], axis=0), axis=1) / np.diff(log["t"])
    after = log["t"][1:] > released_at + 0.1
    assert after.sum() > 10
    assert speed[after].max() < 1e-4                                     # ... and stopped (< 0.1 mm/s)
