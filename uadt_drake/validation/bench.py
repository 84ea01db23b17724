"""``uadt-drake bench``: controller tick time, real-time factors and RCM error.

- controller_tick_us_median / _p99: one 1 kHz tick of the controller chain alone (haptic
  source, pedal gate, kinematics, RCM mapper, EE twist transform, differential IK, gripper
  controller), no plant, fed the joint positions recorded in the closed-loop run.
- controller_tick_cpu_us_median / _p99: the same ticks on the thread's CPU-time clock: what
  the tick costs, without the time other processes take from it on a loaded machine.
- floor_us_median: what no implementation of the tick can skip, through Drake: the forward
  kinematics of the tip and the flange and the flange Jacobian at the same recorded joint
  positions; tick_over_floor = controller_tick_us_median / floor_us_median.
- control_period_us, tick_p99_over_period: the tick's p99 against the control period.
- sim_rtf: the closed-loop scenario, simulated time / wall time (a browser scenario on the
  default session's scripted hand and pedals: ``bench_scenario``).
- panda: the station the scenario runs on (``SimPanda``: plant, joint controller, velocity
  interface; ``KinematicPanda``: the velocity command integrated to the joints).
- plant_only_rtf: that same station driven by the same run's recorded commands, without
  the teleoperation controller.
- sim_over_plant_rtf = sim_rtf / plant_only_rtf (the share of the closed loop's wall time
  that is the physics; 0.5 when the controller costs as much as the plant).
- sim_cpu_rtf, plant_only_cpu_rtf, sim_over_plant_cpu_rtf: the same on the thread's CPU
  time (each run whole, set-up included): on a machine shared with other work the wall-clock
  figures vary several-fold from run to run, these much less.
- rcm_error_rms_mm / _max_mm: distance from the nominal RCM point to the shaft line over the
  default session; the same with k = 0 for contrast.
"""

from __future__ import annotations

import copy
import dataclasses
import gc
import json
import platform
import re
import secrets
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from uadt_drake.config import PACKAGE_DIR, Scenario, load_scenario
from uadt_drake.session import simulate, summarize
from uadt_drake.station import EE_FRAME, TIP_FRAME, make_controller_plant, make_station
from uadt_drake.teleop import add_teleop_controller, build_teleop_diagram


def controller_tick_times(scenario: Scenario, t: np.ndarray, q: np.ndarray, clock=time.perf_counter) -> np.ndarray:
    """Time (s) of each controller tick on ``clock`` (wall time by default;
    ``time.thread_time`` gives the CPU time, which a loaded machine's preemption does not
    inflate), the controller chain alone under Drake's Simulator, its measured joints
    replayed from samples ``q`` at times ``t``."""
    builder = DiagramBuilder()
    controller_plant = make_controller_plant()
    controller = add_teleop_controller(builder, scenario, controller_plant)
    q_source = builder.AddNamedSystem(
        "recorded_q", TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, q.T)))
    for system in (controller.tool_kinematics, controller.cartesian_velocity_controller):
        builder.Connect(q_source.get_output_port(), system.GetInputPort("q"))
    simulator = Simulator(builder.Build())
    stamps = []
    simulator.set_monitor(lambda context: stamps.append(clock()))
    simulator.Initialize()
    gc.collect()
    simulator.AdvanceTo(float(t[-1]))
    return np.diff(np.array(stamps))


def floor_times(q: np.ndarray) -> np.ndarray:
    """Wall time (s) of the per-tick kinematics no controller can skip, once per sample of
    ``q``: set the joints, the tip and flange poses in W, the flange Jacobian (Drake calls
    from Python, as a LeafSystem makes them)."""
    plant = make_controller_plant()
    context = plant.CreateDefaultContext()
    frame_F, frame_E = plant.GetFrameByName(TIP_FRAME), plant.GetFrameByName(EE_FRAME)
    world, origin = plant.world_frame(), np.zeros(3)
    times = np.empty(len(q))
    clock = time.perf_counter
    gc.collect()
    for i, q_i in enumerate(q):
        start = clock()
        plant.SetPositions(context, q_i)
        frame_F.CalcPoseInWorld(context)
        frame_E.CalcPoseInWorld(context)
        plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E, origin, world, frame_E)
        times[i] = clock() - start
    return times


def plant_only_run(scenario: Scenario, q0: np.ndarray, log: dict) -> tuple[float, np.ndarray]:
    """The station alone replaying a run's joint-velocity and jaw commands: (wall time, final
    joint positions), the latter to show it reproduces the same motion."""
    builder = DiagramBuilder()
    station = make_station(scenario, hardware=False, q0=q0)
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


def bench_scenario(scenario_name: str = "default", duration: float | None = None,
                   scenario_text: str | None = None) -> Scenario:
    """The scenario ``run_benchmark`` measures. One the browser console plays (``interactive``)
    keeps its station, mapping and the rest, with the default session's scripted hand and
    pedals and its duration in the console's place (its own figures: ``bench --console``)."""
    scenario = load_scenario(scenario_name, scenario_text)
    if scenario.uses_browser():
        session = load_scenario("default")
        scenario.haptic = dataclasses.replace(session.haptic, file=str(session.resolve(session.haptic.file)))
        scenario.pedals, scenario.duration = session.pedals, session.duration
    if duration is not None:
        scenario.duration = duration
    return scenario


def run_benchmark(scenario_name: str = "default", duration: float | None = None,
                  scenario_text: str | None = None) -> dict:
    scenario = bench_scenario(scenario_name, duration, scenario_text)
    teleop = build_teleop_diagram(scenario)
    cpu_start = time.thread_time()
    result = simulate(teleop)
    sim_cpu = time.thread_time() - cpu_start
    log = result.log
    summary = summarize(log, result.wall_time)
    duration = float(log["t"][-1])

    ticks_us = controller_tick_times(scenario, log["t"], log["q"]) * 1e6
    cpu_us = controller_tick_times(scenario, log["t"], log["q"], clock=time.thread_time) * 1e6
    floor_us = float(np.median(floor_times(np.repeat(log["q"], 5, axis=0)) * 1e6))

    cpu_start = time.thread_time()
    plant_wall, _ = plant_only_run(scenario, teleop.q0, log)
    plant_cpu = time.thread_time() - cpu_start

    no_k = copy.deepcopy(scenario)
    no_k.mapping = dataclasses.replace(scenario.mapping, k=0.0)
    no_k_result = simulate(build_teleop_diagram(no_k))
    no_k_summary = summarize(no_k_result.log, no_k_result.wall_time)

    return {
        "scenario": scenario_name,
        "panda": type(scenario.panda).__name__,
        "machine": f"{platform.machine()}, {platform.processor() or 'unknown cpu'}, "
                   f"Python {platform.python_version()}",
        "controller_ticks": int(len(ticks_us)),
        "controller_tick_us_median": float(np.median(ticks_us)),
        "controller_tick_us_p99": float(np.percentile(ticks_us, 99)),
        "controller_tick_cpu_us_median": float(np.median(cpu_us)),
        "controller_tick_cpu_us_p99": float(np.percentile(cpu_us, 99)),
        "floor_us_median": floor_us,
        "tick_over_floor": float(np.median(ticks_us)) / floor_us,
        "control_period_us": scenario.robot.control_period * 1e6,
        "tick_p99_over_period": float(np.percentile(ticks_us, 99)) / (scenario.robot.control_period * 1e6),
        "sim_rtf": summary["realtime_factor"],
        "plant_only_rtf": duration / plant_wall,
        "sim_over_plant_rtf": summary["realtime_factor"] * plant_wall / duration,
        "sim_cpu_rtf": duration / sim_cpu,
        "plant_only_cpu_rtf": duration / plant_cpu,
        "sim_over_plant_cpu_rtf": plant_cpu / sim_cpu,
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


RUN_RATE = re.compile(r"^log .*: ([0-9.]+) s at ([0-9.]+)x real time", re.M)


def run_against_sim_driver(duration: float = 10.0, *, timeout: float = 120.0) -> dict:
    """`uadt-drake run` against `uadt-drake panda-sim-driver`, both as separate processes, as
    a user runs them: the real-time rate the run reports on its log line, how long it ran and
    what stopped it (a run the Panda's status watchdog cut short still reports its rate).

    Only the stand-in's command line is relied on (``--lcm-url``, ``--command-channel``,
    ``--status-channel``, ``--duration``; Ctrl-C/SIGTERM stops it), so a rewritten stand-in
    works the same. The bus is a private multicast port on loopback (ttl=0) and the channels
    carry a random tag, so other LCM traffic on the host cannot mix in."""
    tag = uuid.uuid4().hex[:8]
    url = f"udpm://239.255.76.67:{7700 + secrets.randbelow(200)}?ttl=0"
    command, status = f"BENCH_PANDA_COMMAND_{tag}", f"BENCH_PANDA_STATUS_{tag}"
    with tempfile.TemporaryDirectory() as folder:
        scenario_file = Path(folder) / "bench_run.yaml"
        scenario_file.write_text(
            "duration: 12.0\n"
            f"haptic: !ScriptedHaptic {{file: {(PACKAGE_DIR / 'sessions' / 'demo.csv').as_posix()}}}\n"
            "pedals: !ScriptedPedals {}\n"
            f"panda: !LcmPanda {{command_channel: {command}, status_channel: {status}}}\n"
            f"lcm_buses: {{default: {{lcm_url: '{url}'}}}}\n"
            "mapping: {alpha_t: 0.2, alpha_r: 0.5, R_C_in_rpy_deg: [0.0, 0.0, 180.0], rcm_distance: 0.13, k: 20.0}\n")
        cli = [sys.executable, "-m", "uadt_drake.cli"]
        driver = subprocess.Popen(cli + ["panda-sim-driver", "--lcm-url", url, "--command-channel", command,
                                         "--status-channel", status, "--duration", str(duration + timeout)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            run = subprocess.run(cli + ["run", "--scenario", str(scenario_file), "--duration", str(duration),
                                        "--log", str(Path(folder) / "run.npz")],
                                 capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as e:
            raise TimeoutError(f"`uadt-drake run` against panda-sim-driver took over {timeout} s") from e
        finally:
            driver.terminate()
            try:
                driver.wait(10)
            except subprocess.TimeoutExpired:
                driver.kill()
    match = RUN_RATE.search(run.stdout)
    stopped = re.search(r"^stopped: (.*)$", run.stdout, re.M)
    if match is None or stopped is None:
        raise RuntimeError(f"`uadt-drake run` against panda-sim-driver did not report its rate "
                           f"(exit {run.returncode}): {(run.stdout + run.stderr)[-600:]}")
    return {"run_duration_s": float(match.group(1)), "run_rtf": float(match.group(2)),
            "run_stopped_by": stopped.group(1), "run_exit_code": run.returncode}
