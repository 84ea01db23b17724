"""What the console page posts and how it reads: checked fields, directions on the monitor,
both pedals, the gamepad's standard layout."""

import numpy as np
import pytest

from uadt_drake.console.protocol import (KEY_BINDINGS, STICK_DEADZONE, ConsoleInput, ConsoleInputError,
                                         parse_console_input)

RIGHT_C, UP_C, ADVANCE_C = np.array([0, -1, 0]), np.array([0, 0, 1]), np.array([1, 0, 0])


def keys(*codes):
    return parse_console_input({"keys": list(codes), "hold": False, "gamepad": None})


@pytest.mark.parametrize("code, direction", [
    ("ArrowRight", RIGHT_C), ("KeyL", RIGHT_C), ("ArrowLeft", -RIGHT_C), ("ArrowUp", UP_C),
    ("ArrowDown", -UP_C), ("KeyO", ADVANCE_C), ("KeyU", -ADVANCE_C)])
def test_a_motion_key_names_a_direction_on_the_monitor(code, direction):
    v, roll, grip = keys(code).view_command()
    np.testing.assert_allclose(v, direction)
    assert roll == 0 and grip == 0


def test_keys_combine_and_never_exceed_one_key_of_speed():
    v, _, _ = keys("ArrowRight", "ArrowUp", "KeyO").view_command()
    np.testing.assert_allclose(v, (RIGHT_C + UP_C + ADVANCE_C) / np.sqrt(3))
    v, _, _ = keys("ArrowRight", "ArrowLeft").view_command()
    np.testing.assert_allclose(v, 0)


def test_roll_and_jaw_keys():
    assert keys("KeyM").view_command()[1] == 1 and keys("KeyN").view_command()[1] == -1
    assert keys("Period").view_command()[2] == 1 and keys("Comma").view_command()[2] == -1


def test_both_pedals_are_needed_and_each_control_plays_them():
    assert keys("KeyZ").pedals() == (True, False)
    assert keys("KeyX").pedals() == (False, True)
    assert keys("KeyZ", "KeyX").pedals() == (True, True)
    assert parse_console_input({"keys": [], "hold": True}).pedals() == (True, True)
    lb_only = parse_console_input({"keys": [], "gamepad": {"axes": [], "buttons": [0, 0, 0, 0, 1, 0]}})
    assert lb_only.pedals() == (True, False)
    both = parse_console_input({"keys": [], "gamepad": {"axes": [], "buttons": [0, 0, 0, 0, 1, 1]}})
    assert both.pedals() == (True, True)


def test_gamepad_sticks_follow_the_standard_layout_with_a_deadzone():
    pad = ConsoleInput(axes=(1.0, -1.0, 0.0, -1.0))  # left stick right and up, right stick up
    v, roll, _ = pad.view_command()
    np.testing.assert_allclose(v, (RIGHT_C + UP_C + ADVANCE_C) / np.sqrt(3))
    assert ConsoleInput(axes=(STICK_DEADZONE * 0.9, 0, 0, 0)).view_command()[0].tolist() == [0, 0, 0]
    half = ConsoleInput(axes=(0, 0, (1 + STICK_DEADZONE) / 2, 0)).view_command()[1]
    assert half == pytest.approx(0.5)
    triggers = ConsoleInput(buttons=(0, 0, 0, 0, 0, 0, 0.0, 0.6)).view_command()[2]
    assert triggers == pytest.approx(-0.6)  # the right trigger squeezes the jaw closed


def test_unbound_keys_do_nothing():
    assert keys("KeyQ", "F5").view_command()[0].tolist() == [0, 0, 0]
    assert keys("KeyQ").pedals() == (False, False)
    assert {"KeyZ", "KeyX", "ArrowRight"} <= set(KEY_BINDINGS)


@pytest.mark.parametrize("payload, field", [
    ([], "JSON object"),
    ({"keys": "ArrowRight"}, "'keys'"),
    ({"keys": [1]}, "'keys'"),
    ({"keys": ["x" * 41]}, "'keys'"),
    ({"keys": ["KeyA"] * 33}, "'keys'"),
    ({"hold": 1}, "'hold'"),
    ({"hold": "true"}, "'hold'"),
    ({"gamepad": {"axes": [2.0]}}, "'gamepad.axes'"),
    ({"gamepad": {"axes": [float("nan")]}}, "'gamepad.axes'"),
    ({"gamepad": {"buttons": [-0.1]}}, "'gamepad.buttons'"),
    ({"gamepad": {"buttons": [True]}}, "'gamepad.buttons'"),
    ({"gamepad": {"axes": [], "rumble": 1}}, "'gamepad'"),
    ({"keys": [], "speed": 5}, "unknown field"),
    ({"seq": -1}, "'seq'"),
    ({"seq": 1.5}, "'seq'"),
    ({"page": 7}, "'page'"),
])
def test_a_malformed_post_names_its_field(payload, field):
    with pytest.raises(ConsoleInputError, match=field):
        parse_console_input(payload)
