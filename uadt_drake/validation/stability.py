"""The paper's controller analysis (section III-A), in simulation.

Ten participants grasp the vocal-fold phantom's six protrusions in turn, freehand and
teleoperated; two (virtual) NDI Aurora sensors on the forceps shaft give RMS ||a|| per
sensor (Fig. 4(c)).

Operator model (``Participant``, ``operator_plan``): per participant (seeded), a movement
duration (speed), an 8-12 Hz tremor frequency and a tremor amplitude (a few hundred um
peak-to-peak). For each protrusion in turn: ``ramp_s`` still (the pedals engage and the
command ramps in), a minimum-jerk voluntary motion to the protrusion (in the view frame {C}),
``settle_s`` still, then the grasp: the gripper closes, held ``hold_s``, then opens. The
tremor is present throughout.

- Freehand: the hand's motion *is* the tip's: tip = start + voluntary path + tremor, at full
  scale, orientation fixed (no laryngoscope in this experiment, no pivoting).
- Teleoperated: the same hand drives the Omega.7: the voluntary path is scaled by 1/alpha_t
  (so the tip reaches the same targets), the tremor is the hand's own; the hand path is
  written as a haptic twist CSV in {in} (v_in = R_C_in^T v_C, each row the mean velocity over
  its interval so the held rows integrate exactly), the pedals pressed while moving and
  released during the grasp (the robot is immobilized), and run through the teleoperation
  Diagram; the tip trajectory comes from the simulated robot.

- Teleoperated with feedback (``--feedback``, FEEDBACK_CONDITION): the same intended hand
  motion, but the hand holds the handle through a spring-damper grip (``!HandOnHaptic``,
  uadt_drake/standins/hand.py) and the haptic feedback (uadt_drake/systems/haptic_feedback.py)
  pushes the handle back where the safety layer reduces the command.

The grasp point of a protrusion is its centre, moved toward the laryngoscope axis if needed so
that it lies within ``max_radial`` of it (inside the protrusion, r = 2 mm), so every target is
reachable through the lumen.

What the metric sees (measured, 10 participants, seed 0): with the tracker's 0.5 mm noise at
40 Hz and the 0.5 s Savitzky-Golay filter (see aurora.py), 8-12 Hz tremor is attenuated
~300x, so RMS ||a|| mostly measures the voluntary motion, the same in both conditions by
construction. Teleoperation still comes out lower (median 0.026 vs 0.029 m/s^2 at the
sensor 30 mm behind the tip, 0.023 vs 0.029 at 80 mm; 10/10 participants each), because the
robot pivots about the RCM (a sensor nearer the RCM moves less) and smooths the command; the
tremor attenuation itself (alpha_t, the grasp immobilization) is invisible at this noise
level: any filter that passes 10 Hz at 40 Hz has a noise floor (>= 0.4 m/s^2) above the tremor.
"""

from __future__ import annotations

import csv
import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

from uadt_drake.standins.aurora import DEFAULT_OFFSETS_F, VirtualAurora, acceleration_rms

CONDITIONS = ("freehand", "teleoperated")
FEEDBACK_CONDITION = "teleoperated_feedback"
"""With ``--feedback``: the hand holds the Omega.7 (a spring-damper grip on the handle,
uadt_drake/standins/hand.py) and the haptic feedback pushes it (uadt_drake/systems/haptic_feedback.py)."""
POLYPS = tuple(f"polyp_{i}" for i in range(1, 7))


@dataclasses.dataclass(frozen=True)
class Participant:
    index: int
    move_s: float            # duration of a voluntary motion between protrusions (s)
    tremor_hz: float         # tremor frequency (Hz)
    tremor_pp: float         # tremor peak-to-peak amplitude (m), per axis at most
    tremor_dir: np.ndarray   # (3,) per-axis weights of the tremor in {C}
    tremor_phase: np.ndarray  # (2, 3) phases of the two tremor components

    @staticmethod
    def make(index: int, seed: int = 0) -> "Participant":
        rng = np.random.default_rng([seed, index])
        d = rng.uniform(0.5, 1.0, 3)
        return Participant(index=index, move_s=float(rng.uniform(0.45, 0.7)),
                           tremor_hz=float(rng.uniform(8.0, 12.0)),
                           tremor_pp=float(rng.uniform(200e-6, 500e-6)),
                           tremor_dir=d / d.max(), tremor_phase=rng.uniform(0, 2 * np.pi, (2, 3)))

    def tremor(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) hand tremor in {C} (m): two close components at ~tremor_hz (beating)."""
        t = np.asarray(t, float)[:, None]
        w = 2 * np.pi * self.tremor_hz
        x = 0.75 * np.sin(w * t + self.tremor_phase[0]) + 0.25 * np.sin(1.09 * w * t + self.tremor_phase[1])
        return 0.5 * self.tremor_pp * self.tremor_dir[None, :] * x


@dataclasses.dataclass(frozen=True)
class Timing:
    start_s: float = 0.05     # pedals released at the start (a fresh press engages)
    ramp_s: float = 0.3       # still while the command ramps in (scenario.safety.engage_ramp)
    settle_s: float = 0.15    # still after the motion, before the grasp (command filter tail)
    hold_s: float = 0.8       # grasp held, pedals released
    end_s: float = 0.1


@dataclasses.dataclass
class Plan:
    """A participant's task: knot times and the voluntary tip path in {C}, relative to the start."""
    targets_C: np.ndarray      # (K, 3) grasp points in {C} relative to the start tip (m)
    segments: list             # (t0, t1, from (3,), to (3,)) minimum-jerk motions
    grasps: list               # (t_close, t_open)
    pedal_on: list             # (t_press, t_release)
    duration: float
    participant: Participant

    def voluntary(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) voluntary tip path in {C} (m), relative to the start tip."""
        t = np.asarray(t, float)
        out = np.zeros((len(t), 3))
        for t0, t1, a, b in self.segments:
            tau = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
            s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
            m = t >= t0
            out[m] = a + s[m, None] * (b - a)
        return out

    def gripper(self, t: np.ndarray) -> np.ndarray:
        g = np.ones(len(t))
        for tc, to in self.grasps:
            g[(t >= tc) & (t < to)] = 0.0
        return g

    def pedal(self, t: np.ndarray) -> np.ndarray:
        p = np.zeros(len(t))
        for tp, tr in self.pedal_on:
            p[(t >= tp) & (t < tr)] = 1.0
        return p


def grasp_targets(scenario, n_targets: int = 6, max_radial: float = 0.0045):
    """(K, 3) grasp points in the entrance frame L (x along the lumen) and the entrance pose."""
    from uadt_drake.station import scene_poses

    poses = scene_poses(scenario.directives, "entrance", *POLYPS[:n_targets])
    X_WL = poses["entrance"]
    out = []
    for name in POLYPS[:n_targets]:
        p_L = X_WL.inverse().multiply(poses[name].translation())
        r = np.hypot(p_L[1], p_L[2])
        if r > max_radial:
            p_L[1:] *= max_radial / r
        out.append(p_L)
    return np.array(out), X_WL


def operator_plan(participant: Participant, targets_C: np.ndarray, timing: Timing = Timing()) -> Plan:
    t = timing.start_s
    prev = np.zeros(3)
    segments, grasps, pedal_on = [], [], []
    for target in targets_C:
        t_press = t
        t0 = t + timing.ramp_s
        t1 = t0 + participant.move_s
        segments.append((t0, t1, prev.copy(), target.copy()))
        t_close = t1 + timing.settle_s
        pedal_on.append((t_press, t_close))
        grasps.append((t_close, t_close + timing.hold_s))
        t = t_close + timing.hold_s
        prev = target
    return Plan(targets_C=np.asarray(targets_C), segments=segments, grasps=grasps, pedal_on=pedal_on,
                duration=t + timing.end_s, participant=participant)


def freehand_trajectory(plan: Plan, p_W0: np.ndarray, R_W0: np.ndarray, R_WC: np.ndarray, rate_hz: float = 1000.0):
    """Tip trajectory (t, p_WF, R_WF) of the freehand condition: the hand moves the tip."""
    t = np.arange(0.0, plan.duration, 1.0 / rate_hz)
    hand_C = plan.voluntary(t) + plan.participant.tremor(t)
    p_WF = p_W0[None, :] + hand_C @ R_WC.T
    R_WF = np.repeat(R_W0[None], len(t), axis=0)
    return t, p_WF, R_WF


def haptic_script(plan: Plan, alpha_t: float, R_C_in: np.ndarray, rate_hz: float = 500.0):
    """The hand on the Omega.7 as a HapticScript: voluntary path / alpha_t + tremor, in {in}."""
    from uadt_drake.systems.haptic_source import HapticScript

    t = np.arange(0.0, plan.duration + 0.5 / rate_hz, 1.0 / rate_hz)
    hand_C = plan.voluntary(t) / alpha_t + plan.participant.tremor(t)
    v_C = np.diff(hand_C, axis=0) * rate_hz        # mean velocity over each held row
    v_in = v_C @ R_C_in                             # rows of R_C_in^T v_C
    V_in = np.hstack([np.zeros_like(v_in), v_in])
    tk = t[:-1]
    return HapticScript(t=tk, V_in=V_in, gripper=plan.gripper(tk), pedal=plan.pedal(tk))


class _Setup:
    """What every trial of a scenario shares: start pose, view, targets."""

    def __init__(self, scenario_name: str = "default", n_targets: int = 6):
        from pydrake.math import RollPitchYaw

        from uadt_drake.config import ConstantPedals, ZeroHaptic, load_scenario
        from uadt_drake.session import tip_poses
        from uadt_drake.teleop import build_teleop_diagram

        self.scenario = load_scenario(scenario_name)
        probe = build_teleop_diagram(dataclasses.replace(self.scenario, haptic=ZeroHaptic(),
                                                         pedals=ConstantPedals(False)), log=False)
        p, R = tip_poses(probe, probe.q0[None])
        self.p_W0, self.R_W0 = p[0], R[0]
        self.R_WC = probe.controller.rcm_mapper.R_WC
        self.R_C_in = RollPitchYaw(np.deg2rad(self.scenario.mapping.R_C_in_rpy_deg)).ToRotationMatrix().matrix()
        self.alpha_t = float(self.scenario.mapping.alpha_t)
        targets_L, X_WL = grasp_targets(self.scenario, n_targets)
        self.targets_W = np.array([X_WL.multiply(p) for p in targets_L])
        self.targets_C = (self.targets_W - self.p_W0[None]) @ self.R_WC

    def teleoperated_trajectory(self, plan: Plan, workdir: Path, feedback: bool = False):
        from uadt_drake.config import Feedback, HandOnHaptic, ScriptedHaptic, ScriptedPedals
        from uadt_drake.session import simulate
        from uadt_drake.systems.haptic_source import write_haptic_csv
        from uadt_drake.teleop import build_teleop_diagram

        path = Path(workdir) / f"haptic_p{plan.participant.index}.csv"
        write_haptic_csv(path, haptic_script(plan, self.alpha_t, self.R_C_in))
        haptic = (HandOnHaptic if feedback else ScriptedHaptic)(file=str(path.resolve()))
        scenario = dataclasses.replace(self.scenario, haptic=haptic, pedals=ScriptedPedals(), duration=plan.duration,
                                       feedback=Feedback() if feedback else self.scenario.feedback)
        log = simulate(build_teleop_diagram(scenario), plan.duration).log
        return log["t"], log["p_WF"], log["R_WF"], log


def progress_bar(total: int, description: str):
    """A tqdm bar on stderr, shown only when stderr is a terminal (quiet in logs and pipes)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=description, unit="trial", file=sys.stderr,
                disable=not sys.stderr.isatty(), leave=True)


def run_stability(participants: int = 10, out_dir: str | Path = "stability", seed: int = 0, progress: bool = True, *,
                  n_targets: int = 6, timing: Timing = Timing(), offsets_F=DEFAULT_OFFSETS_F,
                  rate_hz: float = 40.0, noise_rms: float = 0.5e-3, method: str = "savgol",
                  window_s: float = 0.5, scenario: str = "default", quick: bool = False,
                  feedback: bool = False) -> list[dict]:
    """Runs the experiment; writes ``stability_trials.csv`` and ``stability_boxplot.png`` in
    ``out_dir`` once every trial is computed, and returns the per-trial rows
    (participant, condition, sensor, rms_acc_m_s2, duration_s, n_samples).

    ``quick``: 2 protrusions and a 0.4 s hold (for tests). ``feedback``: a third condition,
    FEEDBACK_CONDITION."""
    if quick:
        n_targets = min(n_targets, 2)
        timing = dataclasses.replace(timing, hold_s=0.4)
    setup = _Setup(scenario, n_targets)
    rows: list[dict] = []
    conditions = CONDITIONS + ((FEEDBACK_CONDITION,) if feedback else ())
    total = len(conditions) * participants
    bar = progress_bar(total, "stability") if progress else None
    with tempfile.TemporaryDirectory() as workdir:
        for i in range(participants):
            participant = Participant.make(i, seed)
            plan = operator_plan(participant, setup.targets_C, timing)
            for c, condition in enumerate(conditions):
                if bar is not None:
                    bar.set_postfix_str(f"participant {i + 1} {condition}")
                if condition == "freehand":
                    t, p_WF, R_WF = freehand_trajectory(plan, setup.p_W0, setup.R_W0, setup.R_WC)
                else:
                    t, p_WF, R_WF, _ = setup.teleoperated_trajectory(plan, Path(workdir),
                                                                     feedback=condition == FEEDBACK_CONDITION)
                aurora = VirtualAurora(offsets_F, rate_hz=rate_hz, noise_rms=noise_rms,
                                       seed=[seed, i, c])
                t_s, p = aurora.sample(t, p_WF, R_WF)
                rms = acceleration_rms(t_s, p, method, window_s=window_s)
                for s, value in enumerate(rms):
                    rows.append(dict(participant=i + 1, condition=condition, sensor=s + 1,
                                     rms_acc_m_s2=float(value), duration_s=float(t_s[-1] - t_s[0]),
                                     n_samples=len(t_s)))
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_trials_csv(out_dir / "stability_trials.csv", rows)
    plot_boxplot(out_dir / "stability_boxplot.png", rows)
    return rows


TRIAL_COLUMNS = ("participant", "condition", "sensor", "rms_acc_m_s2", "duration_s", "n_samples")


def write_trials_csv(path: Path, rows: list[dict]) -> None:
    with Path(path).open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=TRIAL_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({**r, "rms_acc_m_s2": f"{r['rms_acc_m_s2']:.6g}", "duration_s": f"{r['duration_s']:.4f}"})


def plot_boxplot(path: Path, rows: list[dict]) -> None:
    """Fig. 4(c): RMS ||a|| per condition (freehand, teleoperated, and with the feedback when the
    rows have it), one group of boxes per sensor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sensors = sorted({r["sensor"] for r in rows})
    fig, ax = plt.subplots(figsize=(5.5, 4))
    colors = {"freehand": "tab:orange", "teleoperated": "tab:blue", FEEDBACK_CONDITION: "tab:green"}
    present = [c for c in (*CONDITIONS, FEEDBACK_CONDITION) if any(r["condition"] == c for r in rows)]
    step = len(present) + 1
    for k, s in enumerate(sensors):
        for j, condition in enumerate(present):
            data = [r["rms_acc_m_s2"] for r in rows if r["sensor"] == s and r["condition"] == condition]
            bp = ax.boxplot([data], positions=[step * k + j], widths=0.7, patch_artist=True,
                            medianprops=dict(color="black"))
            bp["boxes"][0].set_facecolor(colors[condition])
    ax.set_xticks([step * k + 0.5 * (len(present) - 1) for k in range(len(sensors))], [f"sensor {s}" for s in sensors])
    ax.set_ylabel("RMS ||a|| (m/s$^2$)")
    ax.set_title("Handling stability (Fig. 4(c))")
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=colors[c], label=c) for c in present])
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
