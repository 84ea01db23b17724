"""`uadt-drake run` and `uadt-drake panda-sim-driver`: the Diagram on real (or stand-in) devices.

``run`` checks every configured device and prints one line each (found / missing / wrong
mode) before anything may move; it refuses to start when a device is not right. It then runs
the Diagram in real time. Ctrl-C, or any device error, ends the run the same way: the arm is
sent zero joint velocity, the jaw holds where it is, and every port is closed.
"""

import math
import time

import numpy as np

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from uadt_drake import realtime, registry, stopping
from uadt_drake.config import FORCEPS_SHAFT_LENGTH, Scenario, ScenarioError
from uadt_drake.drivers.panda_lcm import PandaCommandStamper, PandaStatusMonitor, wait_for_status


def device_checks(scenario: Scenario, clock=None) -> list[tuple[bool, str]]:
    """(ok, line) for every configured device, in the order haptic, pedals, panda, gripper:
    each device's start-up check (its registry entry's). ``clock(context)``: the clock the
    Panda's commands are stamped with (default: wall)."""
    devices = registry.Devices(scenario, clock=None if clock is None else (lambda: clock(None)))
    lines = []
    for role in registry.ROLES:
        config = getattr(scenario, role)
        try:
            entry = registry.role_entry(scenario, role)
        except ScenarioError as e:
            lines.append((False, str(e)))   # names the role and the device
            continue
        lines.append(_driver_check(entry, config, devices))
    return lines


def _driver_check(entry, config, devices) -> tuple[bool, str]:
    """A device's start-up line (a check must report, never crash the start-up)."""
    return entry.start_up_line(config, devices)


def _closeables(diagram):
    return [system for system in _all_systems(diagram) if callable(getattr(system, "close", None))]


def shutdown(scenario: Scenario, teleop, clock=None) -> list[str]:
    """Zero joint velocity to the arm, the jaw held, ports closed. Returns what was done.
    ``clock`` stamps the zero command (epoch s; default the wall clock)."""
    done = []
    devices = registry.Devices(scenario, clock=clock)
    for role, config, entry in registry.scenario_devices(scenario):
        if entry.shutdown is not None:   # the arm's zero velocity
            done.extend(entry.shutdown(config, devices))
    for system in _closeables(teleop.diagram):
        system.close()
        done.append(f"{system.get_name()}: closed")
    return done


def fault_watches(teleop) -> list:
    """Everything that can declare a device error during a run: objects with
    ``fault(root_context) -> str | None``."""
    watches = []
    for role, config, entry in registry.scenario_devices(teleop.scenario):
        if entry.watches is not None:   # the arm's status
            watches.extend(entry.watches(config, teleop))
    for system in _all_systems(teleop.diagram):
        fault = getattr(system, "fault_message", None)
        if callable(fault):
            watches.append(_SystemFault(system))
    return watches


def _all_systems(diagram):
    """Every LeafSystem of ``diagram``, inside sub-diagrams too."""
    from pydrake.systems.framework import Diagram

    for system in diagram.GetSystems():
        if isinstance(system, Diagram):
            yield from _all_systems(system)
        else:
            yield system


class _SystemFault:
    """A driver system's own fault report, ``fault_message(context)``."""

    def __init__(self, system):
        self._system = system
        self._contexts = (None, None)   # (root context, the system's in it): looked up once, not every step

    def fault(self, root_context) -> str | None:
        root, context = self._contexts
        if root is not root_context:
            context = self._system.GetMyContextFromRoot(root_context)
            self._contexts = (root_context, context)
        message = self._system.fault_message(context)
        return f"{self._system.get_name()}: {message}" if message else None


def device_fault(watches, root_context) -> str | None:
    for watch in watches:
        message = watch.fault(root_context)
        if message:
            return message
    return None


def _check_registered_entrance(scenario: Scenario) -> tuple[bool, str]:
    """The shaft, where the arm is now, inside the registered lumen; the RCM placed where it
    crosses the registered entrance (``scenario.mapping.rcm_distance`` set from it)."""
    from uadt_drake.station import shaft_in_lumen

    status = wait_for_status(scenario.lcm_bus_params()[scenario.panda.lcm_bus].lcm_url,
                             scenario.panda.status_channel, scenario.panda.status_timeout)
    if status is None or len(status.joint_position) != 7:
        return False, "entrance: no status of the arm to check the shaft against"
    ok, line, rcm_distance = shaft_in_lumen(scenario, status.joint_position)
    if ok:
        scenario.mapping.rcm_distance = min(max(rcm_distance, 0.01), FORCEPS_SHAFT_LENGTH)
    return ok, line


def _find(teleop, cls):
    return next((system for system in _all_systems(teleop.diagram) if isinstance(system, cls)), None)


STEP_RECORD = 600_000
"""Steps whose cost ``run`` keeps (the last ones; 600 000 steps is 2 minutes or more at 1 kHz)."""


HEADROOM_NOT_ENFORCED = "(not enforced: realtime.check_headroom is false)"
"""What the warm-up's line says, where the refusal would be, when the scenario turns the check off."""


def tick_costs(steps, period: float) -> np.ndarray:
    """The cost (s) of each control period's work, from (start time, cost) of the Simulator's
    steps: the steps that start within one period (its events at the period's start, and any
    at other offsets within it) add up."""
    if len(steps) == 0:
        return np.zeros(0)
    start, cost = np.asarray(steps).T
    tick = np.floor(start / period + 1e-6).astype(int)
    tick -= tick[0]
    return np.bincount(tick, weights=cost)[np.bincount(tick) > 0]


def headroom(costs, period: float, max_fraction: float) -> tuple[bool, str]:
    """(ok, line) on the warm-up's step costs (s, one per control period; ``tick_costs``): their
    median and p99 against the control period; not ok when the p99 exceeds ``max_fraction`` of
    it, and then the line names the ``robot.control_period`` that would fit."""
    if len(costs) < 10:
        return False, f"not starting: the warm-up measured {len(costs)} steps, too few to judge the step's cost"
    median, p99 = float(np.median(costs)), float(np.percentile(costs, 99))
    line = (f"run: step {median * 1e6:.0f} us median, {p99 * 1e6:.0f} us p99 over {len(costs)} warm-up ticks, "
            f"against the {period * 1e6:.0f} us control period ({p99 / period:.0%} at p99)")
    if p99 <= max_fraction * period:
        return True, line
    fit = math.ceil(p99 / max_fraction / 1e-4) * 1e-4
    return False, (line + f"; not starting: the p99 is over {max_fraction:.0%} of the period: robot.control_period "
                   f"{fit:g} would fit (or a quieter machine, or realtime granted)")


def instruction_line(warm, after) -> str:
    """The step's user-space instructions (per control period, as ``tick_costs`` adds them up)
    in the warm-up and after it: the figure that compares machines and versions of the code
    on a host whose speed varies."""
    def figures(counts):
        if not len(counts) or np.isnan(counts).all():
            return "not counted (the kernel refuses the counter)"
        return f"{np.median(counts) / 1e3:.0f} k median, {np.percentile(counts, 99) / 1e3:.0f} k p99"
    return f"run: instructions a tick (user space, the loop's thread): warm-up {figures(warm)}; after {figures(after)}"


def run(scenario: Scenario, *, duration: float | None, log_path: str, out=print, clock=None,
        stop=None, realtime_rate: float = 1.0) -> int:
    """The hardware run; returns the process exit code.

    ``clock(context)`` (epoch s) stamps the Panda's commands; the wall clock by default. A
    test that is not about real time may pass one it controls (and the same to
    panda-sim-driver's ``--lockstep-origin-us``). ``stop`` (a threading.Event) ends the run
    like Ctrl-C when set. ``realtime_rate`` below 1 paces the Diagram slower than the wall
    clock, for an arm that is not on it (a simulated one, or ``clock``'s lockstep): a rig whose
    stand-ins share a small machine leaves them that share of the CPU. Every second of wall
    time a line reports the simulated time and the real-time rate, then a line for each safety
    event since (``run: event at t = ...: kind: cause``; the session log has them all)."""
    from uadt_drake.session import collect_log, logged_samples, save_log, summarize
    from uadt_drake.teleop import build_teleop_diagram

    checks = device_checks(scenario, clock)
    for _, line in checks:
        out(line)
    if not all(ok for ok, _ in checks):
        out("not starting: fix the devices above (nothing was moved)")
        return 2
    if scenario.entrance is not None and registry.role_entry(scenario, "panda").hardware:
        ok, line = _check_registered_entrance(scenario)
        out(line)
        if not ok:
            out("not starting: the shaft must pass through the registered entrance (nothing was moved)")
            return 2

    teleop = build_teleop_diagram(scenario)
    stopping.begin_run()  # a signal from here on stops the run after its next step, then shuts down below
    publisher = _find(teleop, PandaCommandStamper)
    status_monitor = _find(teleop, PandaStatusMonitor)
    if clock is not None:
        for system in (publisher, status_monitor):
            if system is not None:
                system.set_clock(clock)
    warmup = scenario.realtime.warmup
    if status_monitor is not None:   # a real arm runs each command until the next one: keep up or stop
        status_monitor.max_overrun = publisher.max_overrun = scenario.safety.max_overrun
        status_monitor.warmup = warmup   # the arm held, the overrun check not armed, until then
    simulator = Simulator(teleop.diagram)
    if realtime_rate != 1.0 and status_monitor is not None and clock is None:
        raise ValueError("hardware_run.run: realtime_rate below 1 needs an arm that is not on the wall clock "
                         "(a simulated one, or a clock in lockstep)")
    simulator.set_target_realtime_rate(realtime_rate)
    faults = []
    watches = fault_watches(teleop)
    report = {"wall": None, "t": 0.0, "events": 0}   # (events: how many safety events were printed)
    period = scenario.robot.control_period
    # The warm-up's step costs: from the end of the Simulator's pause before a step (its
    # real-time reference plus the step's start time over the rate) or the end of the step before, whichever
    # is later, to the end of the step (the monitor runs there).
    pacing = {"wall": 0.0, "t": 0.0, "last_wall": 0.0, "last_t": 0.0, "n": 0, "overruns": 0,
              "status_context": None, "instructions": math.nan}
    # (start time, cost, user-space instructions) of the last STEP_RECORD steps, preallocated:
    # nothing is allocated for it in the loop. The instructions (this thread's, from the end of
    # one step to the end of the next) compare machines and versions where the cost, on a
    # shared or virtual machine, varies with the others' load; NaN where the kernel refuses
    # the counter.
    steps = np.zeros((STEP_RECORD, 3))
    instructions = realtime.instruction_counter() or (lambda: math.nan)

    def monitor(context):
        message = device_fault(watches, context)
        if message:
            faults.append(message)
            return EventStatus.Failed(None, message)
        now = time.perf_counter()
        t = context.get_time()
        last_t = pacing["last_t"]
        row = steps[pacing["n"] % STEP_RECORD]
        row[0], row[1] = last_t, now - max(pacing["last_wall"], pacing["wall"] + (last_t - pacing["t"]) / realtime_rate)
        count = instructions()
        row[2], pacing["instructions"] = count - pacing["instructions"], count
        pacing["n"] += 1
        pacing["last_wall"], pacing["last_t"] = now, t
        status_context = pacing["status_context"]
        if status_context is not None and status_monitor.overruns(status_context) != pacing["overruns"]:
            # An overrun: the monitor re-anchored its reference and stopped the arm; the
            # Simulator's pacing is re-anchored with it, or it would race to catch up.
            pacing["overruns"] = status_monitor.overruns(status_context)
            simulator.ResetStatistics()
            pacing["wall"], pacing["t"] = time.perf_counter(), t
        if report["wall"] is None:
            report["wall"], report["t"] = now, t
        elif now - report["wall"] >= 1.0:
            if grant is not None:
                grant.adopt_new_threads()   # a driver's thread started in the loop: the loop's priority
            rate = (t - report["t"]) / (now - report["wall"])
            out(f"run: t = {t:.2f} s, {rate:.2f}x real time")
            print_events(context)
            report["wall"], report["t"] = now, t
        if (stop is not None and stop.is_set()) or (stopping.requested() and logged_samples(teleop, context) >= 2):
            return EventStatus.ReachedTermination(None, "stopped")
        return EventStatus.Succeeded()

    def print_events(context):
        """The safety events since the last call, a line each (the session log has them all)."""
        if teleop.safety_events is None:
            return
        events = teleop.safety_events.events(context)
        for event in events[report["events"]:]:
            out(f"run: event at t = {event.t:.3f} s: {event.kind}: {event.cause}")
        report["events"] = len(events)

    simulator.set_monitor(monitor)
    end = math.inf if duration is None else duration
    stopped_by = "end of run"
    grant = None
    start = time.perf_counter()
    try:
        grant = realtime.enter_config(scenario.realtime, "realtime", out)   # the Diagram built: frozen with it
        simulator.Initialize()
        if grant is not None:
            grant.adopt_new_threads()   # those the devices started as the Diagram initialized
        simulator.ResetStatistics()
        pacing["wall"] = pacing["last_wall"] = time.perf_counter()
        pacing["t"] = pacing["last_t"] = simulator.get_context().get_time()
        pacing["instructions"] = instructions()
        simulator.AdvanceTo(min(warmup, end))
        # Stopped during the warm-up (the arm held all along): the stop's path below, with the
        # log of what ran; a warm-up cut short has too few steps to judge the headroom.
        if not (stopping.requested() or (stop is not None and stop.is_set())):
            # The second half of the warm-up: its first ticks are a fresh process's slow ones (first
            # calls, caches), which the warm-up is there to keep out of the check.
            warm = steps[:pacing["n"]]
            warm = warm[warm[:, 0] >= warm[-1, 0] / 2] if len(warm) else warm
            ok, line = headroom(tick_costs(warm[:, :2], period), period, scenario.realtime.max_step_fraction)
            warm_instructions = tick_costs(warm[:, [0, 2]], period)
            if not ok and (status_monitor is None or clock is not None):
                # Only an arm on the wall clock runs each command until the next one: a simulated
                # arm, or one in lockstep with the caller's clock, is not moved by a slow tick.
                ok, line = True, line.replace("; not starting:", "; (not enforced: no arm on the wall clock)")
            elif not ok and not scenario.realtime.check_headroom:
                ok, line = True, line.replace("; not starting:", f"; {HEADROOM_NOT_ENFORCED}")
            out(line)
            pacing["n"] = 0
            if not ok:
                stopped_by = ("not started: the step does not fit the control period"
                              + (" (the arm was held: nothing was moved)" if status_monitor is not None else ""))
            else:
                if status_monitor is not None:
                    pacing["status_context"] = status_monitor.GetMyContextFromRoot(simulator.get_context())
                pacing["armed"] = True
                simulator.ResetStatistics()   # pace from the end of the warm-up
                pacing["wall"], pacing["t"] = time.perf_counter(), simulator.get_context().get_time()
                pacing["instructions"] = instructions()
                simulator.AdvanceTo(end)
        if stopping.requested() and simulator.get_context().get_time() < end:
            stopped_by = stopping.reason(simulator.get_context().get_time())
        elif stop is not None and stop.is_set():
            stopped_by = "interrupted"
    except KeyboardInterrupt:  # Ctrl-C where uadt_drake.stopping is not installed
        stopped_by = "interrupted"
    except RuntimeError as e:
        stopped_by = f"device error: {faults[0] if faults else e}"
    finally:
        wall = time.perf_counter() - start
        print_events(simulator.get_context())
        if pacing.get("armed") and pacing["n"]:
            kept = steps[:min(pacing["n"], STEP_RECORD)]
            kept = kept[np.argsort(kept[:, 0], kind="stable")]
            costs = tick_costs(kept[:, :2], period)
            if len(costs):
                out(f"run: step {np.median(costs) * 1e6:.0f} us median, {np.percentile(costs, 99) * 1e6:.0f} us p99 "
                    f"over {len(costs)} ticks after the warm-up; {pacing['overruns']} controller overruns")
                out(instruction_line(warm_instructions, tick_costs(kept[:, [0, 2]], period)))
        stamp = None if publisher is None else (lambda: publisher.clock(simulator.get_context()))
        for line in shutdown(scenario, teleop, stamp):   # the arm stopped first, then the rest
            out(line)
        if grant is not None:
            grant.restore()
            out(f"realtime: restored; the collector then freed {realtime.cyclic_garbage()} objects the loop "
                f"left in cycles")
    out(f"stopped: {stopped_by}")
    if stopped_by.startswith("not started"):
        return 2
    if teleop.loggers and simulator.get_context().get_time() > 0:
        log = collect_log(teleop, simulator.get_context())
        log["stop_reason"] = np.array(stopped_by)
        summary = summarize(log, wall)
        rcm = (f"RCM error max {summary['rcm_error_max_mm']:.3f} mm" if summary["rcm_latched"]
               else "no RCM error (the pedals never engaged, so the RCM never latched)")
        out(f"log {save_log(log, log_path)}: {summary['duration_s']:.2f} s at {summary['realtime_factor']:.2f}x real time, "
            + rcm)
    if stopped_by.startswith("stopped by"):
        return stopping.exit_code()
    return 0 if stopped_by in ("end of run", "interrupted") else 1
