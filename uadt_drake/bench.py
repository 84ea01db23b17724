"""``uadt-drake bench``: controller tick time, real-time factors and RCM error.

- controller_tick_us_median / _p99: one 1 kHz tick of the controller chain alone (haptic
  source, pedal gate, kinematics, RCM mapper, EE twist transform, differential IK, gripper
  controller), no plant, fed the joint positions recorded in the closed-loop run.
- sim_rtf: the closed-loop default scenario, simulated time / wall time.
- plant_only_rtf: the same station (plant, joint controller, velocity interface) driven by
  the same run's recorded commands, without the teleoperation controller.
- rcm_error_rms_mm / _max_mm: distance from the nominal RCM point to the shaft line over the
  default session; the same with k = 0 for contrast.
"""

from __future__ import annotations

import copy
import dataclasses
import gc
import json
import platform
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from uadt_drake.scenario import Scenario, load_scenario
from uadt_drake.session import simulate, summarize
from uadt_drake.station import make_controller_plant, make_simulated_station
from uadt_drake.teleop import add_teleop_controller, build_teleop_diagram


def controller_tick_times(scenario: Scenario, t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Wall time (s) of each controller tick, the controller chain alone under Drake's
    Simulator, its measured joints replayed from samples ``q`` at times ``t``."""
    builder = DiagramBuilder()
    controller_plant = make_controller_plant()
    controller = add_teleop_controller(builder, scenario, controller_plant)
    q_source = builder.AddNamedSystem(
        "recorded_q", TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, q.T)))
    for system in (controller.tool_kinematics, controller.cartesian_velocity_controller):
        builder.Connect(q_source.get_output_port(), system.GetInputPort("q"))
    simulator = Simulator(builder.Build())
    stamps = []
    simulator.set_monitor(lambda context: stamps.append(time.perf_counter()))
    simulator.Initialize()
    gc.collect()
    simulator.AdvanceTo(float(t[-1]))
    return np.diff(np.array(stamps))


def plant_only_run(scenario: Scenario, q0: np.ndarray, log: dict) -> tuple[float, np.ndarray]:
    """The station alone replaying a run's joint-velocity and jaw commands: (wall time, final
    joint positions), the latter to show it reproduces the same motion."""
    builder = DiagramBuilder()
    station = make_simulated_station(scenario, q0, make_controller_plant())
    builder.AddSystem(station.diagram)
    t = log["t"]
    for port_name, values in (("panda.velocity_commanded", log["v_cmd"]),
                              ("gripper.position_commanded", log["gripper_cmd"][:, None])):
        source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t, values.T)))
        builder.Connect(source.get_output_port(), station.diagram.GetInputPort(port_name))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(float(t[-1]))
    wall = time.perf_counter() - start
    q_final = station.diagram.GetOutputPort("panda.position_measured").Eval(
        station.diagram.GetMyContextFromRoot(simulator.get_context()))
    return wall, np.array(q_final)


def run_benchmark(scenario_name: str = "default", duration: float | None = None) -> dict:
    scenario = load_scenario(scenario_name)
    if duration is not None:
        scenario.duration = duration
    teleop = build_teleop_diagram(scenario)
    result = simulate(teleop)
    log = result.log
    summary = summarize(log, result.wall_time)
    duration = float(log["t"][-1])

    ticks_us = controller_tick_times(scenario, log["t"], log["q"]) * 1e6

    plant_wall, _ = plant_only_run(scenario, teleop.q0, log)

    no_k = copy.deepcopy(scenario)
    no_k.mapping = dataclasses.replace(scenario.mapping, k=0.0)
    no_k_result = simulate(build_teleop_diagram(no_k))
    no_k_summary = summarize(no_k_result.log, no_k_result.wall_time)

    return {
        "scenario": scenario_name,
        "machine": f"{platform.machine()}, {platform.processor() or 'unknown cpu'}, "
                   f"Python {platform.python_version()}",
        "controller_ticks": int(len(ticks_us)),
        "controller_tick_us_median": float(np.median(ticks_us)),
        "controller_tick_us_p99": float(np.percentile(ticks_us, 99)),
        "sim_rtf": summary["realtime_factor"],
        "plant_only_rtf": duration / plant_wall,
        "rcm_error_rms_mm": summary["rcm_error_rms_mm"],
        "rcm_error_max_mm": summary["rcm_error_max_mm"],
        "rcm_error_rms_mm_k0": no_k_summary["rcm_error_rms_mm"],
        "rcm_error_max_mm_k0": no_k_summary["rcm_error_max_mm"],
    }


def write_json(results: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2) + "\n")
    return path
