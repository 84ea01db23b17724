"""Tests for the haptic CSV loader, the haptic sources and the pedal sources.

CSV column order: t,vx,vy,vz,wx,wy,wz,gripper,pedal (linear first, as a surgeon reads it);
HapticScript.V_in is in Drake's SpatialVelocity order [wx, wy, wz, vx, vy, vz].
"""

import re

import numpy as np
import pytest

from uadt_drake.systems.haptic_source import (
    HAPTIC_CSV_COLUMNS,
    HapticScript,
    HapticScriptError,
    ScriptedHapticSource,
    ZeroHapticSource,
    load_haptic_csv,
    write_haptic_csv,
)
from uadt_drake.systems.pedal_source import ConstantPedalSource, ScriptedPedalSource

HEADER = "t,vx,vy,vz,wx,wy,wz,gripper,pedal"
# Distinct numbers in every cell so that any column mix-up shows.
ROW_A = "0.5,1,2,3,4,5,6,0.25,1"
ROW_B = "1.0,11,12,13,14,15,16,0.75,0"
ROW_C = "2.0,21,22,23,24,25,26,1,1"


def write(tmp_path, *lines, name="session.csv"):
    path = tmp_path / name
    path.write_text("".join(line + "\n" for line in lines))
    return path


def raises_naming(path, row, column):
    """Asserts load_haptic_csv(path) raises HapticScriptError naming file, row and column."""
    with pytest.raises(HapticScriptError) as info:
        load_haptic_csv(path)
    message = str(info.value)
    assert str(path) in message, message
    assert re.search(rf"\brow {row}\b", message), message
    assert f"'{column}'" in message, message
    return message


# ---------------------------------------------------------------- load_haptic_csv, good file
def test_header_constant_is_the_documented_order():
    assert HAPTIC_CSV_COLUMNS == tuple(HEADER.split(","))


def test_load_good_file_maps_columns_to_drake_order(tmp_path):
    script = load_haptic_csv(write(tmp_path, HEADER, ROW_A, ROW_B, ROW_C))
    np.testing.assert_array_equal(script.t, [0.5, 1.0, 2.0])
    # CSV (vx, vy, vz, wx, wy, wz) = (1, 2, 3, 4, 5, 6) -> V_in = [wx, wy, wz, vx, vy, vz].
    np.testing.assert_array_equal(script.V_in, [[4, 5, 6, 1, 2, 3],
                                                [14, 15, 16, 11, 12, 13],
                                                [24, 25, 26, 21, 22, 23]])
    np.testing.assert_array_equal(script.gripper, [0.25, 0.75, 1.0])
    np.testing.assert_array_equal(script.pedal, [1.0, 0.0, 1.0])
    assert script.V_in.shape == (3, 6)


def test_load_accepts_spaces_in_header_and_blank_lines(tmp_path):
    path = write(tmp_path, " t, vx ,vy,vz,wx,wy,wz,gripper, pedal", ROW_A, "", ROW_B)
    script = load_haptic_csv(path)
    np.testing.assert_array_equal(script.t, [0.5, 1.0])


def test_write_then_load_round_trips(tmp_path):
    script = HapticScript(
        t=np.array([0.0, 0.01, 0.5]),
        V_in=np.array([[0.1, 0.2, 0.3, 0.004, 0.005, 0.006],
                       [-0.1, -0.2, -0.3, -0.004, -0.005, -0.006],
                       [0.0, 0.0, 0.7, 0.0, 0.01, 0.0]]),
        gripper=np.array([0.0, 0.5, 1.0]),
        pedal=np.array([0.0, 1.0, 1.0]))
    path = tmp_path / "round_trip.csv"
    write_haptic_csv(path, script)
    loaded = load_haptic_csv(path)
    np.testing.assert_allclose(loaded.t, script.t)
    np.testing.assert_allclose(loaded.V_in, script.V_in)
    np.testing.assert_allclose(loaded.gripper, script.gripper)
    np.testing.assert_array_equal(loaded.pedal, script.pedal)


# ----------------------------------------------------------- load_haptic_csv, malformed files
def test_header_with_other_column_name(tmp_path):
    path = write(tmp_path, "t,vx,vy,vz,wx,wy,wz,jaw,pedal", ROW_A)
    with pytest.raises(HapticScriptError) as info:
        load_haptic_csv(path)
    message = str(info.value)
    assert str(path) in message and re.search(r"\brow 1\b", message) and "jaw" in message


def test_header_in_drake_order_is_rejected(tmp_path):
    # [w; v] order in the file would silently swap rotation and translation.
    path = write(tmp_path, "t,wx,wy,wz,vx,vy,vz,gripper,pedal", ROW_A)
    with pytest.raises(HapticScriptError) as info:
        load_haptic_csv(path)
    assert str(path) in str(info.value) and re.search(r"\brow 1\b", str(info.value))


def test_non_numeric_cell(tmp_path):
    path = write(tmp_path, HEADER, ROW_A, "1.0,11,abc,13,14,15,16,0.75,0")
    raises_naming(path, 3, "vy")


@pytest.mark.parametrize("cell", ["nan", "NaN", "inf", "-inf", "Infinity"])
def test_non_finite_cell(tmp_path, cell):
    path = write(tmp_path, HEADER, ROW_A, ROW_B, f"2.0,21,22,23,24,{cell},26,1,1")
    raises_naming(path, 4, "wy")


def test_time_equal_to_previous(tmp_path):
    path = write(tmp_path, HEADER, ROW_A, "0.5,11,12,13,14,15,16,0.75,0")
    raises_naming(path, 3, "t")


def test_time_decreasing(tmp_path):
    path = write(tmp_path, HEADER, ROW_A, ROW_B, "0.9,21,22,23,24,25,26,1,1")
    raises_naming(path, 4, "t")


def test_negative_time(tmp_path):
    path = write(tmp_path, HEADER, "-0.1,1,2,3,4,5,6,0.25,1")
    raises_naming(path, 2, "t")


@pytest.mark.parametrize("gripper", ["1.5", "-0.1"])
def test_gripper_outside_unit_interval(tmp_path, gripper):
    path = write(tmp_path, HEADER, ROW_A, f"1.0,11,12,13,14,15,16,{gripper},0")
    raises_naming(path, 3, "gripper")


@pytest.mark.parametrize("pedal", ["2", "0.5", "-1"])
def test_pedal_not_zero_or_one(tmp_path, pedal):
    path = write(tmp_path, HEADER, ROW_A, f"1.0,11,12,13,14,15,16,0.75,{pedal}")
    raises_naming(path, 3, "pedal")


def test_row_with_too_few_values(tmp_path):
    # 8 values: the 'pedal' cell is missing. The loader's docstring promises the file, the
    # row and the column of the first problem; the first missing column is 'pedal'.
    path = write(tmp_path, HEADER, ROW_A, "1.0,11,12,13,14,15,16,0.75")
    raises_naming(path, 3, "pedal")


def test_row_with_too_many_values(tmp_path):
    path = write(tmp_path, HEADER, ROW_A, "1.0,11,12,13,14,15,16,0.75,0,7")
    with pytest.raises(HapticScriptError) as info:
        load_haptic_csv(path)
    assert str(path) in str(info.value) and re.search(r"\brow 3\b", str(info.value))


def test_empty_file(tmp_path):
    path = write(tmp_path)
    with pytest.raises(HapticScriptError) as info:
        load_haptic_csv(path)
    message = str(info.value)
    assert str(path) in message and "empty" in message


def test_header_only(tmp_path):
    path = write(tmp_path, HEADER)
    with pytest.raises(HapticScriptError) as info:
        load_haptic_csv(path)
    assert str(path) in str(info.value)


def test_missing_file(tmp_path):
    path = tmp_path / "missing.csv"
    with pytest.raises(HapticScriptError, match=re.escape(str(path))):
        load_haptic_csv(path)


def test_error_is_a_value_error():
    assert issubclass(HapticScriptError, ValueError)


# ------------------------------------------------------------------ zero-order-hold sources
@pytest.fixture
def script(tmp_path):
    return load_haptic_csv(write(tmp_path, HEADER, ROW_A, ROW_B, ROW_C))


def eval_at(system, port_name, time):
    context = system.CreateDefaultContext()
    context.SetTime(time)
    return np.array(system.GetOutputPort(port_name).Eval(context), dtype=float)


# (time, row in force) -- rows at t = 0.5, 1.0, 2.0; None = before the first row.
HOLD_CASES = [(0.0, None), (0.4999, None), (0.5, 0), (0.75, 0), (0.9999, 0), (1.0, 1),
              (1.5, 1), (2.0, 2), (2.5, 2), (100.0, 2)]


@pytest.mark.parametrize("time,row", HOLD_CASES)
def test_scripted_haptic_source_holds_rows(script, time, row):
    source = ScriptedHapticSource(script)
    V_in = eval_at(source, "V_in", time)
    gripper = eval_at(source, "gripper_opening", time)
    if row is None:
        np.testing.assert_array_equal(V_in, np.zeros(6))
        # Before the first row the gripper reads the first row's opening (documented).
        np.testing.assert_array_equal(gripper, [0.25])
    else:
        np.testing.assert_array_equal(V_in, script.V_in[row])
        np.testing.assert_array_equal(gripper, [script.gripper[row]])


def test_scripted_haptic_source_values_in_drake_order(script):
    # Between 1.0 and 2.0 the CSV row is vx..wz = 11..16 -> [14, 15, 16, 11, 12, 13].
    np.testing.assert_array_equal(eval_at(ScriptedHapticSource(script), "V_in", 1.2),
                                  [14, 15, 16, 11, 12, 13])


def test_scripted_haptic_source_follows_context_time(script):
    source = ScriptedHapticSource(script)
    context = source.CreateDefaultContext()
    port = source.GetOutputPort("V_in")
    seen = []
    for time in (0.0, 0.6, 1.1, 3.0, 0.2):
        context.SetTime(time)
        seen.append(np.array(port.Eval(context)))
    np.testing.assert_array_equal(seen, [np.zeros(6), script.V_in[0], script.V_in[1],
                                         script.V_in[2], np.zeros(6)])


def test_scripted_haptic_source_ports(script):
    source = ScriptedHapticSource(script)
    assert source.num_input_ports() == 0
    assert source.GetOutputPort("V_in").size() == 6
    assert source.GetOutputPort("gripper_opening").size() == 1


@pytest.mark.parametrize("time,row", HOLD_CASES)
def test_scripted_pedal_source_holds_rows(script, time, row):
    pedal = eval_at(ScriptedPedalSource(script), "pedal", time)
    expected = 0.0 if row is None else script.pedal[row]
    np.testing.assert_array_equal(pedal, [expected])


def test_scripted_pedal_source_sequence(script):
    # pedal column: 1 at 0.5, 0 at 1.0, 1 at 2.0; 0 before the first row.
    source = ScriptedPedalSource(script)
    values = [eval_at(source, "pedal", t)[0] for t in (0.1, 0.5, 0.99, 1.0, 1.99, 2.0, 50.0)]
    assert values == [0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0]


def test_scripted_pedal_source_zero_before_first_row_even_if_pressed(tmp_path):
    script = load_haptic_csv(write(tmp_path, HEADER, "1.0,0,0,0,0,0,0,0,1"))
    source = ScriptedPedalSource(script)
    assert eval_at(source, "pedal", 0.999)[0] == 0.0
    assert eval_at(source, "pedal", 1.0)[0] == 1.0


@pytest.mark.parametrize("opening", [0.0, 0.3, 1.0])
def test_zero_haptic_source(opening):
    source = ZeroHapticSource(opening)
    for time in (0.0, 5.0):
        np.testing.assert_array_equal(eval_at(source, "V_in", time), np.zeros(6))
        np.testing.assert_array_equal(eval_at(source, "gripper_opening", time), [opening])


def test_zero_haptic_source_default_is_closed():
    np.testing.assert_array_equal(eval_at(ZeroHapticSource(), "gripper_opening", 0.0), [0.0])


@pytest.mark.parametrize("opening", [-0.01, 1.01, float("nan")])
def test_zero_haptic_source_rejects_opening_outside_unit_interval(opening):
    with pytest.raises(ValueError):
        ZeroHapticSource(opening)


@pytest.mark.parametrize("pressed,expected", [(True, 1.0), (False, 0.0)])
def test_constant_pedal_source(pressed, expected):
    source = ConstantPedalSource(pressed)
    for time in (0.0, 3.0):
        np.testing.assert_array_equal(eval_at(source, "pedal", time), [expected])


def test_the_file_is_read_once_while_it_is_unchanged(tmp_path):
    """The command line's check, the haptic source and the pedal source share one reading."""
    path = tmp_path / "s.csv"
    path.write_text(",".join(HAPTIC_CSV_COLUMNS) + "\n0,0,0.01,0,0,0,0,0,1\n")
    first = load_haptic_csv(path)
    assert load_haptic_csv(path) is first
    path.write_text(",".join(HAPTIC_CSV_COLUMNS) + "\n0,0,0.02,0,0,0,0,0,1\n0.5,0,0,0,0,0,0,0,0\n")
    again = load_haptic_csv(path)
    assert again is not first and again.V_in[0, 4] == 0.02 and len(again.t) == 2
