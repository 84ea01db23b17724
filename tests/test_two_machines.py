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

from uadt_drake.drivers.lcm_haptic import LcmHaptic, LcmPedals
from uadt_drake.hardware_run import run
from uadt_drake.scenario import DEFAULT_HARDWARE_LCM_URL, load_scenario

from conftest import angle_between, write_session


@pytest.fixture
def channels():
    tag = uuid.uuid4().hex[:8]
    return f"TEST_HAPTIC_{tag}", f"TEST_PEDALS_{tag}"


def start_bridge(csv, haptic_channel, pedal_channel, duration):
    """Starts the surgeon side and returns once its first message is on the wire."""
    process = subprocess.Popen(
        [sys.executable, "-m", "uadt_drake.cli", "surgeon-bridge", "--haptic", str(csv),
         "--lcm-url", DEFAULT_HARDWARE_LCM_URL, "--haptic-channel", haptic_channel,
         "--pedal-channel", pedal_channel, "--duration", str(duration)],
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


def test_surgeon_bridge_drives_the_patient_side_over_lcm(tmp_path, channels):
    haptic_channel, pedal_channel = channels
    # The pedals are released while the patient side starts up (a fresh press is needed to
    # engage), then pressed with the hand moving right; the patient side records what it
    # received and did.
    csv = write_session(tmp_path / "surgeon.csv", [dict(t=0.0, vy=0.02, pedal=0), dict(t=4.0, vy=0.02, pedal=1),
                                                   dict(t=60.0, pedal=0)])
    bridge = start_bridge(csv, haptic_channel, pedal_channel, duration=60)
    try:
        lines = []
        code = run(patient_scenario(haptic_channel, pedal_channel), duration=4.5,
                   log_path=str(tmp_path / "patient.npz"), out=lines.append)
    finally:
        bridge.terminate()
        bridge.wait(10)
    assert code == 0, lines
    assert lines[0].startswith("haptic: found") and lines[1].startswith("pedals: found")
    log = dict(np.load(tmp_path / "patient.npz"))
    vy = log["V_in"][log["t"] > 0.1, 4]                                # vy, as sent ...
    assert np.all((vy == 0.02) | (vy == 0.0)) and (vy == 0.02).mean() > 0.9   # (... or 0 if stale)
    pressed = log["pedal"] == 1.0
    assert pressed.any() and not pressed[0]
    pressed_at = log["t"][np.argmax(pressed)]
    assert pressed[log["t"] >= pressed_at].mean() > 0.9                  # (a stale link reads as released)
    d_C = log["R_WC"].T @ (log["p_WF"][-1] - log["p_WF"][0])
    assert np.linalg.norm(d_C) > 1.5e-3                                 # ~0.2 * 0.02 m/s * 2 s
    assert angle_between(d_C, [0.0, -1.0, 0.0]) < 0.05                  # hand right -> tip right
    assert log["rcm_error"].max() < 0.1e-3


def test_lost_link_stops_the_patient_side(tmp_path, channels):
    """The bridge dies mid-motion: its last message said 'pressed, moving', but a stale
    pedal message reads as released, so the arm stops."""
    haptic_channel, pedal_channel = channels
    csv = write_session(tmp_path / "surgeon.csv", [dict(t=0.0, vy=0.02, pedal=0), dict(t=4.0, vy=0.02, pedal=1),
                                                   dict(t=60.0, pedal=0)])
    bridge = start_bridge(csv, haptic_channel, pedal_channel, duration=60)
    import threading

    killer = threading.Timer(5.5, bridge.kill)   # SIGKILL: no goodbye message from the bridge
    killer.start()
    try:
        lines = []
        code = run(patient_scenario(haptic_channel, pedal_channel), duration=6.5,
                   log_path=str(tmp_path / "patient.npz"), out=lines.append)
    finally:
        killer.cancel()
        bridge.kill()
        bridge.wait(10)
    assert code == 0, lines
    log = dict(np.load(tmp_path / "patient.npz"))
    pressed = log["pedal"] == 1.0
    assert pressed.any() and not pressed[-1]
    released_at = log["t"][np.argmax(pressed) + np.argmax(~pressed[np.argmax(pressed):])]
    after = log["t"] > released_at + 0.1
    speed = np.linalg.norm(np.diff(log["p_WF"], axis=0), axis=1) / np.diff(log["t"])
    assert after.sum() > 10
    assert speed[after[1:]].max() < 1e-4                                 # stopped (< 0.1 mm/s)
