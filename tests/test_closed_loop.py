"""The whole Diagram on the simulated Panda: the behaviour the paper's controller promises.

Each test replays a short scripted Omega.7 session through the pedal gate, the RCM mapper,
the EE twist transform and differential IK into the simulated robot, and checks the forceps'
measured motion (from the plant's joint positions) in the view frame."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from uadt_drake.config import load_scenario
from uadt_drake.session import shaft_roll, simulate
from uadt_drake.teleop import build_teleop_diagram

from conftest import angle_between, view_displacement

ALPHA_T = 0.2           # default scenario
RCM_BOUND = 0.1e-3      # m; the RMS target, used here as a bound on the maximum
PRESS = 0.01            # the pedals close here (a fresh press: they start released)
RAMP = 0.3              # default safety.engage_ramp; a smoothstep ramp loses RAMP/2 of travel


def moving_time(duration):
    """Seconds of full-speed motion equivalent to a command held from PRESS to ``duration``."""
    return duration - PRESS - RAMP / 2


def run(scenario):
    teleop = build_teleop_diagram(scenario)
    return teleop, simulate(teleop).log


def index_at(log, t):
    return int(np.searchsorted(log["t"], t))


def test_pedals_released_nothing_moves(session_scenario):
    # The hand moves, rolls and squeezes, but the pedals are never both pressed.
    scenario = session_scenario([
        dict(t=0.0, vy=0.03, vz=-0.02, wx=0.8, pedal=0),
        dict(t=0.5, vx=-0.03, wz=0.5, pedal=0),
    ], duration=1.0)
    teleop, log = run(scenario)
    assert np.all(log["pedal"] == 0)
    assert np.abs(log["V_in"]).max() > 0.02
    assert np.abs(log["V_EE_cmd"]).max() == 0.0
    assert np.abs(log["v_cmd"]).max() == 0.0
    assert np.abs(log["q"] - teleop.q0).max() < 1e-7
    assert np.linalg.norm(log["p_WF"] - log["p_WF"][0], axis=1).max() < 1e-6


def test_idle_scenario_holds_still():
    teleop, log = run(load_scenario("idle"))
    assert np.linalg.norm(log["p_WF"] - log["p_WF"][0], axis=1).max() < 1e-6


@pytest.mark.parametrize("hand, expected_view_direction", [
    (dict(vy=0.02), [0.0, -1.0, 0.0]),    # hand right -> tip right on the monitor (-y_C)
    (dict(vy=-0.02), [0.0, 1.0, 0.0]),    # hand left  -> tip left
    (dict(vz=0.02), [0.0, 0.0, 1.0]),     # hand up    -> tip up (+z_C)
])
def test_lateral_command_moves_the_tip_that_way_while_the_shaft_pivots_about_the_rcm(
        session_scenario, hand, expected_view_direction):
    duration = 1.0
    scenario = session_scenario([dict(t=0.0), dict(t=PRESS, pedal=1, **hand), dict(t=duration, pedal=1)],
                                duration=duration + 0.3)
    _, log = run(scenario)
    d_C = view_displacement(log, 0, -1)
    expected = ALPHA_T * 0.02 * moving_time(duration) * np.array(expected_view_direction)   # ~3.4 mm
    assert angle_between(d_C, expected) < 0.05
    assert abs(np.linalg.norm(d_C) - np.linalg.norm(expected)) < 0.1 * np.linalg.norm(expected)
    # The shaft turned (a pivot, not a translation) by about the tip travel over the lever...
    lever = 0.13
    turned = angle_between(log["R_WF"][0][:, 0], log["R_WF"][-1][:, 0])
    assert turned == pytest.approx(np.linalg.norm(expected) / lever, rel=0.1)
    # ...about the nominal RCM point: it stays on the shaft line throughout.
    assert np.nanmax(log["rcm_error"]) < RCM_BOUND    # NaN before the RCM latches
    # The shaft slides through the RCM only by the part of the commanded (view-frame) tip
    # velocity that lies along the turning shaft: about travel * turned / 2.
    s0 = np.dot(log["p_W_rcm"] - log["p_WF"][0], log["R_WF"][0][:, 0])
    s1 = np.dot(log["p_W_rcm"] - log["p_WF"][-1], log["R_WF"][-1][:, 0])
    assert abs(s1 - s0) < np.linalg.norm(expected) * turned


def test_insertion_slides_the_shaft_along_itself_through_the_rcm(session_scenario):
    duration = 1.0
    scenario = session_scenario([dict(t=0.0), dict(t=PRESS, vx=-0.02, pedal=1), dict(t=duration, pedal=1)],
                                duration=duration + 0.3)
    _, log = run(scenario)
    shaft = log["R_WF"][0][:, 0]
    d_W = log["p_WF"][-1] - log["p_WF"][0]
    insertion = ALPHA_T * 0.02 * moving_time(duration)   # ~3.4 mm deeper
    assert np.dot(d_W, shaft) == pytest.approx(insertion, rel=0.05)
    assert np.linalg.norm(d_W - np.dot(d_W, shaft) * shaft) < 0.02e-3       # no lateral motion
    assert angle_between(shaft, log["R_WF"][-1][:, 0]) < 1e-4               # no turning
    assert np.nanmax(log["rcm_error"]) < RCM_BOUND    # NaN before the RCM latches
    lever = np.array([np.dot(p - log["p_W_rcm"], R[:, 0]) for p, R in zip(log["p_WF"], log["R_WF"])])
    assert lever[-1] - lever[0] == pytest.approx(insertion, rel=0.05)       # l follows the geometry


def test_roll_turns_the_forceps_about_its_shaft(session_scenario):
    duration = 1.0
    scenario = session_scenario([dict(t=0.0), dict(t=PRESS, wx=0.6, pedal=1), dict(t=duration, pedal=1)],
                                duration=duration + 0.3)
    _, log = run(scenario)
    roll = shaft_roll(log["R_WF"])[-1]
    # alpha_r * (R_C_in w_in) . x_F with R_C_in = RotZ(180 deg) and x_F along the view's x.
    expected = -0.5 * 0.6 * moving_time(duration) * np.dot(log["R_WC"][:, 0], log["R_WF"][0][:, 0])
    assert roll == pytest.approx(expected, rel=0.05)
    assert angle_between(log["R_WF"][0][:, 0], log["R_WF"][-1][:, 0]) < 1e-4
    assert np.linalg.norm(log["p_WF"][-1] - log["p_WF"][0]) < 0.02e-3
    assert np.nanmax(log["rcm_error"]) < RCM_BOUND    # NaN before the RCM latches


def test_gripper_opens_and_closes_the_jaw(session_scenario):
    scenario = session_scenario([dict(t=0.0), dict(t=0.1, gripper=1.0), dict(t=0.6, gripper=0.0)],
                                duration=1.2)
    _, log = run(scenario)
    jaw_open = scenario.gripper.jaw_open
    assert log["jaw"][index_at(log, 0.55)] == pytest.approx(jaw_open, abs=0.01)
    assert log["jaw"][-1] == pytest.approx(0.0, abs=0.01)
    assert np.abs(log["jaw_torque"]).max() <= scenario.gripper.max_motor_torque
    # The jaw follows its set-point (the motor's position loop), it does not jump.
    step = scenario.gripper.max_jaw_speed * max(scenario.gripper.update_period, scenario.log_period)
    assert np.abs(np.diff(log["gripper_cmd"])).max() <= step + 1e-9


@pytest.mark.parametrize("k, decays", [(20.0, True), (0.0, False)])
def test_drift_correction_pulls_the_shaft_back_to_the_rcm(session_scenario, k, decays):
    """Displace the nominal RCM 0.3 mm across the shaft: with k the shaft returns to it."""
    scenario = session_scenario([dict(t=0.0), dict(t=PRESS, pedal=1)], duration=0.5, k=k)
    teleop = build_teleop_diagram(scenario)
    simulator = Simulator(teleop.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.05)   # engaged
    mapper = teleop.controller.rcm_mapper
    mapper_context = mapper.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    p_W_rcm = mapper.nominal_rcm(mapper_context)
    offset = 0.3e-3 * np.cross(mapper.R_WC[:, 0], [0.0, 1.0, 0.0])
    offset *= 0.3e-3 / np.linalg.norm(offset)
    mapper.set_nominal_rcm(mapper_context, p_W_rcm + offset)
    rcm_error = mapper.GetOutputPort("rcm_error")
    assert rcm_error.Eval(mapper_context)[0] == pytest.approx(0.3e-3, rel=0.02)
    simulator.AdvanceTo(0.3)
    error = rcm_error.Eval(mapper.GetMyContextFromRoot(simulator.get_context()))[0]
    if decays:
        assert error < 0.01e-3
    else:
        assert error > 0.25e-3


def test_commands_to_the_arm_respect_the_cartesian_limits_with_margin():
    """Every 1 kHz command of the demo session (engage, pivots, reversals, wall contact,
    release), as the end-effector twist it asks for: within half of Franka's Cartesian
    velocity, acceleration and jerk limits (1.7 m/s, 2.5 rad/s; 13 m/s², 25 rad/s²;
    6500 m/s³, 12500 rad/s³)."""
    from pydrake.multibody.tree import JacobianWrtVariable

    scenario = load_scenario("default")
    scenario.duration = 7.6
    scenario.log_period = 0.001
    teleop, log = run(scenario)
    plant = teleop.controller_plant
    context = plant.CreateDefaultContext()
    frame_E = plant.GetFrameByName("panda_link8")
    V = []
    for q, v in zip(log["q"], log["v_cmd"]):
        plant.SetPositions(context, q)
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E, np.zeros(3),
                                              plant.world_frame(), plant.world_frame())   # V_WE expressed in W
        V.append(J @ v)
    V = np.array(V)
    dt = np.diff(log["t"])[:, None]
    A = np.diff(V, axis=0) / dt
    Jk = np.diff(A, axis=0) / dt[1:]
    norm = lambda X, part: np.linalg.norm(X[:, :3] if part == "w" else X[:, 3:], axis=1).max()
    assert norm(V, "v") <= 0.5 * 1.7 and norm(V, "w") <= 0.5 * 2.5
    assert norm(A, "v") <= 0.5 * 13.0 and norm(A, "w") <= 0.5 * 25.0
    assert norm(Jk, "v") <= 0.5 * 6500.0 and norm(Jk, "w") <= 0.5 * 12500.0


# The kinematic arm against the dynamic one on the default session's first 4 s (engage at
# 1 s, the whole of its 5.2 mm tip travel): the dynamic arm lags its joint reference by its
# PD tracking error, the kinematic one has none. Measured: 0.017 mm at most over these 4 s
# (0.035 mm over all 12 s), against 5.2 mm of travel and 30 mm of path; the bound is three
# times that, half the RCM bound.
KINEMATIC_PATH_BOUND = 0.05e-3   # m
KINEMATIC_COMPARED = 4.0         # s


def test_the_kinematic_arm_keeps_the_rcm_and_follows_the_dynamic_arm_s_path():
    from uadt_drake.config import KinematicPanda

    scenario = load_scenario("default")
    scenario.panda = KinematicPanda()
    teleop, kinematic = run(scenario)
    assert type(teleop.station.diagram.GetSubsystemByName("panda.joint_state")).__name__ == "ZeroOrderHold"
    assert np.nanmax(kinematic["rcm_error"]) < RCM_BOUND    # the whole default session
    dynamic_scenario = load_scenario("default")
    dynamic_scenario.duration = KINEMATIC_COMPARED
    _, dynamic = run(dynamic_scenario)
    n = len(dynamic["t"])
    np.testing.assert_array_equal(kinematic["t"][:n], dynamic["t"])
    travel = np.linalg.norm(dynamic["p_WF"] - dynamic["p_WF"][0], axis=1).max()
    assert travel > 5e-3                                    # the comparison covers the motion
    apart = np.linalg.norm(kinematic["p_WF"][:n] - dynamic["p_WF"], axis=1)
    assert apart.max() < KINEMATIC_PATH_BOUND
