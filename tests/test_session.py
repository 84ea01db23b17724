"""`uadt-drake sim`: a session writes the log the issue specifies, its plot and a summary."""

import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from uadt_drake.cli import main
from uadt_drake.session import save_log, summarize

from conftest import write_session


def test_sim_writes_the_log_plot_and_summary(tmp_path, capsys):
    haptic = write_session(tmp_path / "s.csv", [
        dict(t=0.0, vy=0.02, pedal=0), dict(t=0.2, vy=0.02, gripper=1.0, pedal=1), dict(t=0.5, pedal=1)])
    log_path = tmp_path / "run" / "log.npz"
    assert main(["sim", "--haptic", str(haptic), "--duration", "0.6", "--log", str(log_path)]) == 0
    out = capsys.readouterr().out
    assert "RCM error" in out and str(log_path) in out
    assert log_path.with_suffix(".png").stat().st_size > 10_000

    log = np.load(log_path)
    t = log["t"]
    n = len(t)
    assert np.all(np.diff(t) <= 0.01 + 1e-12) and t[-1] >= 0.6 - 1e-9          # >= 100 Hz
    shapes = {"q": (n, 7), "p_WF": (n, 3), "R_WF": (n, 3, 3), "p_W_rcm": (3,), "V_in": (n, 6),
              "pedal": (n,), "V_EE_cmd": (n, 6), "gripper_cmd": (n,), "jaw": (n,),
              "alpha_t": (), "alpha_r": (), "R_W_in": (3, 3)}
    for key, shape in shapes.items():
        assert log[key].shape == shape, key
    assert str(log["twist_layout"]) == "wx,wy,wz,vx,vy,vz"
    # Rotations are rotations; the shaft axis is column 0 of R_WF.
    assert np.allclose(log["R_WF"][0].T @ log["R_WF"][0], np.eye(3), atol=1e-9)
    assert np.allclose(log["R_W_in"].T @ log["R_W_in"], np.eye(3), atol=1e-12)
    # The log records what was received and what was done: the hand's right-hand motion
    # (vy, stored at index 4) is logged before and after the pedals close; only after do
    # twists reach the robot.
    before, after = t < 0.19, t > 0.25
    assert np.all(log["V_in"][before, 4] == 0.02) and np.all(log["pedal"][before] == 0)
    assert np.all(log["V_EE_cmd"][before] == 0)
    assert np.abs(log["V_EE_cmd"][after]).max() > 1e-3
    assert log["jaw"][-1] > 0.5 * log["gripper_cmd"][-1] > 0
    assert float(log["alpha_t"]) == 0.2 and float(log["alpha_r"]) == 0.5


def test_the_rcm_error_is_nan_until_the_rcm_latches_and_the_log_says_when(tmp_path, capsys):
    haptic = write_session(tmp_path / "s.csv", [dict(t=0.0, vy=0.02, pedal=0), dict(t=0.2, vy=0.02, pedal=1)])
    log_path = tmp_path / "log.npz"
    assert main(["sim", "--haptic", str(haptic), "--duration", "0.4", "--log", str(log_path)]) == 0
    log = np.load(log_path)
    latched = log["rcm_latched"] == 1.0
    assert not latched[log["t"] < 0.2].any() and latched[log["t"] > 0.25].all()
    assert 0.2 <= float(log["rcm_latched_at"]) < 0.21
    assert np.isnan(log["rcm_error"][~latched]).all() and np.isfinite(log["rcm_error"][latched]).all()
    assert np.isfinite(log["p_W_rcm"]).all()
    assert "RCM error: RMS" in capsys.readouterr().out


def test_a_session_whose_rcm_never_latched_reports_no_rcm_error(tmp_path, capsys):
    log_path = tmp_path / "log.npz"
    assert main(["sim", "--scenario", "idle", "--duration", "0.2", "--log", str(log_path)]) == 0
    out = capsys.readouterr().out
    assert "RCM error: none" in out and "max" not in out.split("RCM error")[1].splitlines()[0]
    log = np.load(log_path)
    assert not log["rcm_latched"].any() and np.isnan(log["rcm_error"]).all() and np.isnan(log["p_W_rcm"]).all()
    assert np.isnan(float(log["rcm_latched_at"]))
    summary = summarize(dict(log), 1.0)
    assert not summary["rcm_latched"] and np.isnan(summary["rcm_error_max_mm"])


@pytest.mark.parametrize("where, message", [
    ("{tmp}", "is a folder"),
    ("{tmp}/a_file/log.npz", "a_file is a file, not a folder"),
    ("/proc/uadt_drake_test/log.npz", "cannot write in /proc/uadt_drake_test"),
])
def test_a_log_that_cannot_be_written_stops_the_command_before_it_runs(tmp_path, capsys, where, message):
    (tmp_path / "a_file").write_text("")
    assert main(["sim", "--duration", "0.2", "--log", where.format(tmp=tmp_path)]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and "--log" in captured.err
    assert "simulating" not in captured.out    # refused before anything was built


def test_the_log_is_written_atomically(tmp_path):
    path = tmp_path / "log.npz"
    save_log({"t": np.arange(3.0)}, path)

    class Unpicklable:
        def __reduce__(self):
            raise RuntimeError("cannot write this")

    with pytest.raises(RuntimeError, match="cannot write this"):
        save_log({"t": np.arange(5.0), "bad": np.array([Unpicklable()], dtype=object)}, path)
    assert np.load(path)["t"].tolist() == [0.0, 1.0, 2.0]     # the old log, whole
    assert [p.name for p in tmp_path.iterdir()] == ["log.npz"]  # no temporary file left


@pytest.mark.parametrize("stop, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_sim_cleanly_and_keeps_the_log_of_what_was_simulated(tmp_path, stop, code):
    log_path = tmp_path / "log.npz"
    process = subprocess.Popen(
        [sys.executable, "-c", "import sys; from uadt_drake.cli import main; sys.exit(main())",
         "sim", "--duration", "60", "--log", str(log_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        first = process.stdout.readline()
        assert first.startswith("simulating 60 s"), first
        process.send_signal(stop)
        out, err = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == code, err
    assert "Traceback" not in err and f"stopped by {stop.name}" in out
    log = np.load(log_path)
    assert 0 <= log["t"][-1] < 60 and len(log["t"]) == len(log["q"]) >= 1
    assert log_path.with_suffix(".png").is_file()
