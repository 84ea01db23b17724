"""The surgeon-side haptic path: LCM types, LCM haptic/pedal sources, Omega.7 driver, bridge.

The cross-process tests use real UDP multicast on loopback (ttl=0) with a unique channel per
test, a second Python process publishing, and a Drake Diagram (DrakeLcm + LcmInterfaceSystem
+ the source) advanced by a Simulator. Nothing sleeps to decide: every wait is a bounded loop
that advances the simulator until the condition holds or a wall-clock timeout passes.
"""

import filecmp
import json
import math
import shutil
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem

import uadt_drake
from uadt_drake.drivers import omega
from uadt_drake.config import LcmHaptic, LcmPedals
from uadt_drake.drivers.lcm_haptic import (
    LcmHapticReceiver,
    LcmPedalReceiver,
    add_lcm_haptic_source,
    add_lcm_pedal_source,
)
from uadt_drake.lcmtypes import lcmt_haptic_state, lcmt_pedal_state
from uadt_drake.surgeon_side import run_surgeon_bridge

UDPM = "udpm://239.255.76.67:7667?ttl=0"
PACKAGE_ROOT = Path(uadt_drake.__file__).resolve().parent
REPO_ROOT = PACKAGE_ROOT.parent
WAIT_S = 5.0

TWIST_A = [0.1, -0.2, 0.3, 0.01, -0.02, 0.03]
TWIST_B = [-0.5, 0.25, 0.125, 0.2, 0.1, -0.05]


def unique(prefix):
    return f"{prefix}_{uuid.uuid4().hex}"


# --------------------------------------------------------------------------- helpers
class Rig:
    """A Diagram with LcmInterfaceSystem + LCM haptic and pedal sources, and its Simulator."""

    def __init__(self, url, haptic_channel, pedal_channel, **receiver_options):
        self.lcm = DrakeLcm(url)
        builder = DiagramBuilder()
        builder.AddSystem(LcmInterfaceSystem(self.lcm))
        self.haptic = add_lcm_haptic_source(builder, self.lcm, haptic_channel, **receiver_options)
        self.pedals = add_lcm_pedal_source(builder, self.lcm, pedal_channel, **receiver_options)
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.simulator.Initialize()
        root = self.simulator.get_context()
        self._hc = self.haptic.GetMyContextFromRoot(root)
        self._pc = self.pedals.GetMyContextFromRoot(root)

    def V_in(self):
        return self.haptic.GetOutputPort("V_in").Eval(self._hc).copy()

    def gripper(self):
        return float(self.haptic.GetOutputPort("gripper_opening").Eval(self._hc)[0])

    def haptic_status(self):
        return self.haptic.GetOutputPort("haptic_status").Eval(self._hc).copy()

    def pedal(self):
        return float(self.pedals.GetOutputPort("pedal").Eval(self._pc)[0])

    def pedal_status(self):
        return self.pedals.GetOutputPort("pedal_status").Eval(self._pc).copy()

    def step(self, dt=0.005):
        self.simulator.AdvanceTo(self.simulator.get_context().get_time() + dt)

    def wait_until(self, condition, what, timeout=WAIT_S):
        """Advances the simulator until condition() or ``timeout`` wall seconds; fails naming ``what``."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                pytest.fail(f"timed out after {timeout} s waiting for {what}; haptic_status "
                            f"{self.haptic_status()}, pedal_status {self.pedal_status()}")
            self.step()


PUBLISHER_SCRIPT = textwrap.dedent("""
    import json, queue, sys, threading, time
    from uadt_drake.drivers.lcm_haptic import HapticPublisher, PedalPublisher
    url, haptic_channel, pedal_channel = sys.argv[1:4]
    haptic = HapticPublisher(haptic_channel, lcm_url=url)
    pedals = PedalPublisher(pedal_channel, lcm_url=url)
    commands = queue.Queue()
    def read_stdin():
        for line in sys.stdin:
            commands.put(json.loads(line))
        commands.put(None)
    threading.Thread(target=read_stdin, daemon=True).start()
    print("ready", flush=True)
    latest = {}
    while True:
        try:
            command = commands.get(timeout=0.005)
        except queue.Empty:
            command = {}
        if command is None:
            break
        if command:
            latest[command.pop("kind")] = command
        # Republish the latest of each kind (same utime, so identical bytes): a message lost or
        # sent before the receiver subscribed is sent again, and the receiver sees it once.
        if "haptic" in latest:
            haptic.publish(**latest["haptic"])
        if "pedal" in latest:
            pedals.publish(**latest["pedal"])
""")


class PublisherProcess:
    """A second Python process that publishes what it is told (JSON lines on its stdin)."""

    def __init__(self, url, haptic_channel, pedal_channel):
        self.proc = subprocess.Popen(
            [sys.executable, "-c", PUBLISHER_SCRIPT, url, haptic_channel, pedal_channel],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            cwd=REPO_ROOT)
        line = self.proc.stdout.readline()  # blocks until the child is up (or dies: "")
        if line.strip() != "ready":
            self.proc.kill()
            pytest.fail(f"publisher process did not start: {self.proc.stderr.read()}")
        self._utime = 1000

    def _send(self, **command):
        self._utime += 1
        command["utime"] = self._utime
        self.proc.stdin.write(json.dumps(command) + "\n")
        self.proc.stdin.flush()

    def haptic(self, twist, gripper, buttons=0):
        self._send(kind="haptic", V_in=list(twist), gripper=gripper, buttons=buttons)

    def pedal(self, pressed, connected=True):
        self._send(kind="pedal", pressed=pressed, connected=connected)

    def close(self):
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=5)
        except Exception:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture
def publisher_process():
    started = []

    def start(*args):
        started.append(PublisherProcess(*args))
        return started[-1]
    yield start
    for p in started:
        p.close()


# --------------------------------------------------------------------------- two processes, udpm
def test_udpm_second_process_haptic_and_pedals(publisher_process):
    haptic_channel, pedal_channel = unique("TEST_HAPTIC"), unique("TEST_PEDALS")
    rig = Rig(UDPM, haptic_channel, pedal_channel)
    # Nothing received yet: zero twist, gripper 0, pedals released, age inf.
    rig.step()
    np.testing.assert_array_equal(rig.V_in(), np.zeros(6))
    assert rig.gripper() == 0.0 and rig.pedal() == 0.0
    assert math.isinf(rig.haptic_status()[0]) and rig.haptic_status()[1] == 0
    assert math.isinf(rig.pedal_status()[0])

    pub = publisher_process(UDPM, haptic_channel, pedal_channel)
    pub.haptic(TWIST_A, 0.4, buttons=3)
    pub.pedal(True, True)
    rig.wait_until(lambda: rig.gripper() == 0.4 and rig.pedal() == 1.0, "first haptic + pedal")
    np.testing.assert_array_equal(rig.V_in(), TWIST_A)
    age, rejected = rig.haptic_status()
    assert 0.0 <= age < 1.0 and rejected == 0
    assert math.isfinite(rig.pedal_status()[0]) and rig.pedal_status()[1] == 0

    # Malformed messages are rejected and counted: the twist drops to zero (a dropped sample
    # moves nothing), the gripper set-point holds.
    pub.haptic([math.nan, 0, 0, 0, 0, 0], 0.5)
    rig.wait_until(lambda: rig.haptic_status()[1] == 1, "NaN twist rejected")
    np.testing.assert_array_equal(rig.V_in(), np.zeros(6))
    assert rig.gripper() == 0.4
    pub.haptic(TWIST_B, 3.0)
    rig.wait_until(lambda: rig.haptic_status()[1] == 2, "gripper 3 rejected")
    np.testing.assert_array_equal(rig.V_in(), np.zeros(6))
    assert rig.gripper() == 0.4
    # The age keeps growing while only rejected messages arrive.
    age_before = rig.haptic_status()[0]
    rig.step(0.05)
    assert rig.haptic_status()[0] > age_before

    # A valid message replaces the latched one.
    pub.haptic(TWIST_B, 1.0)
    rig.wait_until(lambda: rig.gripper() == 1.0, "second valid haptic")
    np.testing.assert_array_equal(rig.V_in(), TWIST_B)
    assert rig.haptic_status()[1] == 2

    # Pressed but the pedal reader lost its Arduino: the source reports released.
    pub.pedal(True, False)
    rig.wait_until(lambda: rig.pedal() == 0.0, "pedal with connected=False")
    pub.pedal(True, True)
    rig.wait_until(lambda: rig.pedal() == 1.0, "pedal pressed again")
    pub.pedal(False, True)
    rig.wait_until(lambda: rig.pedal() == 0.0, "pedal released")
    assert rig.pedal_status()[1] == 0


def test_udpm_surgeon_bridge_process_replays_csv(tmp_path):
    """The bridge itself as the second process: a haptic CSV replayed in real time."""
    haptic_channel, pedal_channel = unique("TEST_HAPTIC"), unique("TEST_PEDALS")
    csv_path = tmp_path / "session.csv"
    csv_path.write_text("t,vx,vy,vz,wx,wy,wz,gripper,pedal\n"
                        "0.0,0.01,0.02,0.03,0.1,0.2,0.3,0.25,1\n")
    rig = Rig(UDPM, haptic_channel, pedal_channel)
    code = ("import sys; from uadt_drake.surgeon_side import run_surgeon_bridge; "
            "run_surgeon_bridge(lcm_url=sys.argv[1], haptic_channel=sys.argv[2], "
            "pedal_channel=sys.argv[3], rate_hz=200, haptic=sys.argv[4], duration=8.0, log=None)")
    proc = subprocess.Popen([sys.executable, "-c", code, UDPM, haptic_channel, pedal_channel,
                             str(csv_path)], cwd=REPO_ROOT, stderr=subprocess.PIPE, text=True)
    try:
        rig.wait_until(lambda: rig.pedal() == 1.0 and rig.gripper() == 0.25, "bridge messages",
                       timeout=8.0)
        np.testing.assert_array_equal(rig.V_in(), [0.1, 0.2, 0.3, 0.01, 0.02, 0.03])
    finally:
        proc.terminate()  # SIGTERM: ends the test's own child, whatever it is doing
        proc.wait(timeout=5)


# --------------------------------------------------------------------------- in process, memq
def publish(lcm, channel, message):
    lcm.Publish(channel, message.encode())


def haptic_message(utime, twist, gripper, buttons=0):
    m = lcmt_haptic_state()
    m.utime, m.twist, m.gripper, m.buttons = utime, list(twist), gripper, buttons
    return m


def pedal_message(utime, pressed, connected):
    m = lcmt_pedal_state()
    m.utime, m.pressed, m.connected = utime, pressed, connected
    return m


def test_memq_in_process_latch_reject_and_counts():
    rig = Rig("memq://", "H", "P")
    rig.step()
    np.testing.assert_array_equal(rig.V_in(), np.zeros(6))
    publish(rig.lcm, "H", haptic_message(1, TWIST_A, 0.75))
    publish(rig.lcm, "P", pedal_message(1, True, True))
    rig.wait_until(lambda: rig.gripper() == 0.75 and rig.pedal() == 1.0, "memq messages")
    np.testing.assert_array_equal(rig.V_in(), TWIST_A)

    bad = [
        haptic_message(2, [0, 0, 0, 1.5, 0, 0], 0.5),         # |v| = 1.5 m/s
        haptic_message(3, [0, 0, 11.0, 0, 0, 0], 0.5),        # |w| = 11 rad/s
        haptic_message(4, [0, 0, 0, 0.8, 0.8, 0], 0.5),       # |v| = 1.13 m/s (norm, not per axis)
        haptic_message(5, TWIST_B, -0.1),                     # gripper < 0
        haptic_message(6, TWIST_B, math.inf),
        haptic_message(7, [0, 0, 0, 0, math.nan, 0], 0.5),
    ]
    for count, message in enumerate(bad, start=1):
        publish(rig.lcm, "H", message)
        rig.wait_until(lambda: rig.haptic_status()[1] == count, f"rejection {count}")
        np.testing.assert_array_equal(rig.V_in(), np.zeros(6))     # a dropped sample moves nothing
        assert rig.gripper() == 0.75                               # the jaw set-point holds
    # The same message sitting on the subscriber's output is counted once.
    rig.step(0.05)
    assert rig.haptic_status()[1] == len(bad)
    # Limits are inclusive: |v| = 1 and |w| = 10 are accepted.
    edge = [0, 0, 10.0, 1.0, 0, 0]
    publish(rig.lcm, "H", haptic_message(8, edge, 0.0))
    rig.wait_until(lambda: rig.V_in()[3] == 1.0, "edge-of-limit message")
    np.testing.assert_array_equal(rig.V_in(), edge)

    publish(rig.lcm, "P", pedal_message(2, True, False))
    rig.wait_until(lambda: rig.pedal() == 0.0, "connected False")
    publish(rig.lcm, "P", pedal_message(-5, True, True))
    rig.wait_until(lambda: rig.pedal_status()[1] == 1, "negative utime rejected")
    assert rig.pedal() == 0.0


def test_receivers_outputs_depend_on_state_only():
    for system in (LcmHapticReceiver(), LcmPedalReceiver()):
        assert not system.HasAnyDirectFeedthrough()


def test_timeout_zeroes_stale_message():
    rig = Rig("memq://", "H", "P", timeout_s=0.05)
    publish(rig.lcm, "H", haptic_message(1, TWIST_A, 0.5))
    publish(rig.lcm, "P", pedal_message(1, True, True))
    rig.wait_until(lambda: rig.pedal() == 1.0 and rig.gripper() == 0.5, "messages")
    rig.step(0.1)  # context time passes, no new message
    np.testing.assert_array_equal(rig.V_in(), np.zeros(6))
    assert rig.gripper() == 0.0 and rig.pedal() == 0.0
    assert rig.haptic_status()[0] > 0.05


def test_config_dataclasses_load_with_drake_yaml():
    assert LcmHaptic().channel == "UADT_HAPTIC" and LcmPedals().channel == "UADT_PEDALS"
    assert yaml_load_typed(schema=LcmHaptic, data="channel: X").channel == "X"
    assert yaml_load_typed(schema=LcmPedals, data="{}").channel == "UADT_PEDALS"


# --------------------------------------------------------------------------- surgeon bridge
class RecordingLcm:
    def __init__(self):
        self.sent = []

    def publish(self, channel, data):
        self.sent.append((time.monotonic(), channel, data))


def test_bridge_replays_csv_and_pedal_column(tmp_path):
    csv_path = tmp_path / "s.csv"
    csv_path.write_text("t,vx,vy,vz,wx,wy,wz,gripper,pedal\n"
                        "0.0,0.01,0,0,0,0,0.5,0.2,0\n"
                        "0.1,0,0.02,0,0,0.25,0,0.6,1\n")
    lc = RecordingLcm()
    ticks = run_surgeon_bridge(lc=lc, haptic_channel="H", pedal_channel="P", rate_hz=200,
                               haptic=str(csv_path), duration=0.25, log=None)
    haptic = [lcmt_haptic_state.decode(d) for _, c, d in lc.sent if c == "H"]
    pedal = [lcmt_pedal_state.decode(d) for _, c, d in lc.sent if c == "P"]
    assert len(haptic) == len(pedal) == ticks + 1   # + the final stop message
    assert 10 <= ticks <= 55                          # 0.25 s at 200 Hz = 50 (fewer if loaded)
    row_a = ([0, 0, 0.5, 0.01, 0, 0], 0.2, False)     # CSV order -> Drake order [w, v]
    row_b = ([0, 0.25, 0, 0, 0.02, 0], 0.6, True)
    rows = []
    for h, p in zip(haptic[:-1], pedal[:-1]):
        row = row_a if h.gripper == 0.2 else row_b
        np.testing.assert_array_equal(h.twist, row[0])
        assert h.gripper == row[1] and p.pressed == row[2]
        rows.append(row is row_a)
    # Row A first, then row B from t = 0.1 s on (held to the end): one switch.
    assert rows[0] and not rows[-1] and rows == sorted(rows, reverse=True)
    # Final message: stop (zero twist, released), gripper held.
    last = haptic[-1]
    np.testing.assert_array_equal(last.twist, np.zeros(6))
    assert last.gripper == 0.6 and not pedal[-1].pressed
    assert all(p.connected for p in pedal)


def test_bridge_zero_and_constant_pedals():
    lc = RecordingLcm()
    run_surgeon_bridge(lc=lc, haptic_channel="H", pedal_channel="P", rate_hz=100, haptic="zero",
                       pedals="pressed", duration=0.05, log=None)
    pedal = [lcmt_pedal_state.decode(d) for _, c, d in lc.sent if c == "P"]
    assert pedal[0].pressed and not pedal[-1].pressed
    with pytest.raises(ValueError, match="serial:<port>"):
        run_surgeon_bridge(lc=RecordingLcm(), haptic="zero", pedals="stomp", duration=0.0, log=None)


def test_bridge_reads_the_pedals_from_a_real_serial_port():
    """'serial:<port>': the bridge reads the Arduino's lines through the real serial reader,
    here on a pty with a writer playing the Nano, and publishes what it reads."""
    import os
    import threading

    master, slave = os.openpty()
    stop = threading.Event()

    def nano():
        while not stop.is_set():
            os.write(master, b"1\n")
            stop.wait(0.02)

    writer = threading.Thread(target=nano, daemon=True)
    writer.start()
    lc = RecordingLcm()
    try:
        # The reader ignores the first 1.5 s after opening (the Nano's reset), then sees "1".
        run_surgeon_bridge(lc=lc, haptic_channel="H", pedal_channel="P", rate_hz=100, haptic="zero",
                           pedals=f"serial:{os.ttyname(slave)}", duration=2.2, log=None)
    finally:
        stop.set()
        writer.join(2)
        os.close(master)
        os.close(slave)
    pedals = [lcmt_pedal_state.decode(d) for _, c, d in lc.sent if c == "P"]
    assert not pedals[0].pressed                       # during the reset grace
    assert any(p.pressed and p.connected for p in pedals)
    assert not pedals[-1].pressed                      # the bridge's goodbye: released


# --------------------------------------------------------------------------- Omega.7
def sdk_present():
    import importlib.util
    return importlib.util.find_spec("forcedimension_core") is not None and omega.find_libdrd()


@pytest.mark.skipif(bool(sdk_present()), reason="the Force Dimension SDK is installed here")
def test_omega_without_sdk_raises_and_check_says_why():
    with pytest.raises(omega.OmegaUnavailable) as info:
        omega.OmegaDevice()
    ok, line = omega.check()
    assert not ok
    assert line == f"haptic: Omega.7 missing ({info.value})"


def test_omega_missing_bindings_message(monkeypatch):
    import importlib.util
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "forcedimension_core" else real(name, *a))
    with pytest.raises(omega.OmegaUnavailable, match=r"^forcedimension-core not installed: "
                                                     r"pip install forcedimension-core"):
        omega.OmegaDevice()
    ok, line = omega.check()
    assert not ok and line.startswith(
        "haptic: Omega.7 missing (forcedimension-core not installed: pip install forcedimension-core")


def test_omega_missing_libdrd_message(monkeypatch, tmp_path):
    import importlib.machinery
    import importlib.util
    real = importlib.util.find_spec
    spec = importlib.machinery.ModuleSpec("forcedimension_core", None)
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: spec if name == "forcedimension_core" else real(name, *a))
    monkeypatch.setattr(omega, "libdrd_search_paths", lambda: [])
    monkeypatch.delenv("FDSDK", raising=False)
    with pytest.raises(omega.OmegaUnavailable, match=r"libdrd\.so not found \(\$FDSDK is not set"):
        omega.OmegaDevice()
    monkeypatch.setenv("FDSDK", str(tmp_path))
    with pytest.raises(omega.OmegaUnavailable) as info:
        omega.OmegaDevice()
    assert "libdrd.so not found" in str(info.value)
    assert str(tmp_path / "lib" / "release") in str(info.value)
    assert "export FDSDK=" in str(info.value)


# The Omega.7 against the SDK stand-in: tests/test_omega.py.


# --------------------------------------------------------------------------- generated code
def lcm_gen():
    candidate = Path(sys.executable).with_name("lcm-gen")
    return str(candidate) if candidate.exists() else shutil.which("lcm-gen")


@pytest.mark.skipif(lcm_gen() is None, reason="lcm-gen not installed (pip install lcm)")
def test_generated_python_is_fresh(tmp_path):
    source = PACKAGE_ROOT / "lcmtypes" / "uadt.lcm"
    subprocess.run([lcm_gen(), "-p", "--ppath", str(tmp_path), str(source)], check=True)
    committed = PACKAGE_ROOT / "lcmtypes" / "uadt"
    fresh = tmp_path / "uadt"
    names = sorted(p.name for p in fresh.iterdir() if p.is_file())
    committed_names = sorted(p.name for p in committed.iterdir()
                             if p.is_file() and not p.name.endswith(".pyc"))
    assert committed_names == names, "regenerate: see uadt_drake/lcmtypes/README.md"
    for name in names:
        assert filecmp.cmp(fresh / name, committed / name, shallow=False), (
            f"uadt_drake/lcmtypes/uadt/{name} differs from lcm-gen's output; regenerate: "
            "see uadt_drake/lcmtypes/README.md")


def test_an_undecodable_datagram_is_rejected_not_fatal():
    rig = Rig("memq://", "H", "P")
    publish(rig.lcm, "H", haptic_message(1, TWIST_A, 0.75))
    rig.wait_until(lambda: rig.gripper() == 0.75, "first message")
    rig.lcm.Publish("H", b"\x01\x02 not an lcmt_haptic_state")
    rig.wait_until(lambda: rig.haptic_status()[1] == 1, "garbage rejected")
    np.testing.assert_array_equal(rig.V_in(), np.zeros(6))
    publish(rig.lcm, "H", haptic_message(2, TWIST_B, 0.5))
    rig.wait_until(lambda: rig.gripper() == 0.5, "valid again")
    np.testing.assert_array_equal(rig.V_in(), TWIST_B)


def _one_at_a_time(rig, channel, messages, sequence_of):
    """Publishes each message and steps until the receiver has looked at it."""
    for message in messages:
        seen = rig.simulator.get_context().get_time()
        publish(rig.lcm, channel, message)
        rig.step(0.002)
        assert rig.simulator.get_context().get_time() > seen
    return sequence_of()


def _sequence(rig, receiver):
    return receiver.GetOutputPort("sequence_status").Eval(receiver.GetMyContextFromRoot(rig.simulator.get_context()))


def test_a_delayed_or_replayed_message_never_reads_as_fresh():
    rig = Rig("memq://", "H", "P")
    _one_at_a_time(rig, "P", [pedal_message(10, True, True), pedal_message(20, False, True)], lambda: None)
    assert rig.pedal() == 0.0
    # The "pressed" of utime 15 overtaken on the way, and a replay of the first message.
    sequence = _one_at_a_time(rig, "P", [pedal_message(15, True, True), pedal_message(10, True, True)],
                              lambda: _sequence(rig, rig.pedals))
    assert rig.pedal() == 0.0 and sequence[3] == 2 and rig.pedal_status()[1] == 0   # dropped, not "rejected"
    _one_at_a_time(rig, "H", [haptic_message(10, TWIST_A, 0.5), haptic_message(20, TWIST_B, 0.5)], lambda: None)
    sequence = _one_at_a_time(rig, "H", [haptic_message(10, TWIST_A, 0.5), haptic_message(20, TWIST_A, 0.5)],
                              lambda: _sequence(rig, rig.haptic))
    np.testing.assert_array_equal(rig.V_in(), TWIST_B)
    assert sequence[3] == 2 and rig.haptic_status()[1] == 0
    # A fresh message is taken again.
    _one_at_a_time(rig, "P", [pedal_message(21, True, True)], lambda: None)
    assert rig.pedal() == 1.0


def test_after_the_senders_clock_steps_back_the_receiver_takes_the_new_time_line():
    from uadt_drake.drivers.lcm_haptic import RESYNC_MESSAGES

    rig = Rig("memq://", "H", "P")
    _one_at_a_time(rig, "P", [pedal_message(10 ** 12, False, True)], lambda: None)
    behind = [pedal_message(1000 + k, True, True) for k in range(RESYNC_MESSAGES)]
    _one_at_a_time(rig, "P", behind[:-1], lambda: None)
    assert rig.pedal() == 0.0 and _sequence(rig, rig.pedals)[3] == RESYNC_MESSAGES - 1
    _one_at_a_time(rig, "P", behind[-1:], lambda: None)
    assert rig.pedal() == 1.0                       # the new time line, after RESYNC_MESSAGES in a row
    _one_at_a_time(rig, "P", [pedal_message(1000, False, True)], lambda: None)
    assert rig.pedal() == 1.0                       # and order holds on it


def test_a_frozen_haptic_stream_with_fresh_timestamps_is_flagged():
    lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(lcm))
    haptic = add_lcm_haptic_source(builder, lcm, "H", frozen_timeout_s=0.05)
    rig = Rig.__new__(Rig)
    rig.lcm, rig.haptic, rig.diagram = lcm, haptic, builder.Build()
    rig.simulator = Simulator(rig.diagram)
    rig.simulator.Initialize()
    rig._hc = haptic.GetMyContextFromRoot(rig.simulator.get_context())
    # Held still at exactly zero: a hand at rest, not a frozen stream.
    _one_at_a_time(rig, "H", [haptic_message(1 + k, np.zeros(6), 0.5) for k in range(60)], lambda: None)
    assert rig.haptic_status()[1] == 0 and _sequence(rig, haptic)[5] == 0
    # A moving hand whose values repeat bit for bit for over 0.05 s while the stamps advance.
    _one_at_a_time(rig, "H", [haptic_message(100 + k, TWIST_A, 0.5) for k in range(20)], lambda: None)
    np.testing.assert_array_equal(rig.V_in(), TWIST_A)
    _one_at_a_time(rig, "H", [haptic_message(200 + k, TWIST_A, 0.5) for k in range(20)], lambda: None)
    assert _sequence(rig, haptic)[5] == 1 and rig.haptic_status()[1] == 1   # flagged once
    np.testing.assert_array_equal(rig.V_in(), np.zeros(6))
    _one_at_a_time(rig, "H", [haptic_message(300, TWIST_B, 0.5)], lambda: None)
    assert _sequence(rig, haptic)[5] == 0
    np.testing.assert_array_equal(rig.V_in(), TWIST_B)


# --------------------------------------------------------------------------- one voice
def _link(rig, receiver):
    from uadt_drake.drivers.lcm_haptic import LinkStatus

    return LinkStatus(receiver.GetOutputPort("link_status").Eval(
        receiver.GetMyContextFromRoot(rig.simulator.get_context())).copy())


def _from(source_id, message):
    message.source_id = source_id
    return message


def test_a_second_source_is_refused_named_and_the_bound_one_taken_again_once_it_is_silent():
    from uadt_drake.drivers.lcm_haptic import OTHER_SOURCE, REFUSE_HOLD, link_event

    rig = Rig("memq://", "H", "P")
    _one_at_a_time(rig, "P", [_from(0x7, pedal_message(10, True, True))], lambda: None)
    _one_at_a_time(rig, "H", [_from(0x7, haptic_message(10, TWIST_A, 0.5))], lambda: None)
    assert rig.pedal() == 1.0 and _link(rig, rig.pedals).bound == 0x7 and _link(rig, rig.haptic).bound == 0x7
    quiet = _link(rig, rig.pedals)
    # A second voice, newer by its utime: refused, nothing it says is taken, and the link reads silent.
    _one_at_a_time(rig, "P", [_from(0x9, pedal_message(10 ** 12, True, True))], lambda: None)
    _one_at_a_time(rig, "H", [_from(0x9, haptic_message(10 ** 12, TWIST_B, 1.0))], lambda: None)
    link = _link(rig, rig.pedals)
    assert link.refused == 1 and link.source == 0x9 and link.bound == 0x7 and int(link.why) == OTHER_SOURCE
    assert rig.pedal() == 0.0 and math.isinf(rig.pedal_status()[0])
    np.testing.assert_array_equal(rig.V_in(), np.zeros(6))
    assert math.isinf(rig.haptic_status()[0]) and rig.gripper() == 0.0
    context = rig.pedals.GetMyContextFromRoot(rig.simulator.get_context())
    assert rig.pedals.fault_message(context) == ("LCM link refused: a message from a second source 0x9 "
                                                 "(bound to 0x7)")
    (kind, cause), = link_event("P")(quiet[:], link[:])
    assert kind == "fault" and "second source 0x9" in cause and cause.startswith("P: ")
    # The bound source's sequence was not advanced by the intruder's utime: its next message counts
    # once the second voice has been silent for REFUSE_HOLD.
    rig.step(REFUSE_HOLD + 0.01)
    _one_at_a_time(rig, "P", [_from(0x7, pedal_message(11, True, True))], lambda: None)
    assert _link(rig, rig.pedals).refused == 0 and rig.pedal() == 1.0 and _sequence(rig, rig.pedals)[3] == 0
    (kind, cause), = link_event("P")(link[:], _link(rig, rig.pedals)[:])
    assert kind == "recovery" and "0x7" in cause


def test_a_utime_beyond_max_clock_offset_is_refused():
    from uadt_drake.drivers.lcm_haptic import CLOCK_OFFSET

    rig = Rig("memq://", "H", "P", max_clock_offset=0.5)
    for receiver in (rig.haptic, rig.pedals):
        receiver.set_clock(lambda context: 1000.0)
    _one_at_a_time(rig, "P", [_from(3, pedal_message(1000_400_000, True, True))], lambda: None)   # +0.4 s: taken
    assert rig.pedal() == 1.0 and _link(rig, rig.pedals).refused == 0
    _one_at_a_time(rig, "P", [_from(3, pedal_message(1010_000_000, False, True))], lambda: None)  # +10 s: refused
    link = _link(rig, rig.pedals)
    assert link.refused == 1 and int(link.why) == CLOCK_OFFSET and link.offset == pytest.approx(10.0)
    assert rig.pedal() == 0.0 and math.isinf(rig.pedal_status()[0])
    context = rig.pedals.GetMyContextFromRoot(rig.simulator.get_context())
    assert "utime +10.000 s from this machine's clock" in rig.pedals.fault_message(context)


def test_a_late_message_is_dropped_not_refused_and_a_run_of_them_is_a_clock_offset():
    """A stall of this process delivers the bridge's messages late (a loaded host at start-up:
    1.17 s behind in a CI run, which refused the link and ended `run`): dropped and counted,
    the link not refused; LATE_MESSAGES of them in a row are the sender's clock behind."""
    from uadt_drake.drivers.lcm_haptic import CLOCK_OFFSET, LATE_MESSAGES

    rig = Rig("memq://", "H", "P", max_clock_offset=0.5)
    for receiver in (rig.haptic, rig.pedals):
        receiver.set_clock(lambda context: 1000.0)
    _one_at_a_time(rig, "P", [_from(3, pedal_message(999_900_000, False, True))], lambda: None)   # -0.1 s: taken
    assert _link(rig, rig.pedals).bound == 3
    late = [_from(3, pedal_message(998_800_000 + k, True, True)) for k in range(3)]   # -1.2 s, "pressed"
    _one_at_a_time(rig, "P", late, lambda: None)
    assert rig.pedal() == 0.0 and _link(rig, rig.pedals).refused == 0   # not taken, not a second voice
    assert _sequence(rig, rig.pedals)[3] == 3
    _one_at_a_time(rig, "P", [_from(3, pedal_message(1000_000_000, True, True))], lambda: None)   # on time again
    assert rig.pedal() == 1.0 and _sequence(rig, rig.pedals)[6] == 0
    # The sender's clock 1 s behind: late after late, until a run of LATE_MESSAGES is refused.
    behind = [_from(3, haptic_message(999_000_000 + k, TWIST_A, 0.5)) for k in range(LATE_MESSAGES)]
    _one_at_a_time(rig, "H", behind[:-1], lambda: None)
    assert _link(rig, rig.haptic).refused == 0 and _sequence(rig, rig.haptic)[3] == LATE_MESSAGES - 1
    np.testing.assert_array_equal(rig.V_in(), np.zeros(6))
    _one_at_a_time(rig, "H", behind[-1:], lambda: None)
    link = _link(rig, rig.haptic)
    assert link.refused == 1 and int(link.why) == CLOCK_OFFSET and link.offset == pytest.approx(-1.0, abs=1e-3)


def test_the_bridge_stamps_one_random_source_id_per_run():
    from uadt_drake.config import ConstantPedals, Scenario, ZeroHaptic
    from uadt_drake.surgeon_side import SurgeonBridge

    class Wire:
        def __init__(self):
            self.sent = []

        def publish(self, channel, data):
            self.sent.append((channel, data))

    scenario = Scenario()
    scenario.haptic, scenario.pedals = ZeroHaptic(), ConstantPedals(False)
    ids = []
    for _ in range(2):
        wire = Wire()
        bridge = SurgeonBridge(scenario, lc=wire, haptic_channel="H", pedal_channel="P")
        bridge.tick(0.0)
        bridge.tick(0.001)
        haptic = [lcmt_haptic_state.decode(data).source_id for channel, data in wire.sent if channel == "H"]
        pedals = [lcmt_pedal_state.decode(data).source_id for channel, data in wire.sent if channel == "P"]
        assert haptic and pedals
        ids.append(set(haptic) | set(pedals))
    assert all(len(run) == 1 and next(iter(run)) > 0 for run in ids) and ids[0] != ids[1]
