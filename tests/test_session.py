"""`uadt-drake sim`: a session writes the log the issue specifies, its plot and a summary."""

import numpy as np

from uadt_drake.cli import main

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
