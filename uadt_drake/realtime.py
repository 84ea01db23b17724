"""A real-time process, set up as real-time robotics sets one up.

libfranka runs its control thread at the highest SCHED_FIFO priority and warns when it cannot
(its documentation, "Setting up the Real-Time Kernel", section "Allowing Real-Time
Permissions": a ``realtime`` group with ``rtprio 99`` and ``memlock`` limits in
/etc/security/limits.conf). The same is done here for the processes that keep a 1 kHz loop
(``run``, ``panda-sim-driver``, ``surgeon-bridge``, ``sim --interactive``):

- every thread of the process to SCHED_FIFO at ``priority`` (``os.sched_setscheduler``; with
  SCHED_RESET_ON_FORK, so a child process, an lcm-logger or a browser, starts as an ordinary
  one). The kernel's real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % of
  each second by default) still leaves the rest of the machine a share of every CPU;
- the memory locked (``mlockall(MCL_CURRENT | MCL_FUTURE)`` on libc, by ctypes): no page of
  the process is paged out, and its pages are faulted in now, not in the loop;
- Python's garbage collector frozen (``gc.freeze``: what exists when the Diagram is built is
  never scanned again) and disabled while the loop runs: no collection pause in the loop.
  The loop makes no cyclic garbage: after 16 s and 60 s runs of ``run`` against
  ``panda-sim-driver`` the collector, enabled again, freed 0 objects (``run`` prints it:
  ``cyclic_garbage``). So no collection is made during the run, not even a bounded one while
  the gate is disengaged; the collector is enabled again when the loop ends;
- optionally a CPU set (``os.sched_setaffinity``);
- threads started later (a driver's, once the simulation starts) given the same, by
  ``Grant.adopt_new_threads`` (``run`` calls it once a second): SCHED_RESET_ON_FORK makes them
  ordinary, and an ordinary thread that holds the interpreter lock while ordinary processes
  preempt it holds the SCHED_FIFO loop back (the rig's step, beside two CPU-bound processes:
  2.5-3.1 ms median before, 1.3 ms after);
- optionally, the CPUs kept out of their idle states (``hold_cpus_awake``: 0 µs written to
  /dev/cpu_dma_latency, the kernel's PM QoS interface, the file held open while the loop runs;
  the kernel's Documentation/power/pm_qos_interface.rst; rt-tests' cyclictest does the same).
  A loop that sleeps between ticks otherwise pays the CPU's wake from idle on each one: on this
  project's 2-core virtual machine (cpuidle driver haltpoll) a SCHED_FIFO thread sleeping to
  each 1 ms woke 57 µs late at the median and 1726 µs at p99; with the request, 19 and 49 µs.

Or, for a simulation that shares the machine with the surgeon's input (``sim --interactive``
and its browser on the same 2-core host), a CFS weight instead of SCHED_FIFO (``nice``: every
thread at that nice value, with SCHED_RESET_ON_FORK; the same CAP_SYS_NICE / ``rtprio``-class
grant lowers a nice value below 0, RLIMIT_NICE otherwise). At nice -10 a thread weighs 9548
against an ordinary one's 1024, at nice -15 29154 (the kernel's sched_prio_to_weight), so with
two CPU-bound processes and a browser's threads beside it the simulation gets nearly all of a
CPU whenever it needs it (the console's scenarios take -15: at -10 the browser's several
threads together still took the simulation below real time at times) while the browser keeps a
share of every CPU; SCHED_FIFO instead runs the simulation whenever it is runnable, and a
simulation that needs all of a CPU starves the browser that feeds it (measured: posts 1.35 s
late, the gate engaged 29 % of the time the pedals were held).

``enter(...)`` does it and returns a ``Grant``: what was granted, one line for the start-up
(``Grant.line``) that, when something was refused, says how to grant it; ``Grant.restore()``
puts the process back (the in-process callers: tests, the browser console's server).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import errno
import gc
import os
import platform
import resource
import sys
import threading

MCL_CURRENT, MCL_FUTURE = 1, 2   # <sys/mman.h> on Linux

HOW_TO_GRANT_PRIORITY = ("run as root, give the interpreter CAP_SYS_NICE (setcap cap_sys_nice+ep), or allow the "
                         "user real-time priorities as libfranka's set-up does: '@realtime - rtprio 99' in "
                         "/etc/security/limits.conf and the user in the group 'realtime' (log in again)")
HOW_TO_GRANT_MEMLOCK = ("run as root, give the interpreter CAP_IPC_LOCK, or raise the user's limit: "
                        "'@realtime - memlock unlimited' in /etc/security/limits.conf (libfranka's 102400 kB is "
                        "less than a pydrake process maps)")


@dataclasses.dataclass
class Grant:
    """What ``enter`` was granted. ``refused``: (what, why, how to grant it) for each refusal."""
    priority: int | None = None
    """The SCHED_FIFO priority granted, or None (the ordinary scheduler)."""
    nice: int | None = None
    """The nice value granted (the ordinary scheduler at that CFS weight), or None."""
    loop_only: bool = False
    """SCHED_FIFO and the CPU set on the loop's thread only (``nice`` on the others)."""
    memory_locked: bool = False
    cpus: tuple | None = None
    """The CPU set granted, or None (every CPU)."""
    gc_frozen: int | None = None
    """Objects moved to the collector's permanent generation, or None (the collector as it was)."""
    cpus_awake: bool = False
    """The PM QoS request of 0 µs CPU wake-up latency is held (/dev/cpu_dma_latency open)."""
    refused: list = dataclasses.field(default_factory=list)
    _previous: dict = dataclasses.field(default_factory=dict, repr=False)
    _known_threads: set = dataclasses.field(default_factory=set, repr=False)
    """The threads granted at ``enter`` or adopted since (``adopt_new_threads``)."""

    def line(self, who: str = "realtime") -> str:
        """The start-up line: what was granted and, for what was not, how to grant it."""
        granted = []
        loop = " on the loop's thread" if self.loop_only else ""
        if self.priority is not None:
            granted.append(f"SCHED_FIFO priority {self.priority}{loop}")
        if self.memory_locked:
            granted.append("memory locked")
        if self.cpus is not None:
            granted.append(f"CPUs {','.join(str(c) for c in self.cpus)}{loop}")
        if self.nice is not None:
            granted.append(f"nice {self.nice} on the other threads" if self.loop_only
                           else f"nice {self.nice} (CFS weight, not SCHED_FIFO)")
        if self.gc_frozen is not None:
            granted.append(f"garbage collector frozen ({self.gc_frozen} objects) and off in the loop")
        if self.cpus_awake:
            granted.append("CPUs held out of idle states (/dev/cpu_dma_latency 0)")
        text = f"{who}: " + (", ".join(granted) if granted else "nothing granted")
        for what, why, how in self.refused:
            text += f"; {what} refused ({why}): {how}"
        return text

    def adopt_new_threads(self) -> int:
        """Gives the threads started since ``enter`` (or the last call) what the process's
        threads were granted; returns how many. A thread started after ``enter`` is an
        ordinary one (SCHED_RESET_ON_FORK applies to every new task, threads too): one that
        takes the interpreter lock (a driver's supervisor polling its device) and is then
        preempted by ordinary processes holds a SCHED_FIFO loop back for a scheduler slice
        or more. ``run`` calls this after the start-up and once a second."""
        new = [tid for tid in _threads() if tid not in self._known_threads]
        self._known_threads.update(new)
        if not new or not (self.priority is not None or self.nice is not None):
            return 0
        adopted = 0
        for tid in new:
            try:
                if self.priority is not None and not self.loop_only:
                    os.sched_setscheduler(tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(self.priority))
                    if self.cpus is not None:
                        os.sched_setaffinity(tid, set(self.cpus))
                elif self.nice is not None:
                    if "nice" in self._previous:
                        self._previous["nice"][tid] = (os.getpriority(os.PRIO_PROCESS, tid), os.SCHED_OTHER)
                    os.setpriority(os.PRIO_PROCESS, tid, self.nice)
                else:
                    continue
                adopted += 1
            except OSError:   # the thread ended meanwhile
                pass
        return adopted

    def restore(self) -> None:
        """Puts the process back as it was before ``enter`` (every thread's scheduler, the memory
        lock, the CPU set, the collector)."""
        previous = self._previous
        if "policy" in previous:
            policy, param = previous["policy"]
            for tid in _threads():
                try:
                    os.sched_setscheduler(tid, policy, os.sched_param(param))
                except OSError:
                    pass
        if self.memory_locked:
            _libc().munlockall()
        if "nice" in previous:
            for tid, (value, policy) in previous["nice"].items():
                try:
                    os.sched_setscheduler(tid, policy, os.sched_param(0))
                    os.setpriority(os.PRIO_PROCESS, tid, value)
                except OSError:
                    pass
        if "cpus" in previous:
            for tid in _threads():
                try:
                    os.sched_setaffinity(tid, previous["cpus"])
                except OSError:
                    pass
        if "qos_fd" in previous:
            try:
                os.close(previous["qos_fd"])   # the request ends with the file
            except OSError:
                pass
        if self.gc_frozen is not None:
            gc.unfreeze()
            if previous.get("gc_enabled", True):
                gc.enable()
        self.priority, self.nice, self.memory_locked, self.cpus, self.gc_frozen = None, None, False, None, None
        self.cpus_awake = False
        self.loop_only = False
        self._previous = {}


_GONE = object()


def _if_alive(call, *args):
    """What ``call(*args)`` returns, a call on one thread (its id among ``args``), or ``_GONE``
    if that thread has ended: a thread listed in /proc/self/task may exit before its turn
    (ESRCH), and one that is gone needs no priority, which is not a refusal. Any other error
    (EPERM: not allowed) is raised."""
    try:
        return call(*args)
    except ProcessLookupError:
        return _GONE


def _threads() -> list[int]:
    """The thread ids of this process."""
    try:
        return [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


_LIBC = None


def _libc():
    global _LIBC
    if _LIBC is None:
        _LIBC = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    return _LIBC


def _error_name(code: int) -> str:
    return f"{errno.errorcode.get(code, code)}: {os.strerror(code)}"


def priority_refusal(error: OSError, priority: int) -> tuple[str, str, str]:
    """(what, why, how to grant it) for a refused ``sched_setscheduler`` (EPERM: neither root,
    nor CAP_SYS_NICE, nor an RLIMIT_RTPRIO of at least ``priority``)."""
    limit = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    why = _error_name(error.errno) + (f"; RLIMIT_RTPRIO is {limit}" if error.errno == errno.EPERM else "")
    return f"SCHED_FIFO priority {priority}", why, HOW_TO_GRANT_PRIORITY


def nice_refusal(error: OSError, nice: int) -> tuple[str, str, str]:
    """(what, why, how) for a refused nice value below 0 (EACCES/EPERM: neither root, nor
    CAP_SYS_NICE, nor an RLIMIT_NICE that allows it)."""
    limit = resource.getrlimit(resource.RLIMIT_NICE)[0]
    why = _error_name(error.errno) + f"; RLIMIT_NICE is {limit}"
    return f"nice {nice}", why, (HOW_TO_GRANT_PRIORITY.replace("rtprio 99", "rtprio 99', '@realtime - nice -20")
                                 .replace("real-time priorities", "real-time priorities and nice values"))


def memlock_refusal(code: int) -> tuple[str, str, str]:
    """(what, why, how) for a refused ``mlockall`` (EPERM, or ENOMEM: more than RLIMIT_MEMLOCK)."""
    limit = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
    shown = "unlimited" if limit == resource.RLIM_INFINITY else f"{limit // 1024} kB"
    return "memory lock", f"{_error_name(code)}; RLIMIT_MEMLOCK is {shown}", HOW_TO_GRANT_MEMLOCK


CPU_DMA_LATENCY = "/dev/cpu_dma_latency"


def enter(*, priority: int | None, lock_memory: bool = True, cpus=None, freeze_gc: bool = True,
          nice: int | None = None, loop_only: bool = False, hold_cpus_awake: bool = False) -> Grant:
    """Makes this process real-time as far as it is allowed to (see the module docstring) and
    says what it got. ``priority`` None: no SCHED_FIFO; ``nice`` (without ``priority``): the
    ordinary scheduler at that nice value instead; ``cpus`` None: every CPU. ``loop_only``: the
    SCHED_FIFO priority and the CPU set go to the calling thread (the loop's) only, and ``nice``
    to the process's other threads (a web server's, which must answer the page while the loop
    keeps its CPU). ``hold_cpus_awake``: the PM QoS request of 0 µs wake-up latency, held
    until ``restore``. Never raises for a refusal: each is reported in ``Grant.refused``."""
    grant = Grant()
    loop = [threading.get_native_id()]
    others = [tid for tid in _threads() if tid != loop[0]]
    rt_threads = loop if loop_only else _threads()
    if cpus is not None:
        wanted = set(int(c) for c in cpus)
        try:
            grant._previous["cpus"] = os.sched_getaffinity(0)
            for tid in rt_threads:
                _if_alive(os.sched_setaffinity, tid, wanted)
            grant.cpus = tuple(sorted(wanted))
        except OSError as e:
            grant.refused.append((f"CPU set {sorted(wanted)}", _error_name(e.errno),
                                  f"name CPUs of this machine (0..{os.cpu_count() - 1}) that this process may use"))
    grant.loop_only = loop_only and priority is not None
    if priority is not None:
        previous = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        try:
            for tid in rt_threads:
                _if_alive(os.sched_setscheduler, tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
            grant._previous["policy"] = previous
            grant.priority = priority
        except OSError as e:
            _reset_threads(previous)   # the threads set before the refusal
            grant.refused.append(priority_refusal(e, priority))
    if nice is not None and (priority is None or loop_only):
        previous_nice = {}
        try:
            for tid in (others if loop_only else _threads()):
                value = _if_alive(os.getpriority, os.PRIO_PROCESS, tid)
                if value is not _GONE and _if_alive(os.setpriority, os.PRIO_PROCESS, tid, nice) is not _GONE:
                    previous_nice[tid] = value
            policies = {}
            for tid in previous_nice:   # a child (a browser the simulation starts) at nice 0
                policy = _if_alive(os.sched_getscheduler, tid)
                if policy is not _GONE and _if_alive(os.sched_setscheduler, tid, os.SCHED_OTHER | os.SCHED_RESET_ON_FORK,
                                                    os.sched_param(0)) is not _GONE:
                    policies[tid] = policy & ~os.SCHED_RESET_ON_FORK
            grant._previous["nice"] = {tid: (previous_nice[tid], policy) for tid, policy in policies.items()}
            grant.nice = nice
            grant.loop_only = loop_only
        except OSError as e:
            for tid, value in previous_nice.items():
                try:
                    os.setpriority(os.PRIO_PROCESS, tid, value)
                except OSError:
                    pass
            grant.refused.append(nice_refusal(e, nice))
    if lock_memory:
        _prime_libraries()
        libc = _libc()
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            grant.memory_locked = True
        else:
            grant.refused.append(memlock_refusal(ctypes.get_errno()))
    if hold_cpus_awake:
        try:
            fd = os.open(CPU_DMA_LATENCY, os.O_WRONLY | os.O_CLOEXEC)
            try:
                os.write(fd, (0).to_bytes(4, sys.byteorder, signed=True))   # a binary s32, in µs
            except OSError:
                os.close(fd)
                raise
            grant._previous["qos_fd"] = fd
            grant.cpus_awake = True
        except OSError as e:
            grant.refused.append(("CPUs held out of idle states", _error_name(e.errno),
                                  f"run as root, or let this user write {CPU_DMA_LATENCY} (a udev rule); "
                                  "or realtime.hold_cpus_awake: false"))
    if freeze_gc:
        grant._previous["gc_enabled"] = gc.isenabled()
        gc.collect()
        gc.disable()
        gc.freeze()
        grant.gc_frozen = gc.get_freeze_count()
    grant._known_threads = set(_threads())   # granted above; later ones: adopt_new_threads
    return grant


def _prime_libraries() -> None:
    """Calls the numerical libraries the loop uses once, so that what they allocate on first
    use (OpenBLAS's work buffers: tens of MB) is allocated before the memory is locked, and
    faulted in with the rest now. Allocated after ``mlockall(MCL_FUTURE)``, it would be
    faulted in at the loop's first call (about 40 ms here, enough to look like a lost robot)."""
    import numpy as np

    matrix = np.eye(6) + 0.1
    try:
        from scipy.linalg import lapack

        lapack.dsyevd(matrix, compute_v=0)
    except ImportError:
        pass
    np.linalg.solve(matrix, np.ones(6))
    np.linalg.lstsq(np.ones((6, 7)), np.ones(6), rcond=None)
    np.linalg.svd(np.ones((6, 7)))


def _reset_threads(previous) -> None:
    policy, param = previous
    for tid in _threads():
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(param))
        except OSError:
            pass


def enter_config(config, who: str, out=print) -> Grant | None:
    """``enter`` with a scenario's ``realtime`` section (uadt_drake.config.Realtime); prints
    its start-up line. None when the section is off."""
    if config is None or not config.enabled:
        out(f"{who}: off (the scenario's realtime.enabled is false)")
        return None
    nice = config.scheduler == "nice"
    loop = config.scheduler == "fifo_loop"
    grant = enter(priority=None if nice else config.priority, nice=config.nice if nice or loop else None,
                  lock_memory=config.lock_memory, cpus=config.cpus or None, loop_only=loop,
                  hold_cpus_awake=config.hold_cpus_awake and not nice)
    out(grant.line(who))
    return grant


def cyclic_garbage() -> int:
    """Objects a full collection frees now (with the collector off, what the loop left in cycles)."""
    return gc.collect()


class _PerfEventAttr(ctypes.Structure):
    """struct perf_event_attr (linux/perf_event.h), as far as PERF_ATTR_SIZE_VER7 (128 bytes)."""
    _fields_ = [("type", ctypes.c_uint32), ("size", ctypes.c_uint32), ("config", ctypes.c_uint64),
                ("sample_period", ctypes.c_uint64), ("sample_type", ctypes.c_uint64),
                ("read_format", ctypes.c_uint64), ("flags", ctypes.c_uint64),
                ("wakeup_events", ctypes.c_uint32), ("bp_type", ctypes.c_uint32),
                ("config1", ctypes.c_uint64), ("config2", ctypes.c_uint64), ("rest", ctypes.c_uint64 * 8)]


_PERF_EVENT_OPEN = {"x86_64": 298, "aarch64": 241}   # the syscall's number (asm/unistd.h)


def instruction_counter():
    """A clock that counts the user-space instructions this thread has retired (Linux
    perf_event_open: PERF_TYPE_HARDWARE, PERF_COUNT_HW_INSTRUCTIONS, exclude_kernel and
    exclude_hv), or None where the kernel refuses it. Reading it costs one read() of 8 bytes."""
    number = _PERF_EVENT_OPEN.get(platform.machine())
    if number is None or sys.platform != "linux":
        return None
    attr = _PerfEventAttr(type=0, size=ctypes.sizeof(_PerfEventAttr), config=1, flags=(1 << 5) | (1 << 6))
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fd = libc.syscall(number, ctypes.byref(attr), 0, -1, -1, 0)
    except (OSError, AttributeError):
        return None
    if fd < 0:
        return None

    def count() -> float:
        return float(int.from_bytes(os.read(fd, 8), sys.byteorder, signed=True))

    count()   # a counter that opens but cannot be read is refused too
    return count
