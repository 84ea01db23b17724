"""Bad files given to the command line: each stops it (exit 2) with a message that names the
file and, where it applies, the row and column or the line, before anything is built; none
gives a traceback or repeats back a huge value."""

import os

import pytest

from uadt_drake.cli import main
from uadt_drake.config import MAX_YAML_VALUES
from uadt_drake.systems.haptic_source import HAPTIC_CSV_COLUMNS, MAX_LINE_CHARACTERS

HEADER = ",".join(HAPTIC_CSV_COLUMNS) + "\n"


def _alias_bomb(levels=12, fan=10):
    """An alias of ten aliases of ten aliases ...: 10^12 values once expanded."""
    lines = ["  a0: &a0 [" + ",".join(["1"] * fan) + "]"]
    lines += [f"  a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * fan) + "]" for i in range(1, levels)]
    return ".bomb:\n" + "\n".join(lines) + f"\nduration: *a{levels - 1}\n"


def _refused(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("uadt-drake: error: ") and "Traceback" not in err
    return err


def _unreadable(path):
    """A file that exists and cannot be read, even by root: a link to /proc/self/mem, whose
    read at offset 0 fails (EIO)."""
    os.symlink("/proc/self/mem", path)
    return path


@pytest.mark.parametrize("content, expected", [
    (b"", "empty; a scenario is a mapping of fields"),
    (b"# only a comment\n", "empty; a scenario is a mapping of fields"),
    (b"duration: " + b"9" * 400 + b"\n", "field 'duration' must be a finite number, got a 400-digit integer"),
    (b"gripper_drive: !Epos4Gripper {node_id: " + b"9" * 400 + b"}\n",
     "field 'gripper_drive.node_id' must be an integer (64-bit), got a 400-digit integer"),
    (b"duration: 2.0\nlog_period: 0.005\xff\n", "line 2, column 18: not UTF-8 text"),
    (b"duration: " + b"[" * 4000 + b"]" * 4000 + b"\n", "nested too deeply"),
    (_alias_bomb().encode(), f"more than {MAX_YAML_VALUES} values once its aliases are expanded"),
])
def test_a_bad_scenario_file_is_refused_with_the_file_and_where(tmp_path, capsys, content, expected):
    path = tmp_path / "bad.yaml"
    path.write_bytes(content)
    err = _refused(capsys, ["sim", "--scenario", str(path), "--log", str(tmp_path / "log.npz")])
    assert str(path) in err and expected in err
    assert len(err) < 400                   # the value, or the expansion, is not repeated back
    assert not (tmp_path / "log.npz").exists()


def test_an_alias_bomb_is_refused_by_counting_not_by_expanding(tmp_path, capsys):
    path = tmp_path / "bomb.yaml"
    path.write_text(_alias_bomb())
    err = _refused(capsys, ["sim", "--scenario", str(path)])
    assert "the anchor at line 13" in err and "referenced" in err


def test_anchors_a_scenario_really_uses_still_load(tmp_path):
    path = tmp_path / "ok.yaml"
    path.write_text("m: &m {alpha_t: 0.3}\nx:\n  mapping: *m\n  haptic: !ZeroHaptic {}\n  pedals: !ConstantPedals {}\n")
    from uadt_drake.config import load_scenario

    assert load_scenario(f"{path}:x").mapping.alpha_t == 0.3


@pytest.mark.parametrize("content, expected", [
    (HEADER.encode() + b"0,0,0,0,0,0,0,0,0\n0.1,0,0\xe9,0,0,0,0,0,1\n", "row 3, byte 8: not UTF-8 text"),
    (b"\xff\xfe" + HEADER.encode(), "row 1, byte 1: not UTF-8 text"),
    (HEADER.encode() + b"0,0,0,0,0,0,0,0,0\n0.1," + b"1" * (MAX_LINE_CHARACTERS + 10) + b",0,0,0,0,0,0,1\n",
     f"row 3: longer than {MAX_LINE_CHARACTERS} characters"),
    (HEADER.encode() + b'0,0,0,0,0,0,0,0,"' + b"1" * 200 + b"\n" * 100 + b'"\n', "row 2, column 'pedal': "),
    (HEADER.encode() + b"0,0,0,0,0,0,0,0,0\n1e999,0,0,0,0,0,0,0,0\n", "row 3, column 't': '1e999' is not finite"),
    (HEADER.encode() + b"0," + b"9" * 400 + b",0,0,0,0,0,0,0\n", "row 2, column 'vx': '9999"),
])
def test_a_bad_haptic_csv_is_refused_with_the_file_row_and_column(tmp_path, capsys, content, expected):
    path = tmp_path / "bad.csv"
    path.write_bytes(content)
    err = _refused(capsys, ["sim", "--haptic", str(path), "--log", str(tmp_path / "log.npz")])
    assert str(path) in err and expected in err and len(err) < 400
    assert not (tmp_path / "log.npz").exists()


def test_a_csv_field_longer_than_the_csv_modules_limit_is_refused(tmp_path, capsys):
    # One quoted field over many short lines: each line is short, the field is not.
    path = tmp_path / "bad.csv"
    path.write_bytes(HEADER.encode() + b'0,"' + b"1" * 100 + (b"\n" + b"1" * 100) * 1400 + b'",0,0,0,0,0,0,0\n')
    err = _refused(capsys, ["sim", "--haptic", str(path)])
    assert str(path) in err and "row " in err and "field larger than field limit (131072)" in err


@pytest.mark.parametrize("option, name, make, expected", [
    ("--scenario", "bad.yaml", _unreadable, "cannot read it: Input/output error"),
    ("--scenario", "bad.yaml", lambda p: p.mkdir(), "is not a file"),
    ("--haptic", "bad.csv", _unreadable, "cannot read the haptic CSV: Input/output error"),
    ("--haptic", "bad.csv", lambda p: p.mkdir(), "not a file"),
])
def test_an_unreadable_scenario_or_haptic_csv_is_refused(tmp_path, capsys, option, name, make, expected):
    path = tmp_path / name
    make(path)
    err = _refused(capsys, ["sim", option, str(path)])
    assert str(path) in err and expected in err


def test_a_bad_csv_named_by_the_scenario_is_refused_before_the_build(tmp_path, capsys):
    (tmp_path / "bad.csv").write_bytes(HEADER.encode() + b"0,0,0,0,0,0,0,0,x\n")
    (tmp_path / "s.yaml").write_text("haptic: !ScriptedHaptic {file: bad.csv}\n")
    err = _refused(capsys, ["sim", "--scenario", str(tmp_path / "s.yaml"), "--log", str(tmp_path / "log.npz")])
    assert f"{tmp_path / 'bad.csv'}, row 2, column 'pedal'" in err
    assert "simulating" not in capsys.readouterr().out


def test_run_refuses_a_log_it_could_not_write_before_opening_a_device(tmp_path, capsys):
    err = _refused(capsys, ["run", "--scenario", "hardware", "--log", str(tmp_path)])
    assert "is a folder" in err
