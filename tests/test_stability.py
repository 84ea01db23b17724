"""The controller analysis (paper III-A) in simulation: virtual Aurora, operator model, trials."""

import csv

import numpy as np
import pytest

from uadt_drake.standins.aurora import (VirtualAurora, acceleration_rms, noise_floor, read_aurora_csv,
                                           write_aurora_csv)
from uadt_drake.validation.stability import (Participant, Timing, _Setup, freehand_trajectory, operator_plan,
                                              run_stability)


def _line(t, x):
    p = np.zeros((len(t), 3))
    p[:, 0] = x
    return p


def test_savgol_recovers_a_known_acceleration_rms():
    A, f = 5e-3, 0.5
    t = np.arange(0.0, 20.0, 1 / 40)
    p_WF = _line(t, A * np.sin(2 * np.pi * f * t))
    R_WF = np.repeat(np.eye(3)[None], len(t), axis=0)
    aurora = VirtualAurora(offsets_F=[np.zeros(3), np.array([-0.05, 0, 0])], noise_rms=0.05e-3, seed=3)
    t_s, p = aurora.sample(t, p_WF, R_WF)
    assert p.shape == (2, len(t_s), 3) and abs(np.median(np.diff(t_s)) - 0.025) < 1e-12
    expected = A * (2 * np.pi * f) ** 2 / np.sqrt(2)
    assert np.allclose(acceleration_rms(t_s, p), expected, rtol=0.05)


def test_still_sensor_reads_the_noise_floor():
    t = np.arange(0.0, 10.0, 1 / 200)
    p_WF = np.tile([0.5, 0.0, 0.3], (len(t), 1))
    R_WF = np.repeat(np.eye(3)[None], len(t), axis=0)
    t_s, p = VirtualAurora(noise_rms=0.5e-3, seed=1).sample(t, p_WF, R_WF)
    rms = acceleration_rms(t_s, p)
    floor = noise_floor(0.5e-3, 40.0)
    assert floor < 0.02
    assert np.all(rms < 2.0 * floor) and np.all(rms > 0.3 * floor)
    # Unfiltered double differentiation is two orders of magnitude worse.
    assert np.all(acceleration_rms(t_s, p, "gradient") > 20 * floor)


def test_aurora_csv_round_trip(tmp_path):
    t = np.arange(0.0, 5.0, 1 / 40)
    p = np.stack([_line(t, 1e-3 * np.sin(t)), _line(t, 2e-3 * np.sin(t))])
    write_aurora_csv(tmp_path / "a.csv", t, p)
    t2, p2 = read_aurora_csv(tmp_path / "a.csv")
    assert np.allclose(t2, t, atol=1e-6) and np.allclose(p2, p, atol=1e-9)
    assert np.allclose(acceleration_rms(t2, p2), acceleration_rms(t, p), rtol=1e-4)


@pytest.fixture(scope="module")
def setup():
    return _Setup("default", 6)


def test_operator_reaches_each_protrusion_freehand(setup):
    assert np.all(np.linalg.norm(setup.targets_C[:, 1:], axis=1) < 0.0051)   # reachable through the lumen
    for i in range(3):
        plan = operator_plan(Participant.make(i), setup.targets_C)
        t, p_WF, _ = freehand_trajectory(plan, setup.p_W0, setup.R_W0, setup.R_WC)
        g = plan.gripper(t)
        for k, target in enumerate(setup.targets_W):
            d = np.linalg.norm(p_WF - target, axis=1)
            tc, to = plan.grasps[k]
            held = (t >= tc) & (t < to)
            assert d.min() < 1e-3 and d[held].max() < 1e-3
            assert np.all(g[held] == 0)
        tremor = plan.participant.tremor(t)
        pp = tremor.max(axis=0) - tremor.min(axis=0)
        assert 100e-6 < pp.max() < 600e-6 and 8 <= plan.participant.tremor_hz <= 12


@pytest.fixture(scope="module")
def quick_trial(setup, tmp_path_factory):
    targets = setup.targets_C[:2]
    plan = operator_plan(Participant.make(0), targets, Timing(hold_s=0.4))
    t, p_WF, R_WF, log = setup.teleoperated_trajectory(plan, tmp_path_factory.mktemp("haptic"))
    return plan, t, p_WF, R_WF, log


def test_teleoperated_trial_reaches_the_targets(setup, quick_trial):
    plan, t, p_WF, _, log = quick_trial
    for k, target in enumerate(setup.targets_W[:2]):
        tc, to = plan.grasps[k]
        held = (t >= tc + 0.01) & (t < to)
        assert np.linalg.norm(p_WF[held] - target, axis=1).max() < 1.5e-3
        assert np.all(log["pedal"][held] == 0)          # immobilized while grasping
    assert np.nanmax(log["rcm_error"]) < 1e-3    # NaN before the RCM latches


def test_teleoperated_is_steadier_than_freehand(setup, quick_trial):
    plan, t, p_WF, R_WF, _ = quick_trial
    tf, pf, Rf = freehand_trajectory(plan, setup.p_W0, setup.R_W0, setup.R_WC)
    # Noise-free sensors first, then the tracker's 0.5 mm noise averaged over 10 draws (one
    # draw alone is not decisive for sensor 1: the 0.5 s filter sees the voluntary motion, the
    # same in both conditions, and the difference is a few per cent; see the module docs).
    free0 = acceleration_rms(*VirtualAurora(noise_rms=0.0).sample(tf, pf, Rf))
    tele0 = acceleration_rms(*VirtualAurora(noise_rms=0.0).sample(t, p_WF, R_WF))
    assert np.all(tele0 < free0), (tele0, free0)
    free = np.mean([acceleration_rms(*VirtualAurora(seed=k).sample(tf, pf, Rf)) for k in range(10)], axis=0)
    tele = np.mean([acceleration_rms(*VirtualAurora(seed=50 + k).sample(t, p_WF, R_WF)) for k in range(10)], axis=0)
    assert np.all(tele < free), (tele, free)
    assert tele[1] < tele[0]          # the sensor nearer the RCM moves less under teleoperation


def test_run_stability_quick_writes_csv_and_png(tmp_path, capsys):
    rows = run_stability(1, tmp_path, seed=0, quick=True, feedback=True)   # --feedback: three conditions
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""  # no progress bar where stderr is no terminal
    assert len(rows) == 6 and {r["condition"] for r in rows} == {"freehand", "teleoperated", "teleoperated_feedback"}
    with open(tmp_path / "stability_trials.csv") as f:
        read = list(csv.DictReader(f))
    assert list(read[0]) == ["participant", "condition", "sensor", "rms_acc_m_s2", "duration_s", "n_samples"]
    assert all(float(r["rms_acc_m_s2"]) > 0 and int(r["n_samples"]) > 40 for r in read)
    assert (tmp_path / "stability_boxplot.png").stat().st_size > 5_000


def test_progress_bar_on_a_terminal(monkeypatch):
    import io
    import sys

    from uadt_drake.validation.stability import progress_bar

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    with progress_bar(2, "stability") as bar:
        bar.update(2)
    assert "stability" in terminal.getvalue() and "2/2" in terminal.getvalue()
