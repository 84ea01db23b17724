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
- controller_tick_instructions_median, floor_instructions_median, tick_over_floor_instructions,
  sim_over_plant_instructions: the same figures in user-space instructions (Linux's
  perf_event_open counter of this thread): on a shared machine the timings vary with the
  others' load, the instruction counts hardly at all, so two versions compare on them; NaN
  where the kernel refuses the counter (``/proc/sys/kernel/perf_event_paranoid`` above 2, or a
  container without it).
- sim_instructions_per_tick: the closed loop's instructions (the simulation alone) over its
  control ticks: what one tick of the whole Diagram costs, plant, controller, safety layer and
  logs, to compare versions or scenarios on (e.g. a session against a boundary).
- rcm_error_rms_mm / _max_mm: distance from the nominal RCM point to the shaft line over the
  default session; the same with k = 0 for contrast.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import gc
import json
import math
import os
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
from uadt_drake.hardware_run import HEADROOM_NOT_ENFORCED
from uadt_drake.realtime import instruction_counter  # (re-exported: the bench's counter)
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


def floor_times(q: np.ndarray, clock=time.perf_counter) -> np.ndarray:
    """Wall time (s; or what ``clock`` counts) of the per-tick kinematics no controller can
    skip, once per sample of ``q``: set the joints, the tip and flange poses in W, the flange Jacobian (Drake calls
    from Python, as a LeafSystem makes them)."""
    plant = make_controller_plant()
    context = plant.CreateDefaultContext()
    frame_F, frame_E = plant.GetFrameByName(TIP_FRAME), plant.GetFrameByName(EE_FRAME)
    world, origin = plant.world_frame(), np.zeros(3)
    times = np.empty(len(q))
    gc.collect()
    for i, q_i in enumerate(q):
        start = clock()
        plant.SetPositions(context, q_i)
        frame_F.CalcPoseInWorld(context)
        frame_E.CalcPoseInWorld(context)
        plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E, origin, world, frame_E)
        times[i] = clock() - start
    return times


def plant_only_run(scenario: Scenario, q0: np.ndarray, log: dict, clock=time.perf_counter) -> tuple[float, np.ndarray]:
    """The station alone replaying a run's joint-velocity and jaw commands: (wall time of the
    simulation, or what ``clock`` counts; final joint positions), the latter to show it
    reproduces the same motion."""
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
    start = clock()
    simulator.AdvanceTo(float(t[-1]))
    wall = clock() - start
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

    counter = instruction_counter()
    instructions = dict.fromkeys(("controller_tick_instructions_median", "floor_instructions_median",
                                  "tick_over_floor_instructions", "sim_over_plant_instructions",
                                  "sim_instructions_per_tick"), math.nan)
    if counter is not None:
        tick_i = float(np.median(controller_tick_times(scenario, log["t"], log["q"], clock=counter)))
        floor_i = float(np.median(floor_times(np.repeat(log["q"], 5, axis=0), clock=counter)))
        closed_loop = build_teleop_diagram(scenario)
        start = counter()
        simulate(closed_loop)
        sim_i = counter() - start
        plant_i, _ = plant_only_run(scenario, teleop.q0, log, clock=counter)
        instructions.update(controller_tick_instructions_median=tick_i, floor_instructions_median=floor_i,
                            tick_over_floor_instructions=tick_i / floor_i, sim_over_plant_instructions=plant_i / sim_i,
                            sim_instructions_per_tick=sim_i / (duration / scenario.robot.control_period))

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
        **instructions,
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
SECOND_RATE = re.compile(r"^run: t = [0-9.]+ s, ([0-9.]+)x real time", re.M)
INSTRUCTION_LINE = re.compile(r"^run: instructions a tick .*: warm-up ([0-9]+) k median, ([0-9]+) k p99; "
                              r"after ([0-9]+) k median, ([0-9]+) k p99", re.M)
STEP_LINE = re.compile(r"^run: step ([0-9]+) us median, ([0-9]+) us p99 over [0-9]+ (warm-up ticks|ticks after)", re.M)


@contextlib.contextmanager
def cpu_load(n: int):
    """``n`` CPU-bound processes (``while True: pass``) beside what runs inside; killed after."""
    processes = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield processes
    finally:
        for process in processes:
            process.kill()
        for process in processes:
            process.wait(10)


def _bench_scenario_text(command: str, status: str, url: str, *, realtime: bool) -> str:
    text = ("duration: 12.0\n"
            f"haptic: !ScriptedHaptic {{file: {(PACKAGE_DIR / 'sessions' / 'demo.csv').as_posix()}}}\n"
            "pedals: !ScriptedPedals {}\n"
            # (The start-up check's 500 Hz is not asked for: a driver that a loaded host slows is
            # measured, not refused.)
            f"panda: !LcmPanda {{command_channel: {command}, status_channel: {status}, min_status_rate: 0.0}}\n"
            f"lcm_buses: {{default: {{lcm_url: '{url}'}}}}\n"
            "mapping: {alpha_t: 0.2, alpha_r: 0.5, R_C_in_rpy_deg: [0.0, 0.0, 180.0], rcm_distance: 0.13, k: 20.0}\n")
    # The benchmark measures a run that goes on: the warm-up's headroom is reported, not enforced.
    return text + ("realtime: {check_headroom: false}\n" if realtime else "")


def pure_simulation_path(duration: float) -> dict:
    """The same session (the demo, the paper's mapping) simulated on its own, no LCM, no real
    time: its log (``t``, ``p_WF``), the path ``run`` is compared with."""
    scenario = load_scenario("default")
    scenario.duration = duration
    return simulate(build_teleop_diagram(scenario)).log


def path_deviation(run_log: dict, sim_log: dict) -> dict:
    """The tool tip's path in ``run`` against the pure simulation's, at the same Diagram times:
    the largest distance between them (mm), that over the simulation's largest excursion from
    its start (the fraction the path is off by), and the travel of each (mm)."""
    t = run_log["t"]
    keep = t <= sim_log["t"][-1]
    p_sim = np.column_stack([np.interp(t[keep], sim_log["t"], sim_log["p_WF"][:, i]) for i in range(3)])
    p_run = run_log["p_WF"][keep]
    deviation = np.linalg.norm(p_run - p_sim, axis=1)
    excursion = np.linalg.norm(sim_log["p_WF"] - sim_log["p_WF"][0], axis=1).max()

    def travel(p):
        return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) * 1e3

    return {"path_deviation_max_mm": float(deviation.max()) * 1e3,
            "path_deviation_fraction": float(deviation.max() / excursion) if excursion > 0 else float("nan"),
            "tip_travel_mm_run": travel(p_run), "tip_travel_mm_sim": travel(p_sim)}


def run_against_sim_driver(duration: float = 10.0, *, load: int = 0, timeout: float | None = None,
                           code: str | None = None, scenario_text: str | None = None) -> dict:
    """`uadt-drake run` against `uadt-drake panda-sim-driver`, both as separate processes, as
    a user runs them, with ``load`` CPU-bound processes beside them. Reported: the real-time
    rate the run reports on its log line and the lowest of its per-second rates, how long it
    ran and what stopped it, its controller overruns (events of its log), the tick's median and
    p99 in the warm-up and after it (its own lines) against the control period, whether its
    warm-up's headroom check (reported, not enforced here) would have let a real arm's run
    start (``headroom_check``), the same in
    user-space instructions of its loop's thread (``tick_instructions_k_*``, thousands; NaN
    where the kernel refuses the counter or the code does not count them: on a host whose
    speed varies, the figure two versions compare on), and the tool's path against the pure
    simulation's (``path_deviation``).

    Only the stand-in's command line is relied on (``--lcm-url``, ``--command-channel``,
    ``--status-channel``, ``--duration``; Ctrl-C/SIGTERM stops it), so a rewritten stand-in
    works the same. The bus is a private multicast port on loopback (ttl=0) and the channels
    carry a random tag, so other LCM traffic on the host cannot mix in. ``code``: a checkout
    whose ``run`` and ``panda-sim-driver`` are measured instead (to compare commits; one
    without uadt_drake/realtime.py gets no ``realtime`` section). ``scenario_text``: YAML that
    ``run`` applies over its scenario (its ``--scenario-text``), e.g.
    ``{robot: {control_period: 0.002}}`` for the period a warm-up's check named."""
    timeout = duration + 120.0 if timeout is None else timeout
    tag = uuid.uuid4().hex[:8]
    url = f"udpm://239.255.76.67:{7700 + secrets.randbelow(200)}?ttl=0"
    command, status = f"BENCH_PANDA_COMMAND_{tag}", f"BENCH_PANDA_STATUS_{tag}"
    env = dict(os.environ)
    if code is not None:   # (the children start in a temporary folder: only PYTHONPATH says which code)
        env["PYTHONPATH"] = str(Path(code).resolve())
    has_realtime = (Path(code) / "uadt_drake" / "realtime.py").exists() if code is not None else True
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as folder, cpu_load(load):
        scenario_file = Path(folder) / "bench_run.yaml"
        scenario_file.write_text(_bench_scenario_text(command, status, url, realtime=has_realtime))
        log_file = Path(folder) / "run.npz"
        cli = [sys.executable, "-m", "uadt_drake.cli"]
        driver = subprocess.Popen(cli + ["panda-sim-driver", "--lcm-url", url, "--command-channel", command,
                                         "--status-channel", status, "--duration", str(duration + timeout)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=folder)
        try:
            run = subprocess.run(cli + ["run", "--scenario", str(scenario_file), "--duration", str(duration),
                                        "--log", str(log_file)]
                                 + ([] if scenario_text is None else ["--scenario-text", scenario_text]),
                                 capture_output=True, text=True, timeout=timeout, env=env, cwd=folder)
        except subprocess.TimeoutExpired as e:
            raise TimeoutError(f"`uadt-drake run` against panda-sim-driver took over {timeout} s") from e
        finally:
            driver.terminate()
            try:
                driver.wait(10)
            except subprocess.TimeoutExpired:
                driver.kill()
        load_after = os.getloadavg()
        match = RUN_RATE.search(run.stdout)
        stopped = re.search(r"^stopped: (.*)$", run.stdout, re.M)
        if match is None or stopped is None:
            raise RuntimeError(f"`uadt-drake run` against panda-sim-driver did not report its rate "
                               f"(exit {run.returncode}): {(run.stdout + run.stderr)[-600:]}")
        log = dict(np.load(log_file))
    rates = [float(r) for r in SECOND_RATE.findall(run.stdout)]
    steps = {kind: (float(median), float(p99)) for median, p99, kind in STEP_LINE.findall(run.stdout)}
    warm, after = steps.get("warm-up ticks", (math.nan, math.nan)), steps.get("ticks after", (math.nan, math.nan))
    overruns = [cause for cause in log["events_cause"] if str(cause).startswith("controller overrun")]
    granted = re.search(r"^realtime: (.*)$", run.stdout, re.M)
    period = re.search(r"^run: step .* against the ([0-9]+) us control period", run.stdout, re.M)
    results = {"load_processes": load, "loadavg_1min_before": load_before[0], "loadavg_1min_after": load_after[0],
               "realtime": granted.group(1)[:90] if granted else "none (this code has no realtime set-up)",
               "run_duration_s": float(match.group(1)), "run_rtf": float(match.group(2)),
               "run_rtf_1s_min": min(rates) if rates else math.nan,
               "run_stopped_by": stopped.group(1), "run_exit_code": run.returncode,
               "controller_overruns": len(overruns),
               "first_overrun_s": float(log["events_t"][list(log["events_cause"]).index(overruns[0])])
               if overruns else math.nan,
               "control_period_us": float(period.group(1)) if period else math.nan,
               "tick_us_median_warmup": warm[0], "tick_us_p99_warmup": warm[1],
               "tick_us_median": after[0], "tick_us_p99": after[1]}
    # Would a real arm's run have started? (The bench does not enforce the warm-up's check.)
    results["headroom_check"] = ("would refuse to start" if HEADROOM_NOT_ENFORCED in run.stdout else "passed"
                                 if "warm-up ticks" in steps else "none reported (older code, or no warm-up finished)")
    counted = INSTRUCTION_LINE.search(run.stdout)
    for i, key in enumerate(("tick_instructions_k_median_warmup", "tick_instructions_k_p99_warmup",
                             "tick_instructions_k_median", "tick_instructions_k_p99")):
        results[key] = float(counted.group(i + 1)) if counted else math.nan
    results.update(path_deviation(log, pure_simulation_path(float(log["t"][-1]))))
    return results
