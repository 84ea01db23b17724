"""Registration of the laryngoscope entrance (`uadt-drake register`), end to end against
`uadt-drake panda-sim-driver` in status_only mode with the arm hand-guided (kGuiding): scripted
touches of the entrance rim with 0.2 mm of noise, a pedal press each, over UDP LCM."""

import subprocess
import sys
import threading
import time
import uuid

import lcm
import numpy as np
import pytest
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve

from uadt_drake.lcmtypes.uadt import lcmt_pedal_state
from uadt_drake.drivers.panda_lcm import zero_velocity_command
from uadt_drake.apps.register import entrance_pose, fit_entrance, register, shaft_in_lumen
from uadt_drake.config import DEFAULT_HARDWARE_LCM_URL, Entrance, LcmPanda, LcmPedals, load_scenario
from uadt_drake.station import TIP_FRAME, make_controller_plant, scene_pose, solve_initial_posture

URL = DEFAULT_HARDWARE_LCM_URL


def rim_points(scenario, n, noise, seed=0):
    """n points on the model's entrance rim (radius safety.lumen_radius), with Gaussian noise."""
    X_WL = scene_pose(scenario.directives, "entrance")
    R = X_WL.rotation().matrix()
    theta = np.linspace(0, 2 * np.pi, n, endpoint=False) + 0.3
    r = scenario.safety.lumen_radius
    points = X_WL.translation() + r * (np.outer(np.cos(theta), R[:, 1]) + np.outer(np.sin(theta), R[:, 2]))
    return points + np.random.default_rng(seed).normal(scale=noise, size=points.shape), X_WL


def touch_posture(plant, q_seed, p_W):
    """Joint positions with the forceps tip at p_W, near q_seed (the hand's choice)."""
    ik = InverseKinematics(plant, with_joint_limits=True)
    ik.AddPositionConstraint(plant.GetFrameByName(TIP_FRAME), np.zeros(3), plant.world_frame(), p_W - 1e-7, p_W + 1e-7)
    ik.prog().AddQuadraticErrorCost(np.eye(7), q_seed, ik.q())
    ik.prog().SetInitialGuess(ik.q(), q_seed)
    result = Solve(ik.prog())
    assert result.is_success()
    return result.GetSolution(ik.q())


def test_fit_of_a_noisy_rim():
    scenario = load_scenario("default")
    points, X_WL = rim_points(scenario, 6, noise=0.2e-3)
    fit = fit_entrance(points, [X_WL.rotation().matrix()[:, 0]])
    assert np.linalg.norm(np.array(fit.center) - X_WL.translation()) < 0.5e-3
    assert abs(fit.radius - scenario.safety.lumen_radius) < 0.5e-3
    assert np.dot(fit.axis, X_WL.rotation().matrix()[:, 0]) > np.cos(0.1)
    assert 0.05 < fit.residual_mm < 0.5
    with pytest.raises(ValueError, match="at least 4"):
        fit_entrance(points[:3])


def test_register_end_to_end_against_the_sim_driver(tmp_path):
    tag = uuid.uuid4().hex[:8]
    command, status, hand, pedals = (f"REG_{name}_{tag}" for name in ("CMD", "STATUS", "HAND", "PEDALS"))
    driver = subprocess.Popen(
        [sys.executable, "-m", "uadt_drake.cli", "panda-sim-driver", "--lcm-url", URL, "--command-channel", command,
         "--status-channel", status, "--control-mode", "status_only", "--hand-channel", hand, "--duration", "120"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    scenario = load_scenario("default")
    scenario.panda = LcmPanda(command_channel=command, status_channel=status)
    scenario.pedals = LcmPedals(channel=pedals)
    text = "haptic: !ZeroHaptic {}\npedals: !LcmPedals {}\npanda: !LcmPanda {}\n"
    lines = []
    codes = []
    worker = threading.Thread(target=lambda: codes.append(register(
        scenario, scenario_text=text, out_path=str(tmp_path / "registered.yaml"), points=6, timeout=90,
        out=lines.append)))
    bus = lcm.LCM(URL)
    statuses = []
    bus.subscribe(status, lambda _, data: statuses.append(data))
    try:
        deadline = time.monotonic() + 60
        while not statuses and time.monotonic() < deadline:
            bus.handle_timeout(20)
        assert statuses, "no status from the driver"
        worker.start()
        plant = make_controller_plant()
        q0 = solve_initial_posture(plant, scene_pose(scenario.directives, "entrance"), scenario)
        points, X_WL = rim_points(scenario, 6, noise=0.2e-3, seed=1)

        def pedal(pressed):
            message = lcmt_pedal_state()
            message.utime, message.pressed, message.connected = int(time.time() * 1e6), pressed, True
            bus.publish(pedals, message.encode())

        def hold(seconds, q=None, pressed=False):
            """The hand holds the arm at q (guiding) and the foot the pedals, for a while."""
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                message = zero_velocity_command(int(time.time() * 1e6))
                if q is not None:
                    message.num_joint_position, message.joint_position = 7, list(q)
                bus.publish(hand, message.encode())
                pedal(pressed)
                bus.handle_timeout(10)

        hold(0.3)
        for p_W in points:
            q = touch_posture(plant, q0, p_W)
            hold(0.3, q)                 # guided to the rim ...
            hold(0.2, q, pressed=True)   # ... a pedal press captures it
            hold(0.1, q)
        worker.join(60)
    finally:
        driver.terminate()
        driver.wait(10)
    assert codes == [0], lines
    registered = load_scenario(str(tmp_path / "registered.yaml"))
    entrance = registered.entrance
    assert np.linalg.norm(np.array(entrance.center) - X_WL.translation()) < 0.5e-3, lines
    assert abs(entrance.radius - scenario.safety.lumen_radius) < 0.5e-3, lines
    assert np.dot(entrance.axis, X_WL.rotation().matrix()[:, 0]) > np.cos(0.1)
    assert 0.05 < entrance.residual_mm < 0.5
    assert any("residual" in line and "mm RMS" in line for line in lines)
    # The fixture and the view take the registered entrance.
    assert entrance_pose(registered).translation() == pytest.approx(entrance.center)


def test_a_touch_without_guiding_is_ignored():
    """Captures only count while kGuiding is seen (here: no status at all, nothing captured)."""
    scenario = load_scenario("default")
    tag = uuid.uuid4().hex[:8]
    scenario.panda = LcmPanda(command_channel=f"C{tag}", status_channel=f"S{tag}")
    scenario.pedals = LcmPedals(channel=f"P{tag}")
    lines = []
    assert register(scenario, scenario_text="", out_path="/nonexistent/x.yaml", points=4, timeout=0.3,
                    out=lines.append) == 2
    assert "kGuiding was never seen" in lines[-1]


def test_run_refuses_when_the_shaft_is_not_in_the_registered_lumen():
    scenario = load_scenario("default")
    plant = make_controller_plant()
    X_WL = scene_pose(scenario.directives, "entrance")
    q0 = solve_initial_posture(plant, X_WL, scenario)
    scenario.entrance = Entrance(center=list(X_WL.translation()), axis=list(X_WL.rotation().matrix()[:, 0]),
                                 radius=0.008, residual_mm=0.2)
    ok, line, rcm_distance = shaft_in_lumen(scenario, q0)
    assert ok, line
    assert rcm_distance == pytest.approx(scenario.mapping.rcm_distance, abs=1e-4)   # the RCM at the entrance
    moved = X_WL.translation() + 0.02 * X_WL.rotation().matrix()[:, 1]              # 20 mm to the side
    scenario.entrance = Entrance(center=list(moved), axis=list(X_WL.rotation().matrix()[:, 0]), radius=0.008)
    ok, line, _ = shaft_in_lumen(scenario, q0)
    assert not ok and "not inside the registered lumen" in line and "20.0 mm from its centre" in line
