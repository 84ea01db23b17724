"""Session recording and replay.

Two ways to record a run and play it back:

1. **Session-log replay** (simulation). Every session log (``uadt-drake sim`` /
   ``uadt-drake run``, saved by :func:`uadt_drake.session.save_log` as ``.npz``) records the
   operator's input as received by the Diagram: ``V_in`` (the haptic twist, Drake order
   ``[wx, wy, wz, vx, vy, vz]``), ``gripper_opening`` and ``pedal``, sampled every
   ``log_period`` (5 ms by default). :func:`script_from_log` turns that stream back into a
   :class:`~uadt_drake.systems.haptic_source.HapticScript`; :func:`replay` writes it as a
   haptic CSV, runs the scenario on it (``!ScriptedHaptic`` + ``!ScriptedPedals``) and
   compares the replayed tip and joint trajectories with the recorded ones::

       from uadt_drake.apps.replay import replay
       replayed_log, report = replay("out/session.npz", "out/session_replay.npz")
       report["max_tip_deviation_m"], report["matches"]

   The CLI's ``uadt-drake replay LOG [--out FILE] [--scenario NAME_OR_FILE]`` should call
   ``replay(LOG, FILE, scenario_name_or_file=NAME_OR_FILE)`` and print the report
   (:func:`format_report`); the default output is ``LOG`` with ``_replay.npz`` in place of
   ``.npz``, the script goes next to it as ``*_replay.csv``.

   *Exactness.* The log samples the source at the log's sample times t_k, and a haptic
   script holds each row until the next (zero-order hold, the new row in force at its own
   time stamp). If the recorded input changed only at sample times (a scripted CSV whose
   rows are at multiples of ``log_period``, as the scripted sessions here are), the
   sampled stream *is* the input, and the simulator, being deterministic, reproduces the
   run to round-off: the measured tip deviation is 0.0 m, bit-identical (tolerance
   :data:`DEFAULT_TOLERANCE_M` = 1e-6 m). If the input changed between samples (a live
   Omega.7, a CSV with off-grid rows), each change is seen by the replay at the next
   sample, up to one ``log_period`` late, so the replay differs by at most one sample's
   worth of motion per change (|v| * alpha_t * log_period, e.g. 0.05 m/s * 0.2 * 5 ms =
   50 um) and ``matches`` may be False; the report's ``input_on_sample_grid`` tells which
   case the original log can be in (it is False if the log shows the input changing at a
   time that is not a multiple of ``log_period``; it cannot see changes between samples).
   A replay is only meaningful on the scenario that was recorded (same initial posture,
   mapping and safety settings): by default it is the one the log carries
   (``scenario_yaml``); ``scenario_name_or_file`` overrides it (for a log without one). The replay
   also keeps the recorded ``log_period``: the logger's sample events bound the
   integrator's steps, so a different period alone moves the joints by ~1e-4 rad.
   Measured here: a 2 s default-scenario session with on-grid input replays with 0.0 m
   tip and 0.0 rad joint deviation; the same input shifted 2.5 ms off the grid replays
   with 8.4e-6 m tip deviation (bound: 0.025 m/s * 0.2 * 5 ms = 2.5e-5 m).

2. **LCM recording** (hardware or two-machine runs). :class:`LcmLogger` runs the
   ``lcm-logger`` executable that the ``lcm`` wheel ships on an LCM URL for the duration
   of a ``with`` block; :func:`read_lcm_log` reads the resulting log with
   ``lcm.EventLog``. To record a ``uadt-drake run`` (the PANDA_COMMAND / PANDA_STATUS
   traffic to the robot driver and the UADT_* haptic, pedal and gripper channels)::

       with LcmLogger("udpm://239.255.76.67:7667?ttl=0", "out/run.lcmlog",
                      channels="PANDA_.*|UADT_.*"):
           subprocess.run(["uadt-drake", "run", "--scenario", "my_rig.yaml"])

   or, from a shell, ``lcm-logger -l 'udpm://239.255.76.67:7667?ttl=0' -c 'PANDA_.*|UADT_.*'
   out/run.lcmlog`` next to ``uadt-drake run``. Play it back on the bus with
   ``lcm-logplayer -l 'udpm://239.255.76.67:7667?ttl=0' out/run.lcmlog`` (e.g. to feed a
   ``panda-sim-driver`` or ``lcm-spy``), or read it in Python with :func:`read_lcm_log`.
   The URL must be the one the run uses (its scenario's ``lcm_buses``; the default for LCM
   devices is ``udpm://239.255.76.67:7667?ttl=0``, this host only).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from uadt_drake.systems.haptic_source import HAPTIC_CSV_COLUMNS, HapticScript

DEFAULT_TOLERANCE_M = 1e-6
"""Largest tip deviation (m) for a replay to count as matching: the simulator is
deterministic, so a replay of an on-grid input agrees to round-off."""

DEFAULT_TOLERANCE_RAD = 1e-6
"""Largest joint deviation (rad) for a replay to count as matching."""

LOG_KEYS = ("t", "q", "p_WF", "V_in", "pedal", "gripper_opening")
"""Keys a session log must hold to be replayed."""


# --------------------------------------------------------------------------------------
# Session-log replay


def load_session_log(path: str | Path) -> dict:
    """Loads a session log (.npz) into a dict; ValueError naming the file and the problem
    if it is missing, not an .npz, or lacks a key replay needs (see LOG_KEYS)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: session log not found")
    try:
        with np.load(path, allow_pickle=False) as data:
            log = {key: data[key] for key in data.files}
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same clear message
        raise ValueError(f"{path}: not a session log (.npz written by save_log): {e}") from None
    _check_log(log, str(path))
    return log


def _check_log(log: dict, where: str) -> None:
    missing = [key for key in LOG_KEYS if key not in log]
    if missing:
        raise ValueError(f"{where}: not a session log: missing key {missing[0]!r}"
                         + (f" (also {', '.join(map(repr, missing[1:]))})" if missing[1:] else "")
                         + f"; a session log holds {', '.join(LOG_KEYS)}")
    n = len(np.asarray(log["t"]))
    shapes = {"t": (n,), "q": (n, 7), "p_WF": (n, 3), "V_in": (n, 6), "pedal": (n,),
              "gripper_opening": (n,)}
    for key, shape in shapes.items():
        if np.shape(log[key]) != shape:
            raise ValueError(f"{where}: key {key!r} has shape {np.shape(log[key])}; expected {shape}")
    if n < 2:
        raise ValueError(f"{where}: key 't' has {n} sample(s); a session log needs at least 2")
    if not np.all(np.diff(log["t"]) > 0):
        raise ValueError(f"{where}: key 't' is not strictly increasing")


def script_from_log(log: dict) -> HapticScript:
    """The recorded haptic and pedal stream of a session log as a HapticScript.

    One row per log sample (t, V_in, gripper_opening, pedal), rows whose values equal the
    previous row's dropped (they change nothing under the zero-order hold). Exact when the
    recorded input changed only at sample times; see the module docstring."""
    _check_log(log, "session log")
    t = np.asarray(log["t"], dtype=float)
    V = np.asarray(log["V_in"], dtype=float)
    g = np.clip(np.asarray(log["gripper_opening"], dtype=float), 0.0, 1.0)
    p = (np.asarray(log["pedal"], dtype=float) > 0.5).astype(float)
    values = np.column_stack([V, g, p])
    keep = np.ones(len(t), dtype=bool)
    keep[1:] = np.any(values[1:] != values[:-1], axis=1)
    return HapticScript(t=t[keep].copy(), V_in=V[keep].copy(), gripper=g[keep].copy(), pedal=p[keep].copy())


def input_on_sample_grid(log: dict) -> bool:
    """True if every recorded input change is at a multiple of the log period (within
    1 us), i.e. nothing the log shows rules out an exact replay."""
    t = np.asarray(log["t"], dtype=float)
    period = float(np.median(np.diff(t)))
    script = script_from_log(log)
    k = script.t / period
    return bool(np.all(np.abs(k - np.round(k)) * period < 1e-6))


def write_script_csv(path: str | Path, script: HapticScript) -> Path:
    """Writes ``script`` as a haptic CSV (t,vx,vy,vz,wx,wy,wz,gripper,pedal) at full double
    precision (round-trips exactly through load_haptic_csv)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(HAPTIC_CSV_COLUMNS)]
    for t, V, g, p in zip(script.t, script.V_in, script.gripper, script.pedal):
        values = [t, *V[3:], *V[:3], g]
        lines.append(",".join(repr(float(x)) for x in values) + f",{int(p)}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _default_out(log_path: Path) -> Path:
    return log_path.with_name(log_path.stem + "_replay.npz")


def compare_logs(recorded: dict, replayed: dict, *, tolerance_m: float = DEFAULT_TOLERANCE_M,
                 tolerance_rad: float = DEFAULT_TOLERANCE_RAD) -> dict:
    """Deviation of ``replayed`` from ``recorded`` over their common samples."""
    n = min(len(recorded["t"]), len(replayed["t"]))
    time_offset = float(np.max(np.abs(recorded["t"][:n] - replayed["t"][:n])))
    tip = float(np.max(np.linalg.norm(recorded["p_WF"][:n] - replayed["p_WF"][:n], axis=1)))
    joint = float(np.max(np.abs(recorded["q"][:n] - replayed["q"][:n])))
    same_length = len(recorded["t"]) == len(replayed["t"])
    return {
        "samples": int(n),
        "same_samples": bool(same_length and time_offset < 1e-9),
        "max_tip_deviation_m": tip,
        "max_joint_deviation_rad": joint,
        "tolerance_m": tolerance_m,
        "tolerance_rad": tolerance_rad,
        "matches": bool(same_length and time_offset < 1e-9 and tip <= tolerance_m and joint <= tolerance_rad),
    }


def replay(log_path: str | Path, out_path: str | Path | None = None, *,
           scenario_name_or_file: str | None = None, tolerance_m: float = DEFAULT_TOLERANCE_M,
           tolerance_rad: float = DEFAULT_TOLERANCE_RAD) -> tuple[dict, dict]:
    """Replays a recorded session log through the scenario's Diagram.

    Loads ``log_path`` (ValueError naming the file and the missing key if it is not a
    session log), writes its haptic/pedal stream as ``<out>.csv`` next to ``out_path``
    (default ``<log>_replay.npz``), simulates ``scenario_name_or_file`` (by default the
    scenario the log carries, see uadt_drake.log_metadata) with that stream
    (!ScriptedHaptic + !ScriptedPedals) for the log's duration, saves the replayed log to
    ``out_path`` and compares it with the recorded one.

    Returns (replayed_log, report); report has max_tip_deviation_m,
    max_joint_deviation_rad, matches (both within tolerance_m / tolerance_rad, same
    samples), tolerance_m, tolerance_rad, samples, input_on_sample_grid, duration_s,
    recorded, replayed, script."""
    from uadt_drake.config import ScriptedHaptic, ScriptedPedals, load_scenario
    from uadt_drake.session import save_log, simulate
    from uadt_drake.teleop import build_teleop_diagram

    log_path = Path(log_path)
    recorded = load_session_log(log_path)
    out_path = Path(out_path) if out_path is not None else _default_out(log_path)
    script_path = write_script_csv(out_path.with_suffix(".csv"), script_from_log(recorded))

    if scenario_name_or_file is None:
        from uadt_drake.log_metadata import scenario_from_log

        scenario = scenario_from_log(recorded, str(log_path))
    else:
        scenario = load_scenario(scenario_name_or_file)
    scenario.haptic = ScriptedHaptic(file=str(script_path.resolve()))
    scenario.pedals = ScriptedPedals()
    t = recorded["t"]
    period = float(np.median(np.diff(t)))
    if abs(period - scenario.log_period) > 1e-9:
        scenario.log_period = round(period, 9)
    duration = float(t[-1])
    scenario.duration = duration
    result = simulate(build_teleop_diagram(scenario), duration)
    replayed = result.log
    saved = save_log(replayed, out_path)

    report = compare_logs(recorded, replayed, tolerance_m=tolerance_m, tolerance_rad=tolerance_rad)
    report.update({
        "input_on_sample_grid": input_on_sample_grid(recorded),
        "duration_s": duration,
        "recorded": str(log_path),
        "replayed": str(saved),
        "script": str(script_path),
    })
    return replayed, report


def format_report(report: dict) -> str:
    """One line per number, for the CLI."""
    verdict = "matches" if report["matches"] else "DIFFERS from"
    lines = [
        f"replay of {report['recorded']} ({report['duration_s']:.3f} s, {report['samples']} samples) "
        f"{verdict} the recording",
        f"  max tip deviation   {report['max_tip_deviation_m']:.3g} m (tolerance {report['tolerance_m']:g} m)",
        f"  max joint deviation {report['max_joint_deviation_rad']:.3g} rad (tolerance {report['tolerance_rad']:g} rad)",
        f"  replayed log {report['replayed']}, script {report['script']}",
    ]
    if not report["input_on_sample_grid"]:
        lines.append("  note: the recorded input changed off the log's sample grid; the replay "
                     "sees each change up to one log period late")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# LCM recording


def find_lcm_tool(name: str = "lcm-logger") -> str:
    """Path of an LCM executable shipped by the lcm wheel (lcm-logger, lcm-logplayer, ...)."""
    candidates = []
    try:
        import lcm

        bin_dir = getattr(lcm, "LCM_BIN_DIR", None)
        if bin_dir:
            candidates.append(Path(bin_dir) / name)
    except ImportError:
        pass
    candidates.append(Path(sys.executable).parent / name)
    for candidate in candidates:
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate.resolve())
    found = shutil.which(name)
    if found:
        return found
    raise FileNotFoundError(f"{name} not found (looked in {', '.join(map(str, candidates))} and PATH); "
                            "install the lcm wheel: pip install lcm")


class LcmLogger:
    """Runs ``lcm-logger`` on ``lcm_url`` while the ``with`` block runs (or between start()
    and stop()), recording the channels matching ``channels`` (a regex) to ``path``.

    The logger flushes to disk every ``flush_interval_ms``; stop() terminates it (SIGINT,
    so it closes the file cleanly; then SIGTERM/SIGKILL if it does not exit)."""

    def __init__(self, lcm_url: str, path: str | Path, *, channels: str = ".*",
                 flush_interval_ms: int = 10, overwrite: bool = True):
        self.lcm_url = lcm_url
        self.path = Path(path)
        self.channels = channels
        self.flush_interval_ms = int(flush_interval_ms)
        self.overwrite = overwrite
        self.process: subprocess.Popen | None = None
        self.returncode: int | None = None

    def start(self) -> "LcmLogger":
        if self.process is not None:
            raise RuntimeError("lcm-logger already running")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        args = [find_lcm_tool("lcm-logger"), f"--lcm-url={self.lcm_url}", f"--channel={self.channels}",
                f"--flush-interval={self.flush_interval_ms}", "--quiet"]
        if self.overwrite:
            args.append("--force")
        args.append(str(self.path))
        self.process = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.PIPE)
        return self

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def wait_until_recording(self, timeout: float = 5.0) -> None:
        """Waits until the logger has created its file; RuntimeError if it exited."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not self.running():
                raise RuntimeError(f"lcm-logger exited: {self._stderr()}")
            if self.path.exists():
                return
            time.sleep(0.01)
        raise TimeoutError(f"lcm-logger did not create {self.path} within {timeout} s")

    def stop(self, timeout: float = 5.0) -> int | None:
        """Stops the logger (the file stays complete up to the last flushed event)."""
        process, self.process = self.process, None
        if process is None:
            return self.returncode
        if process.poll() is None:
            import signal

            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                process.terminate()
                try:
                    process.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()
        if process.stderr is not None:
            process.stderr.close()
        self.returncode = process.returncode
        return self.returncode

    def _stderr(self) -> str:
        if self.process is None or self.process.stderr is None or self.process.poll() is None:
            return ""
        return self.process.stderr.read().decode(errors="replace").strip()

    def __enter__(self) -> "LcmLogger":
        self.start()
        try:
            self.wait_until_recording()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def record_lcm(lcm_url: str, channels_regex: str, path: str | Path, stop_event, *,
               poll_s: float = 0.05) -> Path:
    """Records ``channels_regex`` on ``lcm_url`` to ``path`` with lcm-logger until
    ``stop_event`` (a threading.Event) is set; returns the log's path. Blocking: run it
    in a thread next to the run, or use LcmLogger as a context manager."""
    with LcmLogger(lcm_url, path, channels=channels_regex) as logger:
        while not stop_event.wait(poll_s):
            if not logger.running():
                raise RuntimeError(f"lcm-logger exited early: {logger._stderr()}")
    return Path(path)


def read_lcm_log(path: str | Path, channels: str | None = None) -> list[tuple[int, str, bytes]]:
    """The events of an LCM log file as (utime in us, channel, data) in file order.

    ``channels``: a regex (full match) to keep only some channels. A log still being
    written may end in a partly written event; reading stops before it."""
    import re

    import lcm

    pattern = re.compile(channels) if channels is not None else None
    events = []
    log = lcm.EventLog(str(path), "r")
    try:
        while True:
            try:
                event = log.read_next_event()
            except (IOError, OSError, ValueError):
                break  # a truncated last event of a log still being written
            if event is None:
                break
            if pattern is None or pattern.fullmatch(event.channel):
                events.append((int(event.timestamp), event.channel, bytes(event.data)))
    finally:
        log.close()
    return events
