"""The haptic feedback: the mapping back through eq. 1, the spring-damper, the passivity
controller, the surgeon side's rendering, and the closed loop over LCM with delay."""

import math
import time

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from uadt_drake.config import Feedback, Mapping, Omega7, Scenario, ScriptedPedals
from uadt_drake.drivers.haptic_link import FeedbackLink, feedback_message_problem
from uadt_drake.lcmtypes.uadt import lcmt_haptic_feedback, lcmt_haptic_state
from uadt_drake.maths.passivity import PassivityController
from uadt_drake.standins.omega_sim import MOTOR_SATURATED, SimulatedOmega7
from uadt_drake.surgeon_side import SurgeonBridge, run_surgeon_bridge
from uadt_drake.systems.cartesian_velocity_controller import CARTESIAN_SPEED, SMOOTHING
from uadt_drake.systems.haptic_feedback import (FeedbackParams, HapticFeedback, feedback_force, next_excess,
                                                removed_hand_velocity)
from uadt_drake.systems.rcm_mapper import map_twist

R_C_in = RotationMatrix(RollPitchYaw(0.0, 0.0, math.pi))   # the default mapping: yaw 180 deg


def params(**kw):
    values = dict(alpha_t=0.2, R_in_C=R_C_in.matrix().T, stiffness=300.0, damping=5.0, max_force=3.0, period=0.001)
    values.update(kw)
    return FeedbackParams(**values)


# --------------------------------------------------------------------------- eq. 1, inverted
def test_removed_insertion_maps_back_to_the_hand_push():
    # 2 mm/s of insertion (C's x) removed; R_C_in^T (0.002, 0, 0) = (-0.002, 0, 0); / a_t 0.2.
    dv = removed_hand_velocity([0, 0, 0, 0.002, 0, 0], np.zeros(6), [0.13, 0, 0], params())
    np.testing.assert_allclose(dv, [-0.01, 0, 0], atol=1e-15)


def test_a_rotation_assigned_later_is_the_one_the_feedback_uses():
    """``R_in_C`` is one value: assigning it changes what the per-tick path reads (its rows)."""
    changed = params()
    changed.R_in_C = np.eye(3)
    dv = removed_hand_velocity([0, 0, 0, 0.002, 0, 0], np.zeros(6), [0.13, 0, 0], changed)
    np.testing.assert_allclose(dv, [0.01, 0, 0], atol=1e-15)            # R = I: no yaw 180 deg
    np.testing.assert_array_equal(changed.R_in_C, np.eye(3))


def test_removed_pivot_maps_back_to_the_hand_lateral_motion():
    # A pivot w_C = (0, 0, 0.1) rad/s about C with the tip 0.13 m ahead moves the tip at
    # w x p = (0, 0.013, 0) m/s (image left); R_C_in^T gives (0, -0.013, 0); / 0.2 = -0.065.
    dv = removed_hand_velocity([0, 0, 0.1, 0, 0, 0], np.zeros(6), [0.13, 0, 0], params())
    np.testing.assert_allclose(dv, [0, -0.065, 0], atol=1e-15)


def test_mapping_back_inverts_the_rcm_mapper_for_random_frames():
    rng = np.random.default_rng(3)
    for _ in range(50):
        R_C_in_i = RotationMatrix(RollPitchYaw(*rng.uniform(-np.pi, np.pi, 3)))
        R_CF = RotationMatrix(RollPitchYaw(*rng.uniform(-np.pi, np.pi, 3))).matrix()
        lever, alpha_t = rng.uniform(0.02, 0.2), rng.uniform(0.05, 1.0)
        v_in = rng.uniform(-0.05, 0.05, 3)
        V_cmd = map_twist(np.concatenate([np.zeros(3), v_in]), R_CF, lever, np.zeros(3), alpha_t, 0.5,
                          R_C_in_i.matrix(), 0.0)
        p_CF_C = R_CF[:, 0] * lever                   # the tip, a lever ahead of C along the shaft
        dv = removed_hand_velocity(V_cmd, np.zeros(6), p_CF_C,
                                   params(alpha_t=alpha_t, R_in_C=R_C_in_i.matrix().T))
        np.testing.assert_allclose(dv, v_in, atol=1e-12)


# --------------------------------------------------------------------------- the spring-damper
def test_spring_grows_when_pushing_unloads_when_moving_back_and_is_capped():
    p = params(period=0.01)
    e = next_excess(np.zeros(3), [-0.01, 0, 0], np.array([-0.01, 0, 0]), p)
    np.testing.assert_allclose(e, [-1e-4, 0, 0])                        # 10 ms at 1 cm/s
    np.testing.assert_allclose(feedback_force(e, [-0.01, 0, 0], p), [0.03 + 0.05, 0, 0])  # K e + B dv, back
    e2 = next_excess(e, None, np.array([0.004, 0.002, 0]), p)           # moving back 4 mm/s
    np.testing.assert_allclose(e2, [-0.6e-4, 0, 0])
    assert not next_excess(e2, None, np.array([0.1, 0, 0]), p).any()    # past where it began: unloaded
    big = next_excess(np.zeros(3), [-10.0, 0, 0], np.zeros(3), p)
    assert np.linalg.norm(big) == pytest.approx(3.0 / 300.0)            # K |e| <= f_max
    assert np.linalg.norm(feedback_force(big, [-10.0, 0, 0], p)) == pytest.approx(3.0)


def _feedback_context(system, *, enabled=1.0, V_cmd=np.zeros(6), V_adm=np.zeros(6), jaw_torque=None,
                      alpha=None, limit=None):
    context = system.CreateDefaultContext()
    system.GetInputPort("V_in").FixValue(context, np.zeros(6))
    system.GetInputPort("enabled").FixValue(context, [enabled])
    system.GetInputPort("V_WC_C").FixValue(context, V_cmd)
    system.GetInputPort("V_WC_C_admissible").FixValue(context, V_adm)
    system.GetInputPort("X_WC").FixValue(context, AbstractValue.Make(RigidTransform()))
    system.GetInputPort("X_WF").FixValue(context, AbstractValue.Make(RigidTransform([0.13, 0, 0])))
    if jaw_torque is not None:
        system.GetInputPort("jaw_torque").FixValue(context, [jaw_torque])
    if alpha is not None:
        system.GetInputPort("twist_scaling").FixValue(context, [alpha])
        system.GetInputPort("ik_limit").FixValue(context, [limit])
    return context


def _system(**kw):
    values = dict(stiffness=300.0, damping=5.0, max_force=3.0, gripper_force_per_torque=4.0, max_gripper_force=2.0)
    values.update(kw)
    # The default Mapping's R_C_in is R_C_in above (yaw 180 deg).
    return HapticFeedback(Feedback(**values), Mapping(alpha_t=0.2), period=0.001)


def test_feedback_system_pushes_back_against_a_blocked_insertion():
    system = _system()
    blocked = np.array([0, 0, 0, 0.002, 0, 0])            # insertion, all removed by the fixture
    context = _feedback_context(system, V_cmd=blocked)
    f = system.GetOutputPort("f_in").Eval(context)
    np.testing.assert_allclose(f, [0.05, 0, 0], atol=1e-15)         # -B dv_in = -5 (-0.01): back toward the surgeon
    for _ in range(100):                                  # 0.1 s pushing: e = -1 mm
        context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context).value())
    np.testing.assert_allclose(system.GetOutputPort("excess_in").Eval(context), [-1e-3, 0, 0], atol=1e-15)
    np.testing.assert_allclose(system.GetOutputPort("f_in").Eval(context), [0.3 + 0.05, 0, 0], atol=1e-12)
    # Nothing removed: the spring holds (no force from the damper); pedals released: all zero.
    system.GetInputPort("V_WC_C_admissible").FixValue(context, blocked)
    np.testing.assert_allclose(system.GetOutputPort("f_in").Eval(context), [0.3, 0, 0], atol=1e-12)
    system.GetInputPort("enabled").FixValue(context, [0.0])
    assert not system.GetOutputPort("f_in").Eval(context).any()
    context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context).value())
    assert not system.GetOutputPort("excess_in").Eval(context).any()


def test_feedback_system_holds_the_tool_while_the_hand_comes_back_out_of_the_wall():
    system = _system()
    blocked = np.array([0, 0, 0, 0.002, 0, 0])
    context = _feedback_context(system, V_cmd=blocked)
    for _ in range(100):
        context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context).value())
    # The hand comes back at 5 mm/s (+x in {in}: withdrawal); the command, admissible, would
    # withdraw the tool at a_t 5 mm/s = 1 mm/s (C's -x). While e_in = -1 mm it is held.
    back = np.array([0, 0, 0, -0.001, 0, 0])
    system.GetInputPort("V_in").FixValue(context, [0, 0, 0, 0.005, 0, 0])
    system.GetInputPort("V_WC_C").FixValue(context, back)
    system.GetInputPort("V_WC_C_admissible").FixValue(context, back)
    np.testing.assert_allclose(system.GetOutputPort("V_WC_C_held").Eval(context), np.zeros(6), atol=1e-15)
    for _ in range(200):                                  # 0.2 s at 5 mm/s: out after 0.2 s ... and on
        context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context).value())
    assert not system.GetOutputPort("excess_in").Eval(context).any()
    np.testing.assert_array_equal(system.GetOutputPort("V_WC_C_held").Eval(context), back)
    # Lateral motion while in the wall passes: only the motion back along e is held.
    context = _feedback_context(system, V_cmd=blocked)
    context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context).value())
    side = np.array([0, 0, 0.1, 0, 0, 0])                 # a pivot: image-left tip motion
    system.GetInputPort("V_in").FixValue(context, [0, 0, 0, 0, -0.065, 0])
    system.GetInputPort("V_WC_C_admissible").FixValue(context, side)
    np.testing.assert_allclose(system.GetOutputPort("V_WC_C_held").Eval(context), side, atol=1e-15)


def test_feedback_system_caps_the_force_and_counts_only_felt_ik_limits():
    system = _system()
    V = np.array([0, 0, 0, 0.5, 0, 0])
    context = _feedback_context(system, V_cmd=V, V_adm=V, alpha=0.5, limit=CARTESIAN_SPEED)
    # Half of 0.5 m/s of insertion removed by the speed limit: dv_in = -1.25 m/s; B dv = 6.25 N -> 3 N.
    np.testing.assert_allclose(system.GetOutputPort("f_in").Eval(context), [3.0, 0, 0], atol=1e-12)
    context = _feedback_context(system, V_cmd=V, V_adm=V, alpha=0.5, limit=SMOOTHING)
    assert not system.GetOutputPort("f_in").Eval(context).any()     # routine smoothing: not felt


def test_jaw_torque_becomes_a_capped_gripper_force():
    system = _system()
    for torque, force in ((-0.25, 1.0), (-0.5, 2.0), (-0.6, 2.0), (0.1, -0.4), (0.0, 0.0)):
        context = _feedback_context(system, jaw_torque=torque)
        assert system.GetOutputPort("gripper_force").Eval(context)[0] == pytest.approx(force)
    assert system.GetOutputPort("gripper_force").Eval(_feedback_context(system))[0] == 0.0   # unconnected


def test_feedback_rejects_bad_parameters():
    with pytest.raises(ValueError, match="max_force must be > 0"):
        _system(max_force=0.0)
    with pytest.raises(ValueError, match="stiffness must be >= 0"):
        _system(stiffness=-1.0)


# --------------------------------------------------------------------------- passivity
def test_passivity_controller_dissipates_exactly_the_missing_energy():
    pc = PassivityController(period=0.001)
    # A force along the motion injects energy: E_obs = 0 - 0.001 * (1 * 0.1) = -1e-4 J.
    step = pc.step([1.0, 0, 0], [0.1, 0, 0])
    assert step.alpha == pytest.approx(1e-4 / (0.001 * 0.01))             # 10 N s/m
    np.testing.assert_allclose(step.force, [0.0, 0, 0], atol=1e-12)        # 1 - 10 * 0.1
    assert step.energy == pytest.approx(0.0, abs=1e-15)
    observer = PassivityController(period=0.001, enabled=False)
    assert observer.step([1.0, 0, 0], [0.1, 0, 0]).energy == pytest.approx(-1e-4)
    # A force against the motion is absorbed: E grows, nothing is changed.
    step = pc.step([-1.0, 0, 0], [0.1, 0, 0])
    assert step.alpha == 0.0 and step.energy == pytest.approx(1e-4)


def _delayed_wall(delay_steps, passivity):
    """A 0.3 kg handle held by a 150 N/m, 5 N s/m hand against a 1500 N/m wall whose force
    arrives ``delay_steps`` ms late: active without the PC."""
    pc = PassivityController(period=0.001, enabled=passivity)
    x, v = -0.002, 0.0
    forces = [0.0] * (delay_steps + 1)
    energy, xs = [], []
    for _ in range(3000):
        forces.append(-1500.0 * max(x, 0.0))
        f = pc.step([forces[-1 - delay_steps], 0, 0], [v, 0, 0]).force[0]
        v += 0.001 * (150.0 * (0.005 - x) - 5.0 * v + f) / 0.3
        x += 0.001 * v
        energy.append(pc.energy)
        xs.append(x)
    return np.array(energy), np.array(xs)


def test_passivity_controller_keeps_a_delayed_wall_passive():
    energy, x = _delayed_wall(40, passivity=False)
    assert energy.min() < -0.01                         # the delayed wall makes energy
    assert np.ptp(x[-500:]) > 2e-3                      # and keeps the handle bouncing
    energy, x = _delayed_wall(40, passivity=True)
    assert energy.min() > -2e-3                         # what the damping and force caps leave
    assert np.ptp(x[-500:]) < 0.2e-3


# --------------------------------------------------------------------------- surgeon side
def _message(force=(0.5, 0, 0), gripper=0.0, engaged=True, source_id=0):
    message = lcmt_haptic_feedback()
    message.utime, message.force, message.gripper_force, message.engaged = 1, list(force), gripper, engaged
    message.source_id = source_id
    return message.encode()


def test_feedback_from_a_second_source_renders_no_force():
    from uadt_drake.drivers.haptic_link import FeedbackMessageSender, STALE_AFTER

    assert FeedbackMessageSender().source_id != FeedbackMessageSender().source_id   # one per run
    link = FeedbackLink(None, passivity=PassivityController(enabled=False))
    still = np.zeros(3)
    link.on_message(_message(source_id=5), 1.0)
    assert link.bound == 5 and link.render(1.0, still, True)[0][0] == 0.5
    link.on_message(_message(force=(3.0, 0, 0), source_id=6), 1.01)
    link.on_message(_message(source_id=5), 1.02)
    f, _, why = link.render(1.02, still, True)
    assert why == "a second feedback source" and not f.any() and link.refused == 1
    link.on_message(_message(source_id=5), 1.02 + STALE_AFTER)
    f, _, why = link.render(1.02 + STALE_AFTER, still, True)
    assert why == "" and f[0] == 0.5


def test_feedback_link_zeroes_when_stale_released_disengaged_or_bad():
    link = FeedbackLink(None, passivity=PassivityController(enabled=False))
    still = np.zeros(3)
    assert link.render(0.0, still, True)[2] == "no feedback"
    link.on_message(_message(), 1.0)
    f, fg, why = link.render(1.049, still, True)
    assert why == "" and f[0] == 0.5
    assert link.render(1.0501, still, True)[2] == "stale feedback"       # 50 ms after its arrival
    assert link.render(1.01, still, False)[2] == "pedals released"
    link.on_message(_message(engaged=False), 2.0)
    assert link.render(2.0, still, True)[2] == "patient side not engaged"
    for bad in (_message(force=(float("nan"), 0, 0)), _message(force=(3.5, 0, 0)), _message(gripper=2.5), b"\x00\x01"):
        link.on_message(_message(), 3.0)
        link.on_message(bad, 3.0)
        f, fg, why = link.render(3.0, still, True)
        assert why == "no feedback" and not f.any()
    assert link.rejected == 4
    assert feedback_message_problem(lcmt_haptic_feedback.decode(_message(force=(3.5, 0, 0)))).startswith("|force|")


def test_simulated_omega_renders_forces_only_when_enabled_and_saturates():
    dhd = SimulatedOmega7()
    assert dhd.setForceAndTorqueAndGripperForce([1, 0, 0], [0, 0, 0], 0.0) == -1     # not open
    dhd.open()
    assert dhd.setForceAndTorqueAndGripperForce([1.0, 0, 0], [0, 0, 0], 0.0) == 0
    assert not dhd.applied_force().any()                                            # force mode off
    dhd.enableForce(True)
    assert dhd.setForceAndTorqueAndGripperForce([20.0, 0, 0], [0, 0, 0], 9.0) == MOTOR_SATURATED
    assert dhd.applied_force()[0] == 12.0 and dhd.gripper_force == 8.0
    with pytest.raises(IndexError):
        dhd.setForceAndTorqueAndGripperForce([1.0, 0], [0, 0, 0], 0.0)
    with pytest.raises(TypeError, match="not a C double"):
        dhd.setForceAndTorqueAndGripperForce(["1", 0, 0], [0, 0, 0], 0.0)


def test_bridge_renders_the_feedback_and_zeroes_it_on_stale_release_and_stop(tmp_path):
    """The bridge's Diagram on the Omega.7's SDK stand-in, the pedals a script: pressed, released
    from 75 to 85 ms, pressed again."""
    dhd = SimulatedOmega7()
    link = FeedbackLink(None, passivity=PassivityController(enabled=False))
    pedals = tmp_path / "pedals.csv"
    pedals.write_text("t,vx,vy,vz,wx,wy,wz,gripper,pedal\n0,0,0,0,0,0,0,0,1\n0.075,0,0,0,0,0,0,0,0\n"
                      "0.085,0,0,0,0,0,0,0,1\n")

    class Nowhere:
        def publish(self, channel, data):
            pass
    scenario = Scenario(haptic=Omega7(), pedals=ScriptedPedals(file=str(pedals)))
    bridge = SurgeonBridge(scenario, lc=Nowhere(), feedback=link, libraries={"forcedimension": (dhd, None)})
    link.on_message(_message(force=(0.5, -0.2, 0), gripper=1.0), 0.0)
    bridge.tick(0.01)
    np.testing.assert_allclose(dhd.applied_force(), [0.5, -0.2, 0])
    assert dhd.gripper_force == 1.0
    bridge.tick(0.051)                                       # 51 ms since the message arrived
    assert not dhd.applied_force().any() and dhd.gripper_force == 0.0
    link.on_message(_message(), 0.06)
    bridge.tick(0.07)
    assert dhd.applied_force()[0] == 0.5
    bridge.tick(0.08)                                        # released
    assert not dhd.applied_force().any()
    link.on_message(_message(), 0.09)
    bridge.tick(0.09)
    assert dhd.applied_force()[0] == 0.5
    bridge.stop()
    assert not dhd.force.any() and not dhd.force_enabled and not dhd.is_open


def test_bridge_zeroes_the_force_when_it_fails(tmp_path):
    class FailingOmega(SimulatedOmega7):
        reads = 0

        def getButtonMask(self, ID=-1):
            FailingOmega.reads += 1
            if FailingOmega.reads > 20:
                raise RuntimeError("USB gone")
            return 0

    dhd = FailingOmega()
    dhd.force = np.array([1.0, 0, 0])           # as if a force had been rendered before the failure
    dhd.force_enabled = True

    class Recording:
        def __init__(self):
            self.sent = []

        def publish(self, channel, data):
            self.sent.append((channel, data))

        def subscribe(self, channel, handler):
            return None

        def handle_timeout(self, ms):
            return 0
    lc = Recording()
    with pytest.raises(RuntimeError, match="USB gone"):
        run_surgeon_bridge(lc=lc, haptic="omega", pedals="pressed", rate_hz=1000, duration=5.0, log=None, dhd=dhd)
    assert not dhd.force.any() and not dhd.force_enabled
    last = lcmt_haptic_state.decode(lc.sent[-2][1])
    assert not any(last.twist)


# --------------------------------------------------------------------------- closed loop, delay
@pytest.fixture(scope="module")
def delay_runs():
    from uadt_drake.validation.feedback_delay import run_delay
    return {(delay, passivity): run_delay(delay, passivity=passivity, duration=3.5)
            for delay, passivity in ((0.0, True), (0.02, True), (0.1, True), (0.1, False))}


@pytest.mark.parametrize("delay", [0.0, 0.02, 0.1])
def test_closed_loop_with_delay_decays_with_the_passivity_controller(delay_runs, delay):
    run = delay_runs[(delay, True)]
    assert run.max_force > 0.5                              # the tip met the depth bound and pushed back
    assert run.max_force <= 3.0 + 1e-9
    early, late = run.speed_rms(1.0, 2.0), run.speed_rms(3.0, 3.5)
    assert late < 0.25 * early                              # the oscillation decays
    assert late < 0.005
    assert run.energy.min() > -0.006                        # the observed energy stays bounded
    second_half = run.energy[run.t >= 1.75]
    assert second_half.min() > run.energy[run.t < 1.75].min() - 0.001   # and does not keep falling


def test_closed_loop_without_the_passivity_controller_at_100_ms_shows_why(delay_runs):
    run, controlled = delay_runs[(0.1, False)], delay_runs[(0.1, True)]
    assert run.speed_rms(3.0, 3.5) > 0.5 * run.speed_rms(1.0, 2.0)   # it does not decay
    assert run.position_span(3.0, 3.5) > 2e-3                        # millimetres of bouncing
    energy_at = lambda t: run.energy[np.searchsorted(run.t, t)]
    assert energy_at(3.4) < energy_at(2.0) - 0.005                   # energy keeps being made
    assert run.energy.min() < 3 * controlled.energy.min() - 0.005


# --------------------------------------------------------------------------- browser console
def test_console_shows_the_feedback_as_an_arrow_at_the_tip_and_a_read_out():
    from pydrake.geometry import Meshcat
    from pydrake.systems.analysis import Simulator

    from uadt_drake.console.channel import ConsoleChannel
    from uadt_drake.console.feedback_display import ARROW_SCALE, FeedbackDisplay

    meshcat, channel = Meshcat(), ConsoleChannel()
    R_W_in = np.diag([-1.0, -1.0, 1.0])            # the default mapping with the view frame = W
    display = FeedbackDisplay(meshcat, channel, Feedback(max_force=3.0), R_W_in=R_W_in)
    simulator = Simulator(display)
    context = simulator.get_mutable_context()
    display.GetInputPort("f_in").FixValue(context, [1.5, 0, 0])       # pushes the hand toward the surgeon
    display.GetInputPort("gripper_force").FixValue(context, [0.5])
    display.GetInputPort("X_WF").FixValue(context, AbstractValue.Make(RigidTransform([0.1, 0, 0])))
    simulator.AdvanceTo(0.05)
    status = channel.status()
    assert status["feedback_N"] == pytest.approx(1.5) and status["feedback_max_N"] == 3.0
    np.testing.assert_allclose(status["feedback_W"], [-1, 0, 0])       # out of the patient, in W
    assert status["gripper_force_N"] == 0.5
    assert meshcat.HasPath("console/feedback") and ARROW_SCALE * 1.5 == pytest.approx(0.015)


def test_bridge_renders_feedback_received_over_udp_multicast_lcm():
    """The bridge on its wall clock, its Omega.7 a stand-in; this test plays the patient side
    publishing lcmt_haptic_feedback over UDP multicast on loopback, then stops."""
    import threading
    import uuid

    import lcm

    url = "udpm://239.255.76.67:7667?ttl=0"
    channel = f"F_{uuid.uuid4().hex[:8]}"
    rendered = []

    class RecordingOmega(SimulatedOmega7):
        def setForceAndTorqueAndGripperForce(self, f, t, fg, ID=-1):
            rendered.append((time.monotonic(), float(f[0]), float(fg)))
            return super().setForceAndTorqueAndGripperForce(f, t, fg, ID)

    dhd = RecordingOmega()
    done = []
    bridge = threading.Thread(target=lambda: done.append(run_surgeon_bridge(
        lcm_url=url, haptic="omega", pedals="pressed", rate_hz=500, duration=1.5, log=None,
        haptic_channel=f"H_{channel}", pedal_channel=f"P_{channel}", feedback_channel=channel,
        passivity=False, dhd=dhd)))
    bridge.start()
    patient = lcm.LCM(url)
    deadline = time.monotonic() + 0.6
    while time.monotonic() < deadline:
        patient.publish(channel, _message(force=(0.8, 0, 0), gripper=0.3))
        time.sleep(0.002)
    stopped_publishing = time.monotonic()
    bridge.join(timeout=30)
    assert done, "the bridge did not finish"
    live = [r for r in rendered if r[1] == 0.8]
    assert live and live[0][2] == 0.3                      # the message's force, on the device
    # Stale 50 ms after the last arrival; 0.5 s leaves room for this VM's pauses (up to 0.14 s).
    assert all(r[1] == 0.0 for r in rendered if r[0] > stopped_publishing + 0.5)
    assert not dhd.force.any() and not dhd.force_enabled   # zeroed and disabled at the end


def test_full_diagram_pushes_the_hand_back_at_the_deepest_depth(tmp_path):
    """The teleop Diagram on the simulated Panda with the feedback on and a hand on the handle
    (!HandOnHaptic) that means to insert 22.5 mm (hand) when the tip-depth bound stops it at 20."""
    from pydrake.systems.analysis import Simulator

    from uadt_drake.config import PACKAGE_DIR, scenario_from_yaml
    from uadt_drake.session import tip_poses
    from uadt_drake.station import scene_pose
    from uadt_drake.teleop import build_teleop_diagram

    csv = tmp_path / "push.csv"
    csv.write_text("t,vx,vy,vz,wx,wy,wz,gripper,pedal\n0.0,0,0,0,0,0,0,1,0\n0.05,0,0,0,0,0,0,1,1\n"
                   "0.35,-0.03,0,0,0,0,0,1,1\n1.1,0,0,0,0,0,0,1,1\n")
    scenario = scenario_from_yaml(f"haptic: !HandOnHaptic {{file: {csv}}}\npedals: !ScriptedPedals {{}}\n"
                                  "feedback: {}\nsafety: {tip_depth_range: [0.10, 0.134]}\nduration: 1.6\n",
                                  where="test", base_dir=PACKAGE_DIR)
    teleop = build_teleop_diagram(scenario, log=False)
    simulator = Simulator(teleop.diagram)
    simulator.Initialize()
    feedback = teleop.diagram.GetSubsystemByName("haptic_feedback")
    X_WL = scene_pose(scenario.directives, "entrance")
    forces, depths = [], []
    for k in range(1, 17):
        simulator.AdvanceTo(0.1 * k)
        context = simulator.get_context()
        forces.append(feedback.GetOutputPort("f_in").Eval(feedback.GetMyContextFromRoot(context)).copy())
        q = teleop.station.diagram.GetOutputPort("panda.position_measured").Eval(
            teleop.station.diagram.GetMyContextFromRoot(context))
        p, _ = tip_poses(teleop, q[None])
        depths.append(float((X_WL.inverse().multiply(p[0]))[0]))
    forces = np.array(forces)
    assert not forces[:4].any()                                    # free motion: no force
    assert forces[-1][0] > 0.3 and abs(forces[-1][1:]).max() < 1e-3  # pushed back toward the surgeon
    assert np.linalg.norm(forces, axis=1).max() <= 3.0
    assert max(depths) <= 0.134 + 0.05e-3                          # the tip held at the bound
