"""Scenarios: every named one loads; a wrong field, type or value stops with a message
that names the field and what it allows, before anything is built."""

import pytest

from uadt_drake.cli import main
from uadt_drake.config import (ConstantPedals, Scenario, ScenarioError, ScriptedHaptic, ZeroHaptic,
                                 load_scenario, scenario_names)


def test_every_named_scenario_loads():
    names = scenario_names()
    assert {"default", "no_drift_correction", "idle"} <= set(names)
    for name in names:
        assert isinstance(load_scenario(name), Scenario)


def test_default_scenario_carries_the_papers_parameters():
    s = load_scenario("default")
    assert isinstance(s.haptic, ScriptedHaptic)
    assert s.resolve(s.haptic.file).is_file()
    assert (s.mapping.alpha_t, s.mapping.alpha_r, s.mapping.k) == (0.2, 0.5, 20.0)
    assert s.mapping.R_C_in_rpy_deg == [0.0, 0.0, 180.0]
    assert s.gripper.max_motor_torque == 0.5
    assert s.robot.control_period == 0.001


def test_anchored_scenario_overrides_only_k():
    default, no_k = load_scenario("default"), load_scenario("no_drift_correction")
    assert no_k.mapping.k == 0.0
    assert no_k.mapping.alpha_t == default.mapping.alpha_t
    assert no_k.mapping.rcm_distance == default.mapping.rcm_distance


def test_idle_scenario_uses_zero_haptics_and_released_pedals():
    s = load_scenario("idle")
    assert isinstance(s.haptic, ZeroHaptic)
    assert s.pedals == ConstantPedals(pressed=False)


def _write(tmp_path, text):
    path = tmp_path / "s.yaml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("text, expected", [
    ("mapping: {alpha_tt: 0.3}", ["mapping.alpha_tt", "alpha_t", "alpha_r", "rcm_distance"]),
    ("duratoin: 3", ["'duratoin'", "duration"]),
    ("mapping: {alpha_t: fast}", ["mapping.alpha_t", "number", "'fast'"]),
    ("mapping: {alpha_t: 1.5}", ["mapping.alpha_t", "(0, 1]"]),
    ("mapping: {k: -1}", ["mapping.k", "[0, 200]"]),
    ("mapping: {rcm_distance: 0.5}", ["mapping.rcm_distance", "0.22"]),
    ("mapping: {R_C_in_rpy_deg: [0, 180]}", ["mapping.R_C_in_rpy_deg", "3 angles"]),
    ("gripper: {max_motor_torque: 0.8}", ["gripper.max_motor_torque", "0.5"]),
    ("gripper: {jaw_open: 0.0}", ["gripper.jaw_open", "jaw_closed"]),
    ("log_period: 0.05", ["log_period", "100 Hz"]),
    ("pedals: !ConstantPedals {pressed: 1}", ["pedals.pressed", "true or false"]),
    ("haptic: !OmegaSeven {}", ["haptic", "!ScriptedHaptic", "!ZeroHaptic"]),
    ("haptic: !ScriptedHaptic {file: nowhere.csv}", ["haptic.file", "nowhere.csv", "does not exist"]),
    ("haptic: !ZeroHaptic {}", ["pedals", "!ScriptedPedals", "!ConstantPedals"]),
    ("robot: {control_period: nan}", ["robot.control_period", "finite"]),
])
def test_bad_scenario_names_the_field_and_the_allowed_values(tmp_path, text, expected):
    with pytest.raises(ScenarioError) as error:
        load_scenario(_write(tmp_path, text))
    message = str(error.value)
    assert "s.yaml" in message
    for part in expected:
        assert part in message, message


def test_named_scenario_inside_a_file_and_missing_name(tmp_path):
    path = _write(tmp_path, "fast: {duration: 1.0, haptic: !ZeroHaptic {}, pedals: !ConstantPedals {}}\n")
    assert load_scenario(f"{path}:fast").duration == 1.0
    with pytest.raises(ScenarioError, match="no scenario named 'slow'; available: fast"):
        load_scenario(f"{path}:slow")
    with pytest.raises(ScenarioError, match="available: .*default"):
        load_scenario("defualt")


def test_relative_haptic_file_is_taken_from_the_scenario_folder(tmp_path):
    (tmp_path / "mine.csv").write_text("t,vx,vy,vz,wx,wy,wz,gripper,pedal\n0,0,0,0,0,0,0,0,0\n")
    s = load_scenario(_write(tmp_path, "haptic: !ScriptedHaptic {file: mine.csv}"))
    assert s.resolve(s.haptic.file) == tmp_path / "mine.csv"


def test_cli_refuses_a_bad_scenario_before_anything_runs(tmp_path, capsys):
    log = tmp_path / "log.npz"
    code = main(["sim", "--scenario", _write(tmp_path, "mapping: {alpha_t: 7}"), "--log", str(log)])
    assert code == 2
    assert "mapping.alpha_t" in capsys.readouterr().err
    assert not log.exists()


def test_cli_refuses_a_bad_haptic_csv_before_anything_runs(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,vx,vy,vz,wx,wy,wz,gripper,pedal\n0,0,0,0,0,0,0,0,1\n0.5,0,x,0,0,0,0,0,1\n")
    log = tmp_path / "log.npz"
    assert main(["sim", "--haptic", str(bad), "--log", str(log)]) == 2
    err = capsys.readouterr().err
    assert "bad.csv, row 3, column 'vy'" in err
    assert not log.exists()


def test_scenario_text_overrides_only_the_fields_it_names():
    from uadt_drake.config import ConstantPedals, ZeroHaptic, apply_scenario_text

    base = load_scenario("default")
    changed = load_scenario("default", "{mapping: {alpha_t: 0.1}, duration: 2.5}")
    assert (changed.mapping.alpha_t, changed.duration) == (0.1, 2.5)
    assert changed.mapping.alpha_r == base.mapping.alpha_r and changed.safety == base.safety
    assert changed.haptic == base.haptic and base.mapping.alpha_t == 0.2   # the base is not touched
    devices = apply_scenario_text(base, "{haptic: !ZeroHaptic {gripper_opening: 0.5}, pedals: !ConstantPedals {}}")
    assert devices.haptic == ZeroHaptic(gripper_opening=0.5) and devices.pedals == ConstantPedals(pressed=False)


@pytest.mark.parametrize("text, message", [
    ("{mapping: {alpha_t: 3}}", "--scenario-text: field 'mapping.alpha_t' is 3; allowed: a scaling in (0, 1]"),
    ("{mapping: {alfa_t: 0.1}}", "--scenario-text: unknown field 'mapping.alfa_t'"),
    ("{haptic: !Nope {}}", "--scenario-text: field 'haptic' has tag !Nope"),
    ("{pedals: !ScriptedPedals {}, haptic: !ZeroHaptic {}}", "--scenario-text: field 'pedals' is !ScriptedPedals"),
    ("{duration: [", "--scenario-text: not valid YAML"),
])
def test_a_bad_scenario_text_is_refused_naming_the_field(text, message):
    with pytest.raises(ScenarioError) as error:
        load_scenario("default", text)
    assert str(error.value).startswith(message), error.value


def test_sim_refuses_a_bad_scenario_text_before_anything_runs(tmp_path, capsys):
    log = tmp_path / "s.npz"
    assert main(["sim", "--scenario-text", "{safety: {max_tip_speed: 5}}", "--log", str(log)]) == 2
    assert "field 'safety.max_tip_speed' is 5" in capsys.readouterr().err and not log.exists()
