"""The benchmark's machinery (its figures are measured by `uadt-drake bench`, not here)."""

import json

import numpy as np

from uadt_drake.validation.bench import (bench_scenario, controller_tick_times, plant_only_run, run_benchmark,
                                         write_json)
from uadt_drake.config import KinematicPanda, ScriptedHaptic, ScriptedPedals, load_scenario
from uadt_drake.session import simulate
from uadt_drake.teleop import build_teleop_diagram

KEYS = ["controller_tick_us_median", "controller_tick_us_p99", "sim_rtf", "plant_only_rtf",
        "rcm_error_rms_mm", "rcm_error_max_mm", "rcm_error_rms_mm_k0", "rcm_error_max_mm_k0"]


def test_plant_only_run_replays_the_same_motion():
    scenario = load_scenario("default")
    scenario.duration = 2.5
    teleop = build_teleop_diagram(scenario)
    log = simulate(teleop).log
    assert np.abs(log["q"][-1] - teleop.q0).max() > 1e-3           # the arm did move
    _, q_final = plant_only_run(scenario, teleop.q0, log)
    assert np.abs(q_final - log["q"][-1]).max() < 1e-4


def test_controller_ticks_are_counted_one_per_control_period():
    scenario = load_scenario("default")
    t = np.array([0.0, 0.2])
    q = np.tile(build_teleop_diagram(scenario, log=False).q0, (2, 1))
    ticks = controller_tick_times(scenario, t, q)
    assert len(ticks) == round(0.2 / scenario.robot.control_period)
    assert np.all(ticks > 0)


def test_benchmark_reports_every_figure(tmp_path):
    results = run_benchmark("default", duration=0.3)
    for key in KEYS:
        if key.startswith("rcm_error"):   # the demo's pedals close at 1 s: no RCM yet, so no RCM error
            assert np.isnan(results[key]), key
        else:
            assert np.isfinite(results[key]) and results[key] >= 0, key
    if np.isfinite(results["controller_tick_instructions_median"]):   # the kernel grants the counter
        # The whole Diagram's tick holds the controller chain's tick, and more (the plant, the
        # safety layer, the logs).
        assert results["sim_instructions_per_tick"] > results["controller_tick_instructions_median"]
    else:
        assert np.isnan(results["sim_instructions_per_tick"])
    path = write_json(results, tmp_path / "bench.json")
    assert json.loads(path.read_text())["controller_tick_us_median"] == results["controller_tick_us_median"]


def test_a_browser_scenario_is_benched_on_its_own_station_with_the_default_session():
    scenario = bench_scenario("interactive")
    default = load_scenario("default")
    assert isinstance(scenario.panda, KinematicPanda)                 # the console's station
    assert isinstance(scenario.haptic, ScriptedHaptic) and isinstance(scenario.pedals, ScriptedPedals)
    assert scenario.resolve(scenario.haptic.file) == default.resolve(default.haptic.file)
    assert scenario.duration == default.duration and scenario.feedback is not None   # the rest its own
    scenario.duration = 2.5
    teleop = build_teleop_diagram(scenario)
    log = simulate(teleop).log
    assert np.abs(log["q"][-1] - teleop.q0).max() > 1e-3
    _, q_final = plant_only_run(scenario, teleop.q0, log)             # the kinematic station replays it
    assert np.abs(q_final - log["q"][-1]).max() < 1e-4
    assert run_benchmark("interactive", duration=0.3)["panda"] == "KinematicPanda"
