"""The real-time process (uadt_drake/realtime.py) granted and refused, ``run``'s headroom check,
and the stall bound: ``run`` stopped with SIGSTOP mid-motion against ``panda-sim-driver``."""

import json
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import uuid

import lcm
import numpy as np
import pytest
from drake import lcmt_panda_command, lcmt_panda_status

from uadt_drake import realtime
from uadt_drake.hardware_run import headroom, instruction_line
from uadt_drake.validation.bench import INSTRUCTION_LINE

from conftest import write_session

CLI = [sys.executable, "-m", "uadt_drake.cli"]


def _refused_child():
    """In the child, before it runs: no CAP_SYS_NICE or CAP_IPC_LOCK (dropped from the bounding
    set, so that root loses them at exec; a user without them loses nothing), RLIMIT_RTPRIO 0
    and RLIMIT_MEMLOCK 64 kB: the kernel then refuses SCHED_FIFO (EPERM) and mlockall of a
    Python process (ENOMEM), as it does for a user without libfranka's limits.conf lines."""
    import ctypes
    import resource

    libc = ctypes.CDLL(None, use_errno=True)
    PR_CAPBSET_DROP, CAP_IPC_LOCK, CAP_SYS_NICE = 24, 14, 23   # <linux/prctl.h>, <linux/capability.h>
    for cap in (CAP_SYS_NICE, CAP_IPC_LOCK):
        libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0)
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (65536, 65536))


PROBE = textwrap.dedent("""
    import os, sys
    from uadt_drake import realtime
    grant = realtime.enter(priority=10, lock_memory=True, freeze_gc=False)
    print(grant.line())
    print("policy", os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK)
""")


def test_a_refused_real_time_process_says_what_was_refused_and_how_to_grant_it():
    """A real refusal by the kernel, in a child that lacks the capabilities and limits."""
    done = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=60,
                          preexec_fn=_refused_child)
    assert done.returncode == 0, done.stderr
    line, policy = done.stdout.splitlines()
    assert line.startswith("realtime: nothing granted; SCHED_FIFO priority 10 refused (EPERM"), line
    assert "RLIMIT_RTPRIO is 0" in line and "CAP_SYS_NICE" in line and "rtprio 99" in line and "limits.conf" in line
    assert "memory lock refused (" in line and "RLIMIT_MEMLOCK is 64 kB" in line and "CAP_IPC_LOCK" in line
    assert policy == f"policy {os.SCHED_OTHER}"                 # left as it was


def test_the_interactive_scenarios_ask_for_a_cfs_weight_and_a_refusal_says_how_to_grant_it():
    """The browser console's scenarios choose ``scheduler: nice`` (not SCHED_FIFO, which starves
    the browser); refused by the kernel, in the child of the test above, the line says so."""
    probe = ("from uadt_drake import realtime; from uadt_drake.config import load_scenario; "
             "import os; realtime.enter_config(load_scenario('interactive').realtime, 'realtime'); "
             "print('nice', os.getpriority(os.PRIO_PROCESS, 0), 'policy', os.sched_getscheduler(0))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60,
                          preexec_fn=_refused_child)
    assert done.returncode == 0, done.stderr
    line, state = done.stdout.splitlines()[-2:]
    assert line.startswith("realtime: garbage collector frozen ("), line
    assert "; nice -15 refused (EACCES" in line and "RLIMIT_NICE is 0" in line and "CAP_SYS_NICE" in line, line
    assert "SCHED_FIFO" not in line.split(";")[0]
    assert state == f"nice 0 policy {os.SCHED_OTHER}"


def test_a_granted_cfs_weight_is_on_every_thread_and_restored_after():
    """(As root or with CAP_SYS_NICE.) ``nice``: every thread at that nice value under the ordinary
    scheduler, a child process at nice 0 (SCHED_RESET_ON_FORK); restore puts all back."""
    if os.geteuid() != 0:
        pytest.skip("needs root (a nice value below 0 and its restoring need CAP_SYS_NICE)")
    idle = threading.Event()
    worker = threading.Thread(target=idle.wait, daemon=True)
    worker.start()
    try:
        grant = realtime.enter(priority=None, nice=-10, lock_memory=False, freeze_gc=False)
        try:
            assert grant.line() == "realtime: nice -10 (CFS weight, not SCHED_FIFO)"
            for tid in (0, worker.native_id):
                assert os.getpriority(os.PRIO_PROCESS, tid) == -10
                assert os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK == os.SCHED_OTHER
            child = subprocess.run([sys.executable, "-c", "import os; print(os.getpriority(os.PRIO_PROCESS, 0))"],
                                   capture_output=True, text=True, timeout=30)
            assert child.stdout.strip() == "0"
        finally:
            grant.restore()
        assert [os.getpriority(os.PRIO_PROCESS, tid) for tid in (0, worker.native_id)] == [0, 0]
        assert [os.sched_getscheduler(tid) for tid in (0, worker.native_id)] == [os.SCHED_OTHER] * 2
    finally:
        idle.set()


ENDED_THREAD = """
import os, sys, threading
from uadt_drake import realtime
ended = threading.Thread(target=lambda: None)
ended.start()
ended.join()
listed = realtime._threads()
# /proc/self/task as it was read a moment before that thread exited: it is listed, and gone.
realtime._threads = lambda: listed + [ended.native_id]
grant = realtime.enter(priority=int(sys.argv[1]) or None, nice=int(sys.argv[2]), lock_memory=False, freeze_gc=False)
print(grant.line())
print(os.getpriority(os.PRIO_PROCESS, 0), os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK)
"""


@pytest.mark.parametrize("priority, nice", [(0, 5), (1, -10)])
def test_a_thread_that_ends_during_the_grant_is_not_a_refusal(priority, nice):
    """A thread listed in /proc/self/task may exit before its turn (ESRCH: a loaded machine's
    start-up, a test suite's threads): the others still get the grant, and nothing is reported
    refused. In its own process (a nice value above 0 cannot be undone without privileges);
    SCHED_FIFO and a nice value below 0 as root or with CAP_SYS_NICE."""
    if (priority or nice < 0) and os.geteuid() != 0:
        pytest.skip("needs root (SCHED_FIFO and a nice value below 0 need CAP_SYS_NICE)")
    done = subprocess.run([sys.executable, "-c", ENDED_THREAD, str(priority), str(nice)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    line, (got_nice, policy) = done.stdout.splitlines()[0], map(int, done.stdout.splitlines()[1].split())
    assert "refused" not in line, line
    if priority:
        assert line.startswith(f"realtime: SCHED_FIFO priority {priority}"), line
        assert policy == os.SCHED_FIFO
    else:
        assert line == f"realtime: nice {nice} (CFS weight, not SCHED_FIFO)"
        assert (got_nice, policy) == (nice, os.SCHED_OTHER)


def test_fifo_loop_puts_only_the_loops_thread_on_fifo_and_its_cpus():
    """(As root or with CAP_SYS_NICE.) ``scheduler: fifo_loop``: the calling thread SCHED_FIFO on the
    CPU set, the other threads (a web server's) ordinary at the nice value on every CPU."""
    if os.geteuid() != 0:
        pytest.skip("needs root (SCHED_FIFO needs CAP_SYS_NICE)")
    from uadt_drake.config import Realtime

    idle = threading.Event()
    worker = threading.Thread(target=idle.wait, daemon=True)
    worker.start()
    lines = []
    try:
        grant = realtime.enter_config(Realtime(scheduler="fifo_loop", priority=1, cpus=[0], lock_memory=False),
                                      "realtime", lines.append)
        try:
            assert lines[0].startswith("realtime: SCHED_FIFO priority 1 on the loop's thread, CPUs 0 on the loop's "
                                       "thread, nice -10 on the other threads, garbage collector frozen"), lines
            loop = threading.get_native_id()
            assert os.sched_getscheduler(loop) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
            assert os.sched_getaffinity(loop) == {0}
            assert os.sched_getscheduler(worker.native_id) & ~os.SCHED_RESET_ON_FORK == os.SCHED_OTHER
            assert os.getpriority(os.PRIO_PROCESS, worker.native_id) == -10
            assert os.sched_getaffinity(worker.native_id) == set(range(os.cpu_count()))
        finally:
            grant.restore()
        for tid in (threading.get_native_id(), worker.native_id):
            assert os.sched_getscheduler(tid) == os.SCHED_OTHER and os.getpriority(os.PRIO_PROCESS, tid) == 0
    finally:
        idle.set()


def test_the_granted_process_is_fifo_on_every_thread_and_restored_after():
    """(Run as root, or with CAP_SYS_NICE and CAP_IPC_LOCK; otherwise the test above is the
    behaviour.) Every thread, the one started before too, runs SCHED_FIFO at the priority; a
    child process starts as an ordinary one (SCHED_RESET_ON_FORK); restore puts all back."""
    if os.geteuid() != 0:
        grant = realtime.enter(priority=1, lock_memory=False, freeze_gc=False)
        assert grant.priority is None and "refused" in grant.line()
        return
    import gc

    idle = threading.Event()
    worker = threading.Thread(target=idle.wait, daemon=True)
    worker.start()
    try:
        grant = realtime.enter(priority=1, lock_memory=True, cpus=[0])
        try:
            assert grant.line() == ("realtime: SCHED_FIFO priority 1, memory locked, CPUs 0, garbage collector "
                                    f"frozen ({grant.gc_frozen} objects) and off in the loop")
            for tid in (0, worker.native_id):
                assert os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
                assert os.sched_getparam(tid).sched_priority == 1
            assert os.sched_getaffinity(worker.native_id) == {0}
            assert not gc.isenabled() and grant.gc_frozen > 1000
            child = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                                   capture_output=True, text=True, timeout=30)
            assert child.stdout.strip() == str(os.SCHED_OTHER)
        finally:
            grant.restore()
        for tid in (0, worker.native_id):
            assert os.sched_getscheduler(tid) == os.SCHED_OTHER
        assert gc.isenabled() and gc.get_freeze_count() == 0
        assert os.sched_getaffinity(0) == set(range(os.cpu_count()))
    finally:
        idle.set()


def test_a_thread_started_after_the_grant_is_given_the_loops_priority_by_adopt():
    """SCHED_RESET_ON_FORK makes every new task ordinary, threads too: a driver's thread started
    after the grant (EPOS4's supervisor, at the simulation's start) would take the interpreter
    lock as an ordinary thread and, preempted by ordinary processes, hold the SCHED_FIFO loop
    back. ``adopt_new_threads`` gives it what the process was granted, once; restore undoes it."""
    grant = realtime.enter(priority=1, lock_memory=False, freeze_gc=False, cpus=[0])
    idle = threading.Event()
    try:
        worker = threading.Thread(target=idle.wait, daemon=True)
        worker.start()
        if grant.priority is None:   # not root, no CAP_SYS_NICE: nothing to give
            assert grant.adopt_new_threads() == 0
            assert os.sched_getscheduler(worker.native_id) == os.SCHED_OTHER
            return
        assert os.sched_getscheduler(worker.native_id) == os.SCHED_OTHER
        assert grant.adopt_new_threads() == 1 and grant.adopt_new_threads() == 0
        assert os.sched_getscheduler(worker.native_id) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
        assert os.sched_getparam(worker.native_id).sched_priority == 1
        assert os.sched_getaffinity(worker.native_id) == {0}
    finally:
        grant.restore()
        idle.set()
    assert os.sched_getscheduler(worker.native_id) == os.SCHED_OTHER


def _cpu_latency_request_us():
    """The kernel's aggregate PM QoS CPU latency request (reading /dev/cpu_dma_latency gives it)."""
    with open(realtime.CPU_DMA_LATENCY, "rb") as f:
        return int.from_bytes(f.read(4), sys.byteorder, signed=True)


def test_the_cpus_are_held_out_of_idle_states_while_granted_and_released_after():
    """hold_cpus_awake: 0 µs written to /dev/cpu_dma_latency, held while the grant lasts (the
    kernel's aggregate request reads 0), released by restore; refused with how to grant it
    where the file cannot be written."""
    before = _cpu_latency_request_us() if os.access(realtime.CPU_DMA_LATENCY, os.R_OK) else None
    grant = realtime.enter(priority=None, lock_memory=False, freeze_gc=False, hold_cpus_awake=True)
    try:
        if not grant.cpus_awake:
            assert "CPUs held out of idle states refused (" in grant.line() and "udev rule" in grant.line()
            return
        assert grant.line() == "realtime: CPUs held out of idle states (/dev/cpu_dma_latency 0)"
        assert _cpu_latency_request_us() == 0
    finally:
        grant.restore()
    assert _cpu_latency_request_us() == before


def test_run_refuses_a_slower_rate_for_an_arm_on_the_wall_clock(tmp_path):
    """``--realtime-rate`` below 1 is for an arm in lockstep with the run's stamps: a real arm
    runs each command for a control period of the wall clock. Refused before any device is
    opened (no device of the hardware scenario is on this host: a check would say missing)."""
    run = subprocess.run(CLI + ["run", "--scenario", "hardware", "--realtime-rate", "0.5", "--log",
                                str(tmp_path / "run.npz")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stdout + run.stderr
    assert "--realtime-rate 0.5 needs --lockstep-origin-us" in run.stdout + run.stderr
    assert "haptic: " not in run.stdout and not (tmp_path / "run.npz").exists()


def test_headroom_names_the_control_period_that_would_fit():
    period = 0.001
    costs = np.r_[np.full(900, 300e-6), np.full(100, 950e-6)]    # p99 950 us: 95 % of the period
    ok, line = headroom(costs, period, 0.8)
    assert not ok
    assert "300 us median, 950 us p99 over 1000 warm-up ticks, against the 1000 us control period" in line
    assert "not starting" in line and "robot.control_period 0.0012 would fit" in line   # 950 / 0.8 = 1188 us
    ok, line = headroom(np.full(1000, 300e-6), period, 0.8)
    assert ok and "not starting" not in line


def test_the_step_is_counted_in_instructions_and_the_bench_reads_the_count():
    """``run``'s closing line gives the step's user-space instructions in the warm-up and after
    it, the figure two versions compare on where the host's speed varies; the bench parses it;
    a kernel that refuses the counter is said, not printed as numbers."""
    warm, after = np.r_[np.full(90, 1.7e6), np.full(10, 2.5e6)], np.r_[np.full(90, 1.8e6), np.full(10, 2.2e6)]
    line = instruction_line(warm, after)
    assert "warm-up 1700 k median, 2500 k p99; after 1800 k median, 2200 k p99" in line, line
    counted = INSTRUCTION_LINE.search(line)
    assert counted and counted.groups() == ("1700", "2500", "1800", "2200")
    refused = instruction_line(np.full(10, np.nan), np.full(10, np.nan))
    assert "not counted" in refused and INSTRUCTION_LINE.search(refused) is None


# ------------------------------------------------------------------ run against the driver
def _bus():
    return f"udpm://239.255.76.67:{7700 + secrets.randbelow(250)}?ttl=0"


def _driver(url, command, status, *flags):
    # Its output to a file, not a pipe read only at the end: a pipe that fills (64 kB) blocks
    # the driver's next print, and a blocked driver sends no status.
    printed = tempfile.TemporaryFile("w+")
    process = subprocess.Popen(CLI + ["panda-sim-driver", "--lcm-url", url, "--command-channel", command,
                                      "--status-channel", status, "--duration", "120", *flags],
                               stdout=printed, stderr=subprocess.STDOUT, text=True)
    process.printed = printed   # (read by _stop)
    return process


def _scenario_file(tmp_path, url, command, status, csv, extra="", status_loss_timeout=0.1):
    path = tmp_path / "run.yaml"
    path.write_text(
        f"haptic: !ScriptedHaptic {{file: {csv}}}\n"
        "pedals: !ScriptedPedals {}\n"
        f"panda: !LcmPanda {{command_channel: {command}, status_channel: {status}, min_status_rate: 0.0, "
        f"status_loss_timeout: {status_loss_timeout}}}\n"
        f"lcm_buses: {{default: {{lcm_url: '{url}'}}}}\n" + extra)
    return path


def _stop(process):
    """Ends ``process``; its output (from its pipe, or from the file ``_driver`` gave it)."""
    if process.poll() is None:
        process.terminate()
    try:
        output = process.communicate(timeout=60)[0]
        killed = ""
    except subprocess.TimeoutExpired:
        process.kill()
        output = process.communicate()[0]
        killed = "\n(killed: it did not end within 60 s of SIGTERM)"
    printed = getattr(process, "printed", None)
    if printed is not None:   # its output went to the file _driver gave it
        printed.seek(0)
        output = printed.read()
    return (output or "") + killed


def test_run_refuses_to_start_when_the_tick_does_not_fit_and_nothing_moves(tmp_path):
    """A budget no tick can fit (0.1 % of the shortest control period, 0.5 ms): the warm-up measures the tick, ``run`` prints
    its median and p99, names the period that would fit and exits 2; every command it sent was
    zero velocity (the arm was held through the warm-up)."""
    url, tag = _bus(), uuid.uuid4().hex[:8]
    command, status = f"RT_CMD_{tag}", f"RT_STATUS_{tag}"
    csv = write_session(tmp_path / "s.csv", [dict(t=0.0, vy=0.05, pedal=1.0), dict(t=60.0, vy=0.05, pedal=1.0)])
    # The driver's status may be 1 s late (not the default 0.1 s): this test is about the
    # headroom check, which a loaded host's late status must not pre-empt (the CI's host once
    # ended the warm-up on "panda: no status for 0.100 s" instead).
    scenario = _scenario_file(tmp_path, url, command, status, csv,
                              "robot: {control_period: 0.0005}\nrealtime: {max_step_fraction: 0.001}\n",
                              status_loss_timeout=1.0)
    driver = _driver(url, command, status)
    bus = lcm.LCM(url)
    commands = []
    bus.subscribe(command, lambda _, data: commands.append(lcmt_panda_command.decode(data)))
    stop = threading.Event()
    listener = threading.Thread(target=lambda: [bus.handle_timeout(20) for _ in iter(stop.is_set, True)], daemon=True)
    listener.start()
    try:
        run = subprocess.run(CLI + ["run", "--scenario", str(scenario), "--duration", "5", "--log",
                                    str(tmp_path / "run.npz")], capture_output=True, text=True, timeout=120)
    finally:
        stop.set()
        listener.join(5)
        _stop(driver)
    assert run.returncode == 2, run.stdout + run.stderr
    assert "realtime: " in run.stdout
    line = next(line for line in run.stdout.splitlines() if line.startswith("run: step "))
    assert "against the 500 us control period" in line and "not starting" in line and "would fit" in line
    assert "stopped: not started: the step does not fit the control period (the arm was held" in run.stdout
    # Commands came (so that "all zero" says something), and every one held the arm. How many
    # this side's socket takes varies: a listener descheduled on a loaded machine loses UDP
    # datagrams (60 of the warm-up's arrived beside two CPU-bound processes once).
    assert len(commands) >= 10 and all(not any(c.joint_velocity) for c in commands), len(commands)


_PLANT = []


def _tip_positions(statuses):
    from uadt_drake.station import TIP_FRAME, make_controller_plant

    if not _PLANT:
        plant = make_controller_plant()
        _PLANT.extend((plant, plant.CreateDefaultContext(), plant.GetFrameByName(TIP_FRAME)))
    plant, context, frame = _PLANT
    tips = []
    for status in statuses:
        plant.SetPositions(context, status.joint_position)
        tips.append(frame.CalcPoseInWorld(context).translation().copy())
    return np.array(tips)


def stall_motion(tmp_path, *driver_flags, stall=0.1):
    """``run`` against ``panda-sim-driver`` (``driver_flags``), the tip driven at about 11 mm/s;
    once it moves, ``run`` is stopped (SIGSTOP) for ``stall`` s. Returns (the tip's motion from
    the stop to 0.3 s after it resumed, m; its speed before the stop, m/s; run's output)."""
    url, tag = _bus(), uuid.uuid4().hex[:8]
    command, status = f"STALL_CMD_{tag}", f"STALL_STATUS_{tag}"
    # The hand pulling back and pushing in, 1.6 s each way: the tip withdraws along the
    # laryngoscope and comes back at about 11 mm/s (up to 18 mm of the 30 mm it can withdraw).
    # The pedals are let go for 0.15 s at each turn: a fresh press each time, so that an
    # overrun of a loaded host (which latches the gate) does not end the motion for good.
    rows = [dict(t=0.0)]
    for k in range(30):
        rows += [dict(t=1.0 + 1.6 * k), dict(t=1.15 + 1.6 * k, vx=0.06 if k % 2 == 0 else -0.06, pedal=1.0)]
    csv = write_session(tmp_path / "s.csv", rows)
    # A 2 ms control period (the driver's command expiry, 20 ms, is what bounds the motion, at
    # any period), and the status 0.5 s late at most (the stall is 0.1 s): at 1 kHz the CI's
    # host, whose step took 1.1-1.8 ms, never kept time, so the gate never engaged.
    scenario = _scenario_file(tmp_path, url, command, status, csv,
                              "realtime: {check_headroom: false}\nrobot: {control_period: 0.002}\n",
                              status_loss_timeout=0.5)
    _tip_positions([])   # the plant built before the run starts
    driver = _driver(url, command, status, *driver_flags)
    bus = lcm.LCM(url)
    statuses = []
    # No bound on the queue (LCM's default keeps 30 and drops what comes after): beside two
    # CPU-bound processes and run and the driver at SCHED_FIFO, this process is held back
    # for over 0.1 s at a time, and had lost the statuses after the stall (gaps of 0.15-0.43 s).
    bus.subscribe(status, lambda _, data: statuses.append(lcmt_panda_status.decode(data))).set_queue_capacity(0)
    printed = tempfile.TemporaryFile("w+")   # (not a pipe read only at the end: a full one blocks run)
    run = subprocess.Popen(CLI + ["run", "--scenario", str(scenario), "--duration", "40", "--log",
                                  str(tmp_path / "run.npz")], stdout=printed, stderr=subprocess.STDOUT, text=True)

    def run_output():
        printed.seek(0)
        return printed.read()
    try:
        def speed_over(seconds):
            recent = [s for s in statuses[-2000:] if s.utime >= statuses[-1].utime - seconds * 1e6]
            if len(recent) < 10:
                return 0.0
            tips = _tip_positions([recent[0], recent[-1]])
            return np.linalg.norm(tips[1] - tips[0]) / ((recent[-1].utime - recent[0].utime) * 1e-6)

        deadline = time.monotonic() + 90
        moving = False
        while time.monotonic() < deadline and run.poll() is None:
            end = time.monotonic() + 0.05
            while time.monotonic() < end:
                bus.handle_timeout(5)
            if statuses and speed_over(0.05) > 1e-2:   # engaged, at speed
                moving = True
                break
        if run.poll() is not None:
            raise AssertionError(f"run ended (exit {run.returncode}) before the tip moved: {run_output()[-2000:]}")
        assert moving, "the tip never moved"
        speed = speed_over(0.05)
        run.send_signal(signal.SIGSTOP)
        stopped_at = time.time()
        end = time.monotonic() + stall
        while time.monotonic() < end:
            bus.handle_timeout(5)
        run.send_signal(signal.SIGCONT)
        resumed_at = time.time()
        # Until a status stamped 0.3 s after the resumption is in (this process, on a loaded
        # host, may take them in late), 20 s at most.
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not (statuses and statuses[-1].utime >= (resumed_at + 0.3) * 1e6):
            bus.handle_timeout(5)
    finally:
        run.send_signal(signal.SIGCONT)
        try:
            run.wait(3.0)   # (a run that ended on its own, a lost status, is still writing its log)
        except subprocess.TimeoutExpired:
            pass
        _stop(run)
        output = run_output()
        driver_ended = driver.poll()
        driver_output = _stop(driver)
    window = [s for s in statuses if stopped_at * 1e6 <= s.utime <= (resumed_at + 0.3) * 1e6]
    if not (window and window[-1].utime >= (resumed_at + 0.25) * 1e6):
        utimes = np.array([s.utime for s in statuses if s.utime >= stopped_at * 1e6]) * 1e-6 - resumed_at
        gaps = np.diff(utimes)
        raise AssertionError(
            f"no status around the stall: {len(utimes)} statuses from the stop, stamped "
            f"{utimes[:1]}..{utimes[-1:]} s from the resumption, largest gap {gaps.max() if len(gaps) else None} s "
            f"at {utimes[np.argmax(gaps)] if len(gaps) else None} s; the driver "
            f"{'still running' if driver_ended is None else f'had ended (exit {driver_ended})'}: "
            f"{driver_output[-1500:]}\nrun: {output[-1500:]}")
    tips = _tip_positions(window)
    return float(np.linalg.norm(tips - tips[0], axis=1).max()), speed, output


def test_a_stall_of_run_moves_the_tool_at_most_half_a_millimetre(tmp_path):
    """The bring-up's --expire_sec 0.02 (panda-sim-driver's default): drake-franka-driver keeps
    the last command until its utime is 20 ms old, then commands zero (filtered out by
    libfranka's 30 Hz low-pass). ``run`` stopped 100 ms mid-motion at about 11 mm/s: the tool
    moves at most 0.5 mm (at the old 0.1 s it runs on for 0.1 s: about 1.2 mm). When ``run``
    resumes it is 100 ms behind the wall clock: a controller overrun, the arm stays stopped."""
    motion, speed, output = stall_motion(tmp_path)
    assert speed > 8e-3, speed                       # it was moving (about 11 mm/s) when stopped
    assert motion <= 0.5e-3, (motion, speed)
    # run saw its stall: a controller overrun (or, past the status-loss timeout, the arm's
    # status as lost: then it ended and sent zero velocity).
    log = np.load(tmp_path / "run.npz")
    assert (any(cause.startswith("controller overrun: the Diagram was") for cause in log["events_cause"])
            or "stopped: device error: panda: no status" in output), output
    # Its closing lines count the step's instructions (where the kernel allows the counter).
    if realtime.instruction_counter() is not None:
        assert INSTRUCTION_LINE.search(output), output


def test_bench_run_reads_what_run_prints(tmp_path):
    """``uadt-drake bench --run``, as a user runs it (its own process, ``run`` and
    ``panda-sim-driver`` as two more): the figures it reports are read from ``run``'s own
    lines (a line that changed would read as NaN), and ``--scenario-text`` reaches ``run``:
    here the 2 ms control period."""
    out = tmp_path / "run.json"
    done = subprocess.run(CLI + ["bench", "--run", "--duration", "1.5", "--json", str(out), "--scenario-text",
                                 "{robot: {control_period: 0.002}}"],
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout + done.stderr
    figures = json.loads(out.read_text())
    assert figures["control_period_us"] == 2000, f"{figures}\n{done.stdout}"
    assert figures["headroom_check"] in ("passed", "would refuse to start")
    assert np.isfinite(figures["tick_us_median_warmup"]) and np.isfinite(figures["tick_us_median"]), figures
    if realtime.instruction_counter() is not None:
        # A tick of the whole loop is hundreds of thousands of instructions (the controller
        # chain alone is more than 10 times the floor's 50 000).
        assert figures["tick_instructions_k_median_warmup"] > 100 and figures["tick_instructions_k_median"] > 100
    assert np.isfinite(figures["path_deviation_max_mm"]), figures
