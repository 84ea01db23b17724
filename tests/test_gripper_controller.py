"""Tests for GripperController: gripper opening 0..1 -> rate-limited jaw set-point."""

import numpy as np
import pytest

from uadt_drake.config import Gripper
from uadt_drake.systems.gripper_controller import MAX_MOTOR_TORQUE, GripperController

PERIOD = 0.01
JAW_CLOSED, JAW_OPEN = -0.1, 0.5          # rad; range 0.6
FAST = 1000.0                              # rad/s: 10 rad per step, any target in one step


def make(max_jaw_speed=FAST, initial_opening=0.0, **kwargs):
    return GripperController(Gripper(update_period=PERIOD, jaw_closed=JAW_CLOSED, jaw_open=JAW_OPEN,
                                     max_jaw_speed=max_jaw_speed, **kwargs), initial_opening=initial_opening)


class Stepper:
    def __init__(self, controller):
        self.controller = controller
        self.context = controller.CreateDefaultContext()
        self.port = controller.GetInputPort("gripper_opening")

    def setpoint(self):
        return self.controller.GetOutputPort("jaw_position_desired").Eval(self.context)[0]

    def step(self, opening, n=1):
        self.port.FixValue(self.context, np.array([opening], float))
        for _ in range(n):
            result = self.controller.EvalUniquePeriodicDiscreteUpdate(self.context)
            self.context.SetDiscreteState(result)
        return self.setpoint()


def test_ports_and_initial_setpoint():
    controller = make()
    assert controller.GetInputPort("gripper_opening").size() == 1
    assert controller.GetOutputPort("jaw_position_desired").size() == 1
    assert Stepper(controller).setpoint() == pytest.approx(JAW_CLOSED)
    # initial_opening = 1 starts open: -0.1 + 1 * 0.6 = 0.5.
    assert Stepper(make(initial_opening=1.0)).setpoint() == pytest.approx(JAW_OPEN)


@pytest.mark.parametrize("opening,expected", [
    (0.0, JAW_CLOSED),           # closed
    (0.5, 0.2),                  # -0.1 + 0.5 * 0.6 = 0.2
    (1.0, JAW_OPEN),             # open
    (0.25, 0.05),                # -0.1 + 0.25 * 0.6 = 0.05
    (-0.3, JAW_CLOSED),          # clipped to 0
    (1.7, JAW_OPEN),             # clipped to 1
])
def test_opening_maps_to_jaw_range(opening, expected):
    stepper = Stepper(make(initial_opening=0.5))
    assert stepper.step(opening) == pytest.approx(expected, abs=1e-15)
    assert make().jaw_target(opening) == pytest.approx(expected, abs=1e-15)


def test_setpoint_stays_inside_the_jaw_range():
    stepper = Stepper(make())
    for opening in (5.0, -5.0, 1e9, -1e9, 0.3):
        assert JAW_CLOSED <= stepper.step(opening) <= JAW_OPEN


def test_rate_limit_and_convergence():
    speed = 2.0                                   # rad/s -> 0.02 rad per 0.01 s step
    stepper = Stepper(make(max_jaw_speed=speed))
    max_step = speed * PERIOD
    previous = stepper.setpoint()
    trajectory = []
    for _ in range(40):                           # 0.6 rad needs 30 steps
        q = stepper.step(1.0)
        assert abs(q - previous) <= max_step + 1e-12
        trajectory.append(q)
        previous = q
    # It moves at the limit while far away: after 10 steps, -0.1 + 10 * 0.02 = 0.1.
    assert trajectory[9] == pytest.approx(0.1, abs=1e-12)
    # It reaches the target exactly and stays (no overshoot).
    assert trajectory[29] == pytest.approx(JAW_OPEN, abs=1e-12)
    assert all(q == pytest.approx(JAW_OPEN, abs=1e-12) for q in trajectory[29:])
    assert max(trajectory) <= JAW_OPEN + 1e-12


def test_rate_limit_closing():
    speed = 3.0                                   # 0.03 rad per step
    stepper = Stepper(make(max_jaw_speed=speed, initial_opening=1.0))
    q1 = stepper.step(0.0)
    assert q1 == pytest.approx(JAW_OPEN - 0.03, abs=1e-12)
    q = stepper.step(0.0, n=30)
    assert q == pytest.approx(JAW_CLOSED, abs=1e-12)


def test_small_move_inside_one_step_lands_on_target():
    stepper = Stepper(make(max_jaw_speed=2.0, initial_opening=0.5))   # at 0.2
    # target 0.5 + 0.01 -> -0.1 + 0.51 * 0.6 = 0.206: a 0.006 move < 0.02 limit.
    assert stepper.step(0.51) == pytest.approx(0.206, abs=1e-12)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_opening_holds_the_last_setpoint(bad):
    stepper = Stepper(make(max_jaw_speed=2.0))
    held = stepper.step(1.0, n=5)                 # -0.1 + 5 * 0.02 = 0.0
    assert held == pytest.approx(0.0, abs=1e-12)
    assert stepper.step(bad, n=3) == held
    # And it resumes from there once the signal is back.
    assert stepper.step(1.0) == pytest.approx(0.02, abs=1e-12)


def test_motor_torque_limit_of_the_paper():
    assert MAX_MOTOR_TORQUE == 0.5
    assert make(max_motor_torque=0.5).max_motor_torque == 0.5
    assert make(max_motor_torque=0.2).max_motor_torque == 0.2


@pytest.mark.parametrize("kwargs", [
    dict(max_motor_torque=0.51),
    dict(max_motor_torque=1.0),
    dict(max_motor_torque=0.0),
    dict(max_motor_torque=-0.1),
    dict(max_jaw_speed=0.0),
    dict(max_jaw_speed=-1.0),
    dict(max_jaw_speed=float("nan")),
])
def test_constructor_rejects_bad_limits(kwargs):
    with pytest.raises(ValueError):
        make(**kwargs)


@pytest.mark.parametrize("closed,open_", [(0.5, 0.5), (0.6, 0.5)])
def test_constructor_rejects_empty_jaw_range(closed, open_):
    with pytest.raises(ValueError):
        GripperController(Gripper(update_period=PERIOD, jaw_closed=closed, jaw_open=open_, max_jaw_speed=1.0))
