"""Fault injection: every fault class of the safety layer, in closed loop on the simulated Panda.

Each rig runs the whole Diagram with the fault's real path wherever there is one: haptic and
pedal messages over LCM (in-process ``memq://``) from a surgeon stand-in, the arm's status over
LCM from an in-process sim driver, the jaw drive over python-can's virtual CAN bus against the
simulated EPOS4, the pedals' serial bytes through a pty. The session follows one script: the
pedals close at 0.05 s and the hand moves (the tip pivots at ~4 mm/s); the fault starts at
``FAULT_AT`` and clears at ``CLEAR_AT`` (the EPOS4 heartbeat's at 1.0 s, to fit its longer
timeout) while the pedals are still held; the pedals are released at ``RELEASE_AT`` and
pressed again at ``PRESS_AT``.

Checked for each fault (``FaultResult.survived``):
- the fault is detected (a safety event of the right kind) and, within 20 ms of that, the
  tool's speed is below 1 mm/s, measured on the simulated arm itself;
- the RCM error never exceeds its 0.5 mm bound;
- with the fault cleared and the pedals still held, nothing moves; only a fresh press
  resumes the motion.
Limit and fixture rows check that the arm slows and stops at the limit or boundary instead.
"""

import copy
import dataclasses
import math
import os
import time
import uuid

import numpy as np
from drake import lcmt_panda_status
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from uadt_drake.drivers.lcm_haptic import LcmHaptic, LcmPedals
from uadt_drake.lcmtypes.uadt import lcmt_haptic_state, lcmt_pedal_state
from uadt_drake.panda_lcm import LcmPanda
from uadt_drake.scenario import SimPanda, load_scenario
from uadt_drake.session import collect_log, rcm_error, tip_poses

FAULT_AT, CLEAR_AT, RELEASE_AT, PRESS_AT, END_AT = 0.6, 0.9, 1.1, 1.2, 1.6
EPOS4_ROW_HEARTBEAT_TIMEOUT = 0.3
"""The EPOS4 rows' heartbeat timeout (s; the driver's default is 0.1): see _epos4_rig."""
HANDOVER_TIMEOUT = 5.0
"""Wall-clock seconds a stand-in waits for a driver's thread to take in what it sent."""
STOP_SPEED = 1e-3          # m/s
STOP_WITHIN = 0.020        # s
RCM_BOUND = 0.5e-3         # m
HAND = np.array([0.0, 0.0, 0.0, 0.0, 0.02, 0.0])   # hand moving right at 2 cm/s, [w; v]


def pedal_script(t: float) -> bool:
    """Both pedals pressed? (released at the start, pressed at 0.05 s, released for the
    recovery at RELEASE_AT, pressed again at PRESS_AT)."""
    return 0.05 <= t < RELEASE_AT or t >= PRESS_AT


@dataclasses.dataclass
class FaultResult:
    name: str
    description: str
    injected_at: float
    detected_at: float
    stopped_at: float
    survived: bool
    checks: dict

    def row(self) -> str:
        fmt = lambda x: "-" if x is None or not math.isfinite(x) else f"{x:.3f}"
        return (f"{self.name:22s} {fmt(self.injected_at):>8s} {fmt(self.detected_at):>11s} "
                f"{fmt(self.stopped_at):>17s}  {'yes' if self.survived else 'NO'}")


class SurgeonStandIn(LeafSystem):
    """Publishes the scripted hand and pedals over LCM every period, as the surgeon bridge
    does, with faults: ``haptic_silent``/``pedals_silent`` windows (no messages),
    ``haptic_bad`` (a function t -> twist to send instead, e.g. NaN) and ``garbage`` (raw
    bytes instead of a message)."""

    def __init__(self, lcm, haptic_channel, pedal_channel, *, period=0.001):
        super().__init__()
        self._lcm, self._haptic_channel, self._pedal_channel = lcm, haptic_channel, pedal_channel
        self.haptic_silent = (math.inf, math.inf)
        self.pedals_silent = (math.inf, math.inf)
        self.haptic_bad = (math.inf, math.inf, None)
        self.garbage = (math.inf, math.inf)
        self.pedals = pedal_script
        self.DeclarePeriodicPublishEvent(period_sec=period, offset_sec=0.0, publish=self._publish)

    def _publish(self, context):
        t = context.get_time()
        utime = int(round(t * 1e6)) + 1
        if not self.haptic_silent[0] <= t < self.haptic_silent[1]:
            if self.garbage[0] <= t < self.garbage[1]:
                self._lcm.Publish(self._haptic_channel, b"\x00garbage" + utime.to_bytes(8, "little"))
            else:
                message = lcmt_haptic_state()
                message.utime = utime
                bad_from, bad_to, bad = self.haptic_bad
                message.twist = list(bad(t) if bad_from <= t < bad_to else HAND)
                message.gripper = 0.0
                message.buttons = 0
                self._lcm.Publish(self._haptic_channel, message.encode())
        if not self.pedals_silent[0] <= t < self.pedals_silent[1]:
            message = lcmt_pedal_state()
            message.utime = utime
            message.pressed = self.pedals(t)
            message.connected = True
            self._lcm.Publish(self._pedal_channel, message.encode())
        return EventStatus.Succeeded()


class _Rig:
    """A scenario plus what to add to its Diagram and what to do while it runs."""

    def __init__(self, *, lcm_panda=False, gripper=None, pedals=None, realtime=False):
        tag = uuid.uuid4().hex[:8]
        self.scenario = load_scenario("default")
        self.scenario.duration = END_AT
        from pydrake.lcm import DrakeLcmParams

        self.scenario.lcm_buses = {"default": DrakeLcmParams(lcm_url="memq://")}
        self.scenario.haptic = LcmHaptic(channel=f"H_{tag}")
        self.scenario.pedals = pedals or LcmPedals(channel=f"P_{tag}")
        self.lcm_panda = lcm_panda
        if lcm_panda:
            self.scenario.panda = LcmPanda(command_channel=f"C_{tag}", status_channel=f"S_{tag}",
                                           status_timeout=0.0)
        if gripper is not None:
            self.scenario.gripper_drive = gripper
        self.realtime = realtime
        self.clock = lambda context: context.get_time()   # the LCM Panda's clock (epoch s)
        self.max_overrun = None
        self.surgeon = None
        self.driver = None
        self.true_q_log = None
        self.actions = []          # (t, callable), run once when the simulation passes t

    def add_extras(self, builder, lcm_buses):
        lcm = lcm_buses.Find("fault rig", "default")
        self.surgeon = builder.AddNamedSystem("surgeon_stand_in", SurgeonStandIn(
            lcm, self.scenario.haptic.channel,
            getattr(self.scenario.pedals, "channel", "UNUSED"), period=self.scenario.robot.control_period))
        if self.lcm_panda:
            from uadt_drake.panda_lcm import build_panda_sim_driver

            driver_scenario = copy.deepcopy(self.scenario)
            driver_scenario.panda = SimPanda()
            driver_scenario.gripper_drive = load_scenario("default").gripper_drive
            diagram, station = build_panda_sim_driver(
                driver_scenario, lcm, command_channel=self.scenario.panda.command_channel,
                status_channel=self.scenario.panda.status_channel)
            diagram.set_name("panda_sim_driver")
            builder.AddSystem(diagram)
            self.driver = diagram
            self.true_q_log = LogVectorOutput(diagram.GetOutputPort("panda.position_measured"), builder,
                                              self.scenario.log_period)

    def run(self, teleop):
        if self.lcm_panda:   # the rig's clock is the simulation's (its in-process driver stamps with it)
            from uadt_drake.panda_lcm import PandaStatusMonitor

            for system in teleop.diagram.GetSubsystemByName("station").GetSystems():
                if isinstance(system, PandaStatusMonitor):
                    system.set_clock(self.clock)
                    system.max_overrun = self.max_overrun
        simulator = Simulator(teleop.diagram)
        if self.realtime:
            simulator.set_target_realtime_rate(1.0)
        pending = sorted(self.actions, key=lambda a: a[0])

        def monitor(context):
            while pending and context.get_time() >= pending[0][0]:
                pending.pop(0)[1](context)
            return EventStatus.Succeeded()

        simulator.set_monitor(monitor)
        simulator.Initialize()
        simulator.AdvanceTo(END_AT)
        return simulator


def _tool_track(teleop, rig, simulator):
    """(t, p_WF, R_WF, log) of the *simulated arm* (the sim driver's plant on the LCM path)."""
    context = simulator.get_context()
    log = collect_log(teleop, context)
    if rig.true_q_log is None:
        return log["t"], log["p_WF"], log["R_WF"], log
    true = rig.true_q_log.FindLog(context)
    p, R = tip_poses(teleop, true.data().T)
    return true.sample_times(), p, R, log


def _evaluate(name, description, teleop, rig, simulator, kinds, clear_at=CLEAR_AT) -> FaultResult:
    """The row's checks; ``clear_at`` is when the fault ended (CLEAR_AT unless the row says)."""
    t, p, R, log = _tool_track(teleop, rig, simulator)
    speed = np.r_[0.0, np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)]
    events = [(et, kind, cause) for et, kind, cause in
              zip(log["events_t"], log["events_kind"], log["events_cause"]) if et >= FAULT_AT - 1e-9]
    detected = next((et for et, kind, _ in events if kind in kinds), math.nan)
    window = (t >= detected) & (t < clear_at) if math.isfinite(detected) else np.zeros_like(t, bool)
    stopped = math.nan
    if window.any():
        idx = np.flatnonzero(window)
        still = speed[idx] < STOP_SPEED
        for k in range(len(idx)):
            if still[k:].all():
                stopped = float(t[idx[k]])
                break
    moving_before = speed[(t > 0.4) & (t < FAULT_AT)].min() > 2e-3
    held = (t > clear_at + 0.02) & (t < RELEASE_AT)
    no_motion_after_clear = bool(held.any() and speed[held].max() < STOP_SPEED)
    resumed = speed[t > PRESS_AT + 0.25].max() > 2e-3 if (t > PRESS_AT + 0.25).any() else False
    rcm = float(np.max(rcm_error(log["p_W_rcm"], p, R)))
    checks = {
        "moving before the fault": bool(moving_before),
        "detected": bool(math.isfinite(detected)),
        f"stopped within {1e3 * STOP_WITHIN:.0f} ms of detection": bool(
            math.isfinite(stopped) and stopped - detected <= STOP_WITHIN + 1e-9),
        "RCM error within 0.5 mm": rcm <= RCM_BOUND,
        "held still after the fault cleared, pedals still down": no_motion_after_clear,
        "resumed only after a fresh press": bool(resumed),
    }
    return FaultResult(name, description, FAULT_AT, detected, stopped, all(checks.values()), checks)


# ---------------------------------------------------------------- the fault classes
def haptic_stale() -> FaultResult:
    rig = _Rig()
    teleop = _build(rig)
    rig.surgeon.haptic_silent = (FAULT_AT, CLEAR_AT)
    return _evaluate("haptic stale", "no haptic message for 0.3 s (surgeon PC or link lost)",
                     teleop, rig, rig.run(teleop), ("watchdog",))


def pedal_stale() -> FaultResult:
    rig = _Rig()
    teleop = _build(rig)
    rig.surgeon.pedals_silent = (FAULT_AT, CLEAR_AT)
    return _evaluate("pedal signal stale", "no pedal message for 0.3 s", teleop, rig, rig.run(teleop),
                     ("watchdog",))


def robot_status_stale() -> FaultResult:
    rig = _Rig(lcm_panda=True)
    teleop = _build(rig)
    publisher = rig.driver.GetSubsystemByName("panda.status_publisher")
    rig.actions.append((0.0, lambda c: publisher.silence(FAULT_AT, CLEAR_AT)))
    return _evaluate("robot status stale", "the Panda's status stops for 0.3 s (LCM, sim driver)",
                     teleop, rig, rig.run(teleop), ("watchdog",))


def robot_mode_reflex() -> FaultResult:
    rig = _Rig(lcm_panda=True)
    teleop = _build(rig)
    encoder = rig.driver.GetSubsystemByName("panda.status_encoder")
    encoder.override(FAULT_AT, CLEAR_AT, robot_mode=lcmt_panda_status.kReflex)
    return _evaluate("panda mode not kMove", "the Panda's status says robot_mode kReflex for 0.3 s "
                     "(LCM, sim driver)", teleop, rig, rig.run(teleop), ("fault",))


def controller_overrun() -> FaultResult:
    rig = _Rig(lcm_panda=True)
    teleop = _build(rig)
    rig.max_overrun = rig.scenario.safety.max_overrun
    # The rig's clock runs 0.1 s ahead of the Diagram for 0.3 s: the Diagram "lags" the wall clock.
    rig.clock = lambda context: context.get_time() + (0.1 if FAULT_AT <= context.get_time() < CLEAR_AT else 0.0)
    return _evaluate("controller overrun", "the Diagram falls 0.1 s behind the (rig's) wall clock for 0.3 s",
                     teleop, rig, rig.run(teleop), ("fault",))


def panda_success_rate_low() -> FaultResult:
    """An event, not a stop: the robot lost commands (control_command_success_rate 0.8)."""
    rig = _Rig(lcm_panda=True)
    teleop = _build(rig)
    encoder = rig.driver.GetSubsystemByName("panda.status_encoder")
    encoder.override(FAULT_AT, CLEAR_AT, control_command_success_rate=0.8)
    simulator = rig.run(teleop)
    t, p, _, log = _tool_track(teleop, rig, simulator)
    events = [(et, cause) for et, kind, cause in zip(log["events_t"], log["events_kind"], log["events_cause"])]
    detected = next((et for et, cause in events if "success_rate 0.80" in cause), math.nan)
    recovered = any("success_rate back" in cause for _, cause in events)
    speed = np.r_[0.0, np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)]
    window = (t > FAULT_AT + 0.05) & (t < CLEAR_AT)
    checks = {"detected": bool(math.isfinite(detected)), "recovery logged": recovered,
              "kept moving (an event, not a stop)": bool(speed[window].min() > 2e-3)}
    return FaultResult("panda success rate low", "control_command_success_rate 0.8 for 0.3 s "
                       "(LCM, sim driver)", FAULT_AT, detected, math.nan, all(checks.values()), checks)


def haptic_nan() -> FaultResult:
    rig = _Rig()
    teleop = _build(rig)
    rig.surgeon.haptic_bad = (FAULT_AT, CLEAR_AT, lambda t: [math.nan, 0, 0, 0, 0.02, 0])
    return _evaluate("haptic NaN", "the haptic twist turns NaN (LCM messages)", teleop, rig,
                     rig.run(teleop), ("watchdog", "rejected_input"))


def haptic_absurd() -> FaultResult:
    rig = _Rig()
    teleop = _build(rig)
    rig.surgeon.haptic_bad = (FAULT_AT, CLEAR_AT, lambda t: [0, 0, 0, 0, 5.0, 0])
    return _evaluate("haptic absurd", "a 5 m/s hand twist (LCM messages)", teleop, rig,
                     rig.run(teleop), ("watchdog", "rejected_input"))


def lcm_malformed() -> FaultResult:
    rig = _Rig()
    teleop = _build(rig)
    rig.surgeon.garbage = (FAULT_AT, CLEAR_AT)
    return _evaluate("LCM malformed", "undecodable datagrams on the haptic channel", teleop, rig,
                     rig.run(teleop), ("watchdog", "rejected_input"))


def _epos4_rig():
    """A rig whose jaw drive is the EPOS4 driver on a virtual CAN bus, against the simulated
    drive (its own thread); real time, since the drive's heartbeat keeps wall-clock time."""
    import can

    from uadt_drake.drivers.epos4 import Epos4Gripper
    from uadt_drake.drivers.epos4_sim import SimulatedEpos4

    channel = f"epos4-fault-{uuid.uuid4().hex[:8]}"
    drive = SimulatedEpos4(can.Bus(interface="virtual", channel=channel, receive_own_messages=False), node_id=1)
    drive.start_thread()
    # The heartbeat timeout is three times the driver's default: the drive then beats every
    # 75 ms and a beat may be 225 ms late before it counts as lost. The heartbeat is judged on
    # the wall clock, and here the drive, its heartbeat producer, the driver's CAN listener and
    # the simulation are threads of one Python process on a virtual machine that pauses (a
    # busy loop saw pauses up to 142 ms in 3 min); with the default, a beat late by 75 ms
    # tripped the watchdog before the fault. The heartbeat row's fault lasts 0.4 s to fit it.
    rig = _Rig(gripper=Epos4Gripper(interface="virtual", channel=channel, node_id=1,
                                    heartbeat_timeout=EPOS4_ROW_HEARTBEAT_TIMEOUT), realtime=True)
    return rig, drive


def epos4_heartbeat() -> FaultResult:
    rig, drive = _epos4_rig()
    try:
        teleop = _build(rig)
        clear_at = FAULT_AT + EPOS4_ROW_HEARTBEAT_TIMEOUT + 0.1
        rig.actions += [(FAULT_AT, lambda c: drive.stop_heartbeat()), (clear_at, lambda c: drive.resume_heartbeat())]
        simulator = rig.run(teleop)
        return _evaluate("EPOS4 heartbeat", "the jaw drive's heartbeat stops (virtual CAN)", teleop, rig,
                         simulator, ("watchdog",), clear_at=clear_at)
    finally:
        _close(teleop if "teleop" in locals() else None)
        drive.close()


def epos4_fault() -> FaultResult:
    rig, drive = _epos4_rig()
    try:
        teleop = _build(rig)
        epos4 = teleop.station.diagram.GetSubsystemByName("gripper.epos4")
        rig.actions += [(FAULT_AT, lambda c: drive.inject_fault(0x2320)),
                        (CLEAR_AT, lambda c: epos4._owned_driver.reset_fault())]
        simulator = rig.run(teleop)
        result = _evaluate("EPOS4 fault", "the jaw drive faults (EMCY, virtual CAN): the jaw holds",
                           teleop, rig, simulator, ("watchdog", "fault"))
        log = collect_log(teleop, simulator.get_context())
        during = (log["t"] > FAULT_AT + 0.05) & (log["t"] < CLEAR_AT)
        result.checks["jaw held during the fault"] = bool(np.ptp(log["jaw"][during]) < 1e-6)
        result.survived = all(result.checks.values())
        return result
    finally:
        _close(teleop if "teleop" in locals() else None)
        drive.close()


def pedal_malformed() -> FaultResult:
    """The pedals' Arduino over a real pty: it sends its lines (at 200 Hz here) and on every
    change; during the fault only garbage arrives (a failing cable or a wrong baud rate).

    The stand-in waits until the reader's thread has taken in each line before the
    simulation goes on, and the reader keeps the simulation's time: what the Diagram sees
    then follows the script only. On the wall clock, a pause of the machine (this kind of
    virtual machine was measured to stall a busy loop for up to 142 ms in 3 min) or of the
    reader's thread would read as a silent Arduino and fail this row for the wrong reason; the
    reader's wall-clock staleness has its own tests (test_pedal_serial.py)."""
    from uadt_drake.drivers.pedal_serial import PedalSerialReader, SerialPedals

    master, slave = os.openpty()
    now = [0.0]
    reader = PedalSerialReader(SerialPedals(port=os.ttyname(slave), reset_grace=0.0), clock=lambda: now[0])
    rig = _Rig(pedals=reader, realtime=False)
    teleop = None
    try:
        teleop = _build(rig)
        last = {"t": -1.0, "pressed": None}
        opened = []

        def handed_over(done, what):
            deadline = time.monotonic() + HANDOVER_TIMEOUT
            while not done():
                if time.monotonic() > deadline:
                    raise RuntimeError(f"pedal_malformed: {what} within {HANDOVER_TIMEOUT} s "
                                       f"(reader: {reader.state()}, {reader.last_error or 'no error'})")
                time.sleep(0.0002)

        def nano(context):
            t = now[0] = context.get_time()
            if not opened:  # once: the reader's thread opens the pty after the build
                handed_over(lambda: reader.state().connected, "the reader did not open the pty")
                opened.append(True)
            pressed = pedal_script(t)
            if t - last["t"] >= 0.005 - 1e-9 or pressed != last["pressed"]:
                line = b"\x8f?#\n" if FAULT_AT <= t < CLEAR_AT else (b"1\n" if pressed else b"0\n")
                taken = reader.state().lines
                os.write(master, line)
                handed_over(lambda: reader.state().lines > taken, f"the line {line!r} at t = {t:.3f} s was not read")
                last.update(t=t, pressed=pressed)
        rig.actions = [(k * 0.001, nano) for k in range(int(END_AT / 0.001) + 1)]
        simulator = rig.run(teleop)
        return _evaluate("pedal bytes malformed", "only garbage on the pedals' serial line (pty)", teleop, rig,
                         simulator, ("watchdog",))
    finally:
        _close(teleop)
        reader.close()
        os.close(master)
        os.close(slave)


def _limit_result(name, description, t, v, q, events, q_lower, q_upper, a_max, kind_text, extra=None,
                  joints=slice(None), until=math.inf, tolerance=1e-6):
    """A limit row: the limit is reported, the arm (or the ``joints`` that meet the limit)
    slows within its acceleration limits and comes to rest before ``until``, never past the
    limit by more than ``tolerance`` (the joint controller's tracking error)."""
    detected = next((et for et, kind, cause in events if kind == "limit" and kind_text in cause), math.nan)
    window = t < until
    t, v, q = t[window], v[window], q[window]
    speed = np.abs(v[:, joints]).reshape(len(t), -1).max(axis=1)
    moving_after = np.maximum.accumulate(speed[::-1])[::-1] >= 1e-3    # still moving at or after k
    stopped = float(t[np.argmin(moving_after)]) if not moving_after[-1] else math.nan
    accel = np.abs(np.diff(v, axis=0)) / np.diff(t)[:, None]
    checks = {
        "limit reported": bool(math.isfinite(detected)),
        "came to rest": bool(math.isfinite(stopped)),
        "within the joint limits": bool(np.all(q >= q_lower - tolerance) and np.all(q <= q_upper + tolerance)),
        "slowed within the acceleration limits": bool(np.all(accel <= a_max[None, :] * 1.001 + 1e-9)),
    }
    checks.update(extra or {})
    return FaultResult(name, description, math.nan, detected, stopped, all(checks.values()), checks)


def joint_limit() -> FaultResult:
    """The surgeon keeps rolling the forceps: joint 7 runs into its limit."""
    rig = _Rig()
    rig.scenario.initial_posture.q_seed = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 2.55]
    teleop = _build(rig)
    rig.surgeon.haptic_bad = (0.0, math.inf, lambda t: [-1.0, 0, 0, 0, 0, 0])   # roll at 0.5 rad/s, toward +q7
    simulator = rig.run(teleop)
    log = collect_log(teleop, simulator.get_context())
    r = rig.scenario.robot
    from uadt_drake.station import panda_limits

    limits = panda_limits(teleop.controller_plant)
    events = list(zip(log["events_t"], log["events_kind"], log["events_cause"]))
    rcm = float(np.max(log["rcm_error"]))
    v_max = r.velocity_limit_fraction * limits.v_max
    # Joint 7 stops at its limit (margin kept, within the joint controller's 5 mrad tracking
    # error); the roll may go on through the other joints, within their limits.
    return _limit_result("joint limit", "a roll held until joint 7 reaches its limit", log["t"], log["v_cmd"],
                         log["q"], events, limits.q_lower + r.position_limit_margin,
                         limits.q_upper - r.position_limit_margin,
                         r.acceleration_limit_fraction * limits.a_max, "joint position limit",
                         {"RCM error within 0.5 mm": rcm <= RCM_BOUND,
                          "joint speeds within their limits": bool(np.all(np.abs(log["v_cmd"]) <= v_max + 1e-9))},
                         joints=6, until=RELEASE_AT, tolerance=0.005)


def singularity() -> FaultResult:
    """A small, steady end-effector twist that drives the arm toward the shoulder
    singularity (wrist centre over the base axis): it must slow and stop, never answer with
    a large joint velocity."""
    from pydrake.multibody.tree import JacobianWrtVariable
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from uadt_drake.station import (PANDA_CARTESIAN_SPEED_LIMITS, make_controller_plant, make_simulated_station,
                                    panda_limits)
    from uadt_drake.systems.cartesian_velocity_controller import CartesianVelocityController
    from uadt_drake.systems.safety_events import SafetyEventLog

    scenario = load_scenario("default")
    sf, r = scenario.safety, scenario.robot
    plant = make_controller_plant()
    limits = panda_limits(plant)
    q_start = np.array([0.0, -0.38, 0.0, -1.3, 0.0, 1.96, 0.785])
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q_start)
    frame_E = plant.GetFrameByName("panda_link8")
    J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E, np.zeros(3),
                                          plant.world_frame(), frame_E)
    V = J @ (0.3 * np.eye(7)[3])          # the twist that straightens the elbow at 0.3 rad/s
    builder = DiagramBuilder()
    station = make_simulated_station(scenario, q_start, plant)
    builder.AddSystem(station.diagram)
    controller = builder.AddNamedSystem("cartesian_velocity_controller", CartesianVelocityController(
        plant, frame_E, period=r.control_period, q_lower=limits.q_lower + r.position_limit_margin,
        q_upper=limits.q_upper - r.position_limit_margin, v_max=r.velocity_limit_fraction * limits.v_max,
        a_max=r.acceleration_limit_fraction * limits.a_max, j_max=sf.jerk_limit_fraction * limits.j_max,
        cartesian_speed_limits=tuple(sf.cartesian_limit_fraction * x for x in PANDA_CARTESIAN_SPEED_LIMITS),
        singularity_thresholds=(sf.singularity_slowdown, sf.singularity_stop)))
    twist = builder.AddSystem(ConstantVectorSource(V))
    builder.Connect(twist.get_output_port(), controller.GetInputPort("V_WE_E"))
    builder.Connect(station.diagram.GetOutputPort("panda.position_measured"), controller.GetInputPort("q"))
    builder.Connect(controller.GetOutputPort("v_commanded"), station.diagram.GetInputPort("panda.velocity_commanded"))
    jaw = builder.AddSystem(ConstantVectorSource(np.zeros(1)))
    builder.Connect(jaw.get_output_port(), station.diagram.GetInputPort("gripper.position_commanded"))
    events = builder.AddSystem(SafetyEventLog(period=r.control_period))
    gate_state = builder.AddSystem(ConstantVectorSource(np.array([1.0, 1.0, 0.0, 0.0])))
    builder.Connect(gate_state.get_output_port(), events.GetInputPort("safety_state"))
    builder.Connect(controller.GetOutputPort("limit"), events.GetInputPort("ik_limit"))
    v_log = LogVectorOutput(controller.GetOutputPort("v_commanded"), builder, scenario.log_period)
    q_log = LogVectorOutput(station.diagram.GetOutputPort("panda.position_measured"), builder, scenario.log_period)
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    simulator.AdvanceTo(4.0)
    t = v_log.FindLog(simulator.get_context()).sample_times()
    v = v_log.FindLog(simulator.get_context()).data().T
    q = q_log.FindLog(simulator.get_context()).data().T
    conditions = []
    for q_i in q:
        plant.SetPositions(context, q_i)
        J_i = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E, np.zeros(3),
                                                plant.world_frame(), frame_E)
        sigma = np.linalg.svd(J_i, compute_uv=False)
        conditions.append(sigma[0] / sigma[-1])
    event_list = [(e.t, e.kind, e.cause) for e in events.events()]
    return _limit_result(
        "singularity", "a steady 0.3 rad/s-elbow twist toward the shoulder singularity", t, v, q, event_list,
        limits.q_lower + r.position_limit_margin - 1e-9, limits.q_upper - r.position_limit_margin + 1e-9,
        r.acceleration_limit_fraction * limits.a_max, "near a singularity",
        {"stopped before the stop threshold": bool(max(conditions) <= sf.singularity_stop + 0.5),
         "no large joint velocity from the small command": bool(np.abs(v).max() <= 0.3 * 1.5)})


def _fixture_row(name, description, hand, measure, bound, code_text) -> FaultResult:
    """The hand keeps pushing toward a boundary of the virtual fixture: the command is reduced
    to its admissible part, the approach to the boundary stops (below 1 mm/s; a part along
    the boundary may go on) without passing it by more than 0.05 mm, and the RCM holds."""
    from uadt_drake.station import scene_pose

    rig = _Rig()
    teleop = _build(rig)
    rig.surgeon.haptic_bad = (0.0, math.inf, lambda t: hand)
    rig.surgeon.pedals = lambda t: t >= 0.05          # held down throughout
    simulator = rig.run(teleop)
    t, p, R, log = _tool_track(teleop, rig, simulator)
    X_WL = scene_pose(rig.scenario.directives, "entrance")
    values = np.array([measure(X_WL, rig.scenario.safety, p_i, R_i) for p_i, R_i in zip(p, R)])
    speed = np.r_[0.0, np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)]
    events = list(zip(log["events_t"], log["events_kind"], log["events_cause"]))
    detected = next((et for et, kind, cause in events if kind == "fixture" and code_text in cause), math.nan)
    approach = np.r_[0.0, np.diff(values) / np.diff(t)]            # toward the boundary (m/s)
    after = t >= detected if math.isfinite(detected) else np.zeros_like(t, bool)
    still_approaching = np.maximum.accumulate((approach * after)[::-1])[::-1] >= STOP_SPEED
    stopped = float(t[after & ~still_approaching][0]) if (after & ~still_approaching).any() else math.nan
    checks = {
        "moving toward the boundary first": bool(speed[(t > 0.35) & (t < 0.4)].min() > 2e-3),
        "fixture engaged (event)": bool(math.isfinite(detected)),
        "never past the boundary (0.05 mm)": bool(values.max() <= bound(rig.scenario.safety) + 0.05e-3),
        "approach stopped at the boundary while the hand pushes on": bool(math.isfinite(stopped)),
        "RCM error within 0.5 mm": float(np.max(log["rcm_error"])) <= RCM_BOUND,
    }
    return FaultResult(name, description, math.nan, detected, stopped, all(checks.values()), checks)


def _shaft_radius_at_lumen_end(X_WL, safety, p_WF, R_WF):
    R_LW = X_WL.rotation().matrix().T
    p = R_LW @ (p_WF - X_WL.translation())
    x = R_LW @ R_WF[:, 0]
    s = (safety.lumen_length - p[0]) / x[0]          # along the shaft to depth lumen_length
    q = p + s * x
    return float(np.hypot(q[1], q[2]))


def _tip_depth(X_WL, safety, p_WF, R_WF):
    return float((X_WL.rotation().matrix().T @ (p_WF - X_WL.translation()))[0])


def lumen_wall() -> FaultResult:
    return _fixture_row("lumen wall", "the hand pushes the shaft against the laryngoscope wall",
                        [0, 0, 0, 0, 0.05, 0], _shaft_radius_at_lumen_end,
                        lambda sf: sf.lumen_radius - sf.shaft_radius - sf.lumen_clearance, "laryngoscope wall")


def tip_depth() -> FaultResult:
    return _fixture_row("tip depth", "the hand keeps inserting past the deepest allowed depth",
                        [0, 0, 0, -0.08, 0, 0], _tip_depth, lambda sf: sf.tip_depth_range[1], "deepest depth")


def _refused(name, description, argv, expect) -> FaultResult:
    """Bad input found before anything runs: the command refuses (exit 2), names the problem,
    writes no log; nothing was built, so nothing moved."""
    import contextlib
    import io
    import tempfile

    from uadt_drake.cli import main

    with tempfile.TemporaryDirectory() as folder:
        log = os.path.join(folder, "log.npz")
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main([arg.format(folder=folder) for arg in argv(folder)] + ["--log", log])
        checks = {"refused before start (exit 2)": code == 2, "the problem is named": expect in err.getvalue(),
                  "no log written (nothing ran)": not os.path.exists(log)}
    return FaultResult(name, description, math.nan, 0.0, 0.0, all(checks.values()), checks)


def bad_csv() -> FaultResult:
    def argv(folder):
        path = os.path.join(folder, "bad.csv")
        with open(path, "w") as f:
            f.write("t,vx,vy,vz,wx,wy,wz,gripper,pedal\n0,0,0,0,0,0,0,0,0\n0.5,0,0.02,0,0,0,0,0,1\n0.4,0,0,0,0,0,0,0,1\n")
        return ["sim", "--haptic", path]
    return _refused("haptic CSV bad", "time going back in a haptic CSV", argv, "row 4, column 't'")


def bad_scenario() -> FaultResult:
    def argv(folder):
        path = os.path.join(folder, "bad.yaml")
        with open(path, "w") as f:
            f.write("mapping: {alpha_t: 5.0}\n")
        return ["sim", "--scenario", path]
    return _refused("scenario invalid", "a scaling of 5 in a scenario", argv, "mapping.alpha_t")


def _close(teleop):
    if teleop is None:
        return
    from uadt_drake.hardware_run import _closeables

    for system in _closeables(teleop.diagram):
        system.close()


def _build(rig):
    from pydrake.lcm import DrakeLcm

    from uadt_drake.teleop import build_teleop_diagram

    return build_teleop_diagram(rig.scenario, add_extras=rig.add_extras, lcm=DrakeLcm("memq://"))


FAULTS = {
    "haptic_stale": haptic_stale,
    "pedal_stale": pedal_stale,
    "robot_status_stale": robot_status_stale,
    "robot_mode_reflex": robot_mode_reflex,
    "panda_success_rate_low": panda_success_rate_low,
    "controller_overrun": controller_overrun,
    "haptic_nan": haptic_nan,
    "haptic_absurd": haptic_absurd,
    "lcm_malformed": lcm_malformed,
    "epos4_heartbeat": epos4_heartbeat,
    "epos4_fault": epos4_fault,
    "pedal_malformed": pedal_malformed,
    "lumen_wall": lumen_wall,
    "tip_depth": tip_depth,
    "joint_limit": joint_limit,
    "singularity": singularity,
    "bad_csv": bad_csv,
    "bad_scenario": bad_scenario,
}


def run_faults(names=None, out=print) -> list[FaultResult]:
    """Runs the named faults (all by default) and prints the table."""
    results = []
    out(f"{'fault':22s} {'injected':>8s} {'detected at':>11s} {'motion stopped at':>17s}  survived")
    for name in names or FAULTS:
        result = FAULTS[name]()
        results.append(result)
        out(result.row())
        for check, ok in result.checks.items():
            if not ok:
                out(f"    failed: {check}")
    return results
