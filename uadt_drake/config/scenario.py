"""The Scenario: every parameter of a teleoperation run, as dataclasses.

A Scenario has a section per part of the set-up (``mapping``, ``robot``, ``gripper``,
``safety``, ...; the dataclasses here) and a tagged device config per role (``haptic``,
``pedals``, ``panda``, ``gripper_drive``; uadt_drake/config/devices.py). Each field's unit and
meaning is in its docstring, and its range, where it has one, is declared with it (``bounded``,
``checked``, uadt_drake/config/fields.py). Loading and checking: uadt_drake/config/loading.py.

No ``from __future__ import annotations`` here: pydrake.common.yaml reads the real type hints.
"""


import dataclasses as dc
import typing
from pathlib import Path

from pydrake.lcm import DrakeLcmParams

from uadt_drake.config.constants import (FORCEPS_SHAFT_LENGTH, JAW_RANGE, MAX_DURATION, PANDA_MAX_JOINT_ANGLE,
                                         PAPER_TORQUE_LIMIT)
from uadt_drake.config.devices import (LCM_DEVICES, BrowserHaptic, BrowserPedals, ConstantPedals,
                                       Epos4Gripper, HandOnHaptic, KinematicPanda, LcmHaptic, LcmPanda, LcmPedals, Omega7,
                                       ScriptedHaptic, ScriptedPedals, SerialPedals, SimGripper, SimPanda,
                                       ZeroHaptic)
from uadt_drake.config.fields import bounded, checked, vector

DEFAULT_HARDWARE_LCM_URL = "udpm://239.255.76.67:7667?ttl=0"

_ON_THE_SHAFT = f"on the {FORCEPS_SHAFT_LENGTH:g} m shaft"
_JAW = "the jaw's 0 .. 0.35 rad, models/forceps/forceps_jaw.sdf"
_REACH = 2.0
"""Bound of a position in W (m): the Panda reaches 0.855 m from its base; a point of the set-up
(the entrance, the viewer's eye) is within a couple of metres."""
_STEP = "a step long enough to advance the clock, 2 kHz at most"


@dc.dataclass
class Mapping:
    """Equations (1)-(5): scaling, view rotation and the RCM."""
    alpha_t: float = bounded(0.2, gt=0, le=1, what="a scaling")
    """Translational scaling a_t (eq. 1)."""
    alpha_r: float = bounded(0.5, gt=0, le=1, what="a scaling")
    """Rotational scaling a_r (eq. 1)."""
    R_C_in_rpy_deg: typing.List[float] = vector([0.0, 0.0, 180.0], what="angles [roll, pitch, yaw]", unit="deg",
                                                ge=-360, le=360)
    """R_C_in as roll-pitch-yaw (deg): takes the Omega.7 frame into the view frame {C}.
    The default maps a push away from the surgeon to insertion, hand right to image right
    and hand up to image up."""
    view_rpy_deg: typing.Optional[list[float]] = vector(None, n=3, nullable=True, what="angles [roll, pitch, yaw]",
                                                        unit="deg", ge=-360, le=360,
                                                        note="null: the laryngoscope frame")
    """Orientation of the view frame {C} in W as roll-pitch-yaw (deg); x looks into the
    scene, z is monitor-up. None: the laryngoscope's frame (the exoscope looks down it)."""
    rcm_distance: float = bounded(0.13, ge=0.01, le=FORCEPS_SHAFT_LENGTH, what="a distance from the tip", unit="m",
                                 note=_ON_THE_SHAFT)
    """RCM location along the shaft, measured back from the tip (m)."""
    k: float = bounded(20.0, ge=0, le=200, what="a gain", unit="1/s")
    """Drift-correction gain k of eq. 5 (1/s)."""
    min_lever: float = bounded(0.01, ge=0.001, le=0.1, what="a lever", unit="m")
    """Smallest RCM-to-tip lever used in eq. 3 (m)."""


@dc.dataclass
class Robot:
    """The robot-side velocity controller (differential IK at the control rate)."""
    control_period: float = bounded(0.001, ge=0.0005, le=0.01, what="a period", unit="s", note=_STEP)
    """The Panda's 1 kHz command rate (s)."""
    velocity_limit_fraction: float = bounded(0.5, gt=0, le=1, what="a fraction")
    """Fraction of the Panda's joint velocity limits that differential IK may use."""
    acceleration_limit_fraction: float = bounded(0.5, gt=0, le=1, what="a fraction")
    """Fraction of the Panda's joint acceleration limits that differential IK may use."""
    position_limit_margin: float = bounded(0.05, ge=0, le=0.3, what="a margin", unit="rad")
    """Margin kept from each joint position limit (rad)."""


@dc.dataclass
class Gripper:
    """Forceps jaw: range, speed and the motor torque limit."""
    jaw_closed: float = bounded(0.0, ge=0, lt=JAW_RANGE, what="a jaw angle", unit="rad", note=_JAW)
    """Jaw angle when closed (rad); the simulated jaw starts there."""
    jaw_open: float = bounded(0.35, ge=0, le=JAW_RANGE, what="a jaw angle", unit="rad", note=_JAW)
    """Jaw angle when fully open (rad)."""
    max_jaw_speed: float = bounded(1.5, gt=0, le=12.6, what="a speed", unit="rad/s",
                                   note="dVRK's jaw rate limit, 720°/s")
    """Largest jaw set-point speed (rad/s)."""
    max_motor_torque: float = bounded(PAPER_TORQUE_LIMIT, gt=0, le=PAPER_TORQUE_LIMIT, what="a torque", unit="N·m",
                                      note="the paper's motor limit")
    """Motor torque limit (N·m); the paper's motor gives at most 0.5 (PAPER_TORQUE_LIMIT)."""
    max_output_torque: float = bounded(PAPER_TORQUE_LIMIT, gt=0, le=PAPER_TORQUE_LIMIT, what="a torque", unit="N·m",
                                       note="the paper's output limit")
    """Torque limit at the gearhead output, the forceps (N·m; the paper's 0.5): the EPOS4's
    current limit is derived from it with the drive's torque constant and gear."""
    update_period: float = bounded(0.01, ge=0.001, le=0.1, what="a period", unit="s",
                                   note="the EPOS4 takes set-points at 1 kHz at most")
    """Period of the jaw set-point (s): 100 Hz, the rate the EPOS4 takes set-points at."""


@dc.dataclass
class Safety:
    """The safety layer: watchdogs, engage ramp, command limits and the virtual fixture."""
    engage_ramp: float = bounded(0.3, ge=0, le=5, what="a ramp time", unit="s")
    """Time over which the command ramps in after the pedals close (s)."""
    command_filter_time_constant: float = bounded(0.03, ge=0, le=0.5, what="a time constant", unit="s")
    """Time constant of the first-order smoothing of the engaged command (s); 0: none."""
    haptic_timeout: float = bounded(0.05, gt=0, le=1, what="a timeout", unit="s")
    """A haptic sample older than this stops the motion (s)."""
    pedal_timeout: float = bounded(0.1, gt=0, le=1, what="a timeout", unit="s")
    """A pedal signal older than this stops the motion (s)."""
    robot_timeout: float = bounded(0.05, gt=0, le=1, what="a timeout", unit="s")
    """A robot status older than this stops the motion (s)."""
    max_haptic_linear_speed: float = bounded(1.0, gt=0, le=10, what="a speed", unit="m/s",
                                             note="a hand moves at most a few m/s")
    """A haptic sample faster than this is dropped as absurd (m/s)."""
    max_haptic_angular_speed: float = bounded(10.0, gt=0, le=50, what="a speed", unit="rad/s",
                                              note="a wrist turns at most a few turns a second")
    """A haptic sample faster than this is dropped as absurd (rad/s)."""
    cartesian_limit_fraction: float = bounded(0.5, gt=0, le=1, what="a fraction")
    """Fraction of the Panda's Cartesian velocity limits (1.7 m/s, 2.5 rad/s) a command may use."""
    jerk_limit_fraction: float = bounded(0.5, gt=0, le=1, what="a fraction")
    """Fraction of the Panda's joint jerk limits a command may use."""
    singularity_slowdown: float = bounded(17.0, gt=1, le=100, what="a condition number",
                                          note="MoveIt Servo's 17, within a factor of 6")
    """Condition number of the end-effector Jacobian where commands start to slow down
    (MoveIt Servo's threshold; about 9 at the default posture)."""
    singularity_stop: float = bounded(30.0, gt=1, le=200, what="a condition number",
                                      note="MoveIt Servo's 30, within a factor of 7")
    """Condition number where commands stop."""
    lumen_clearance: float = bounded(0.001, ge=0, le=0.02, what="a clearance", unit="m",
                                     note="within the largest entrance, 0.05 m")
    """Clearance kept between the shaft and the laryngoscope's inner wall (m)."""
    shaft_radius: float = bounded(0.002, gt=0, le=0.01, what="a radius", unit="m",
                                  note="the model's shaft is 2 mm, models/forceps/forceps_ee.sdf")
    """Radius of the forceps shaft (m)."""
    lumen_radius: float = bounded(0.008, gt=0, le=0.05, what="a radius", unit="m",
                                  note="as the entrance's radius")
    """Inner radius of the laryngoscope (m)."""
    lumen_length: float = bounded(0.12, gt=0, le=FORCEPS_SHAFT_LENGTH, what="a length", unit="m",
                                  note="no longer than the shaft")
    """Length of the laryngoscope from its entrance (m)."""
    tip_workspace_radius: float = bounded(0.007, gt=0, le=0.05, what="a radius", unit="m",
                                          note="as the entrance's radius")
    """The tip stays within this distance of the laryngoscope axis (m)."""
    tip_depth_range: typing.List[float] = checked(
        default_factory=lambda: [0.10, 0.142],
        check=lambda v: len(v) == 2 and 0 <= v[0] < v[1] <= FORCEPS_SHAFT_LENGTH + 0.1,
        allowed=f"[min, max] depths in m, 0 <= min < max <= {FORCEPS_SHAFT_LENGTH + 0.1:g} (the shaft and 0.1 m)")
    """The tip stays within this depth range along the laryngoscope axis from its entrance (m)."""
    fixture_margin: float = bounded(0.001, gt=0, le=0.01, what="a margin", unit="m",
                                    note="within the lumen's radius")
    """Distance from a boundary where the fixture starts to slow the approach (m)."""
    max_tip_speed: float = bounded(0.03, gt=0, le=0.2, what="a speed", unit="m/s")
    """Largest commanded speed of the forceps tip (m/s); a faster command is scaled down as a whole."""
    max_roll_speed: float = bounded(1.0, gt=0, le=5, what="a speed", unit="rad/s")
    """Largest commanded roll of the forceps about its shaft (rad/s); scaled down as a whole."""
    max_tip_stop_distance: float = bounded(0.00025, gt=0, le=0.01, what="a distance", unit="m")
    """The command is slowed (as a whole) so that, braked, the tip stops within this distance (m);
    the arm's tracking adds to it (0.5 mm in all, measured by the fault suite's fast-hand rows)."""
    max_overrun: float = bounded(0.02, gt=0, le=1, what="a lag", unit="s")
    """With a real Panda (``!LcmPanda``): the Diagram falling behind the wall clock by more
    than this (s) latches the gate ("controller overrun") and stops the arm, which would
    otherwise run each command longer than the Diagram meant."""
    max_clock_offset: float = bounded(0.5, gt=0, le=5, what="a clock offset", unit="s")
    """An LCM haptic or pedal message whose ``utime`` is further than this ahead of the patient
    machine's clock (s) is refused as a second voice and latches the gate
    (uadt_drake/drivers/lcm_haptic.py); one this far behind is late (a stall of this process
    delivers messages late): dropped, and refused only after ``LATE_MESSAGES`` in a row. Two
    hosts under NTP agree within milliseconds."""


@dc.dataclass
class Feedback:
    """Haptic force feedback (uadt_drake/systems/haptic_feedback.py): what the safety layer
    removes from the command, rendered on the Omega.7 as a spring-damper in {in}, and the
    jaw's torque as a gripper force. Published on LCM when the haptic device is !LcmHaptic."""
    stiffness: float = bounded(300.0, ge=0, le=2000, what="a stiffness", unit="N/m")
    """Spring toward the admissible motion, on the hand's excess displacement in {in} (N/m)."""
    damping: float = bounded(5.0, ge=0, le=50, what="a damping", unit="N·s/m")
    """Damper on the removed hand velocity in {in} (N·s/m)."""
    max_force: float = bounded(3.0, gt=0, le=3, what="a force cap", unit="N")
    """Cap on the translational feedback force (N)."""
    gripper_force_per_torque: float = bounded(4.0, ge=0, le=20, what="a gain", unit="N/(N·m)",
                                              note="the cap, 2 N, at a tenth of the 0.5 N·m jaw torque")
    """Gripper force per jaw motor torque (N per N·m)."""
    max_gripper_force: float = bounded(2.0, gt=0, le=2, what="a force cap", unit="N")
    """Cap on the gripper force (N)."""
    channel: str = "UADT_HAPTIC_FEEDBACK"
    """LCM channel of uadt.lcmt_haptic_feedback."""
    publish_period: float = bounded(0.001, ge=0.0005, le=0.01, what="a period", unit="s", note=_STEP)
    """How often the feedback is published (s)."""


@dc.dataclass
class ViewCorridor:
    """The microscope's line of sight through the laryngoscope, kept clear of the shaft
    (uadt_drake/systems/view_corridor.py): a cone with its apex at ``target``, around the
    axis from ``target`` to ``eye``. None for either point: the exoscope's view (its camera
    and target, uadt_drake.station.camera_poses)."""
    half_angle_deg: float = bounded(1.0, gt=0, lt=30, what="a half-angle", unit="deg")
    """Half-angle of the cone (deg)."""
    eye: typing.Optional[list[float]] = vector(None, n=3, nullable=True, what="coordinates [x, y, z]", unit="m",
                                               ge=-_REACH, le=_REACH, note="null: the exoscope camera")
    """The viewer's position in W (m); None: the exoscope camera."""
    target: typing.Optional[list[float]] = vector(None, n=3, nullable=True, what="coordinates [x, y, z]",
                                                  unit="m", ge=-_REACH, le=_REACH,
                                                  note="null: the exoscope's target")
    """Where the line of sight ends, the cone's apex, in W (m); None: the exoscope's target."""
    tip_length: float = bounded(0.03, ge=0, lt=0.2, what="a length", unit="m", note=_ON_THE_SHAFT)
    """The shaft's last stretch before the tip, left out of the check: the tip works where the
    line of sight ends (m)."""
    margin: float = bounded(0.0005, gt=0, le=0.01, what="a margin", unit="m", note="within the lumen's radius")
    """Distance from the cone where the slow-down starts (m)."""


@dc.dataclass
class InitialPosture:
    """How the starting posture is solved: the shaft through the laryngoscope entrance at
    the RCM location, along the laryngoscope's axis; IK picks the joints."""
    q_seed: typing.List[float] = vector([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785], what="joint angles", unit="rad",
                                        ge=-PANDA_MAX_JOINT_ANGLE, le=PANDA_MAX_JOINT_ANGLE,
                                        note="the Panda's joint limits")
    """Seed and nominal posture for the IK (rad)."""
    joint_margin: float = bounded(0.15, ge=0, le=0.5, what="a margin", unit="rad")
    """Margin from the joint limits that the solved posture keeps (rad)."""


@dc.dataclass
class Entrance:
    """The registered laryngoscope entrance, in the robot's world frame W (written by
    ``uadt-drake register``, uadt_drake/apps/register.py)."""
    center: typing.List[float] = vector([0.0, 0.0, 0.0], what="coordinates", unit="m", ge=-_REACH, le=_REACH,
                                        note="the Panda reaches 0.855 m")
    """Centre of the entrance rim (m)."""
    axis: typing.List[float] = checked(
        default_factory=lambda: [1.0, 0.0, 0.0],
        check=lambda v: len(v) == 3 and 0.5 < sum(x * x for x in v) < 2,
        allowed="a unit vector of 3 components")
    """Unit vector along the laryngoscope, pointing into it."""
    radius: float = bounded(0.008, gt=0.002, le=0.05, what="a radius", unit="m")
    """Inner radius of the entrance (m); the lumen fixture uses it."""
    residual_mm: float = bounded(0.0, ge=0, le=100, what="a residual", unit="mm")
    """RMS distance of the touched points from the fitted rim (mm), as registered."""


@dc.dataclass
class Realtime:
    """The real-time process of the commands that keep the 1 kHz loop (``run``, and
    ``sim --interactive``, ``panda-sim-driver`` on their scenario; uadt_drake/realtime.py):
    SCHED_FIFO, the memory locked, the garbage collector kept out of the loop, a CPU set; and
    ``run``'s warm-up, in which the step's cost is measured before anything may move."""
    enabled: bool = True
    """Set the process up for real time (what is refused is said, with how to grant it, and the
    run goes on without it)."""
    scheduler: str = checked("fifo", check=lambda v: v in ("fifo", "nice", "fifo_loop"),
                             allowed="fifo, nice or fifo_loop")
    """``fifo``: every thread SCHED_FIFO at ``priority`` (``run``, the drivers). ``nice``: the
    ordinary scheduler at the CFS weight of ``nice`` (a simulation whose input, a browser on the
    same machine, must not be starved). ``fifo_loop``: SCHED_FIFO and ``cpus`` on the loop's
    thread only, the process's other threads (the console's web server) at ``nice`` on every CPU
    (``sim --interactive``; uadt_drake/realtime.py)."""
    priority: int = bounded(80, ge=1, le=99, what="a SCHED_FIFO priority")
    """SCHED_FIFO priority of every thread of the process (libfranka takes 99, the highest)."""
    nice: int = bounded(-10, ge=-20, le=19, what="a nice value")
    """With ``scheduler: nice``: the nice value of every thread (-10 weighs 9.3 ordinary processes)."""
    lock_memory: bool = True
    """Lock the process's memory (mlockall): no page fault or paging in the loop."""
    cpus: typing.List[int] = checked(
        default_factory=list, check=lambda v: all(isinstance(c, int) and c >= 0 for c in v),
        allowed="[] (every CPU) or a list of CPU numbers [0, 1, ...]")
    """The CPUs the process may run on; empty: every CPU."""
    hold_cpus_awake: bool = False
    """With ``scheduler: fifo`` or ``fifo_loop``: keep the CPUs out of their idle states while
    the process runs (0 µs written to /dev/cpu_dma_latency and held open, the kernel's PM QoS
    request, as rt-tests' cyclictest does; idle CPUs then poll, which costs power). A CPU woken
    from idle for each tick wakes late: on this project's 2-core virtual machine a SCHED_FIFO
    1 ms sleep woke 1726 µs late at p99, 49 µs with the request. Off by default: there, in
    ``bench --run --duration 30`` pairs, it lowered the step's median at load 0 (657-663 against
    839-848 µs; overruns 15 and 0 against 17 and 4) but not at load 2 (overruns 25 and 11
    against 9 and 3); on a real-time PC with deep C-states, turn it on and measure."""
    warmup: float = bounded(0.5, ge=0.1, le=10, what="a warm-up", unit="s")
    """``run``: the loop's first seconds, with the arm held, before the overrun check arms; the
    step's cost is measured over their second half (s)."""
    max_step_fraction: float = bounded(0.8, gt=0, le=1, what="a fraction")
    """``run`` refuses to start when the p99 of the step's cost in the warm-up exceeds this
    fraction of ``robot.control_period``."""
    check_headroom: bool = True
    """``run`` with a real arm (``!LcmPanda`` on the wall clock) refuses to start without that
    headroom; false: the figures are printed, the run goes on."""


@dc.dataclass
class Scenario:
    """One teleoperation run."""
    duration: float = bounded(12.0, gt=0, le=MAX_DURATION, what="a duration", unit="s", note="a day at most")
    """Simulated time (s)."""
    log_period: float = bounded(0.005, ge=0.001, le=0.01, what="a period", unit="s",
                                note="100 Hz or faster, 1 kHz at most")
    """Sampling period of the session log (s); at most 0.01 (100 Hz)."""
    directives: str = "package://uadt_drake_models/teleop.dmd.yaml"
    """Model directives of the scene (robot, end-effector, laryngoscope, phantom)."""
    lcm_buses: typing.Mapping[str, DrakeLcmParams] = dc.field(default_factory=dict)
    """LCM buses by name. Empty: one bus "default", in-process (memq://) when every device
    is simulated, UDP multicast with ttl=0 (nothing leaves this host) when any device talks
    LCM. Set it to reach another host."""
    haptic: typing.Union[ScriptedHaptic, ZeroHaptic, LcmHaptic, Omega7, BrowserHaptic, HandOnHaptic] = dc.field(
        default_factory=ScriptedHaptic)
    pedals: typing.Union[ScriptedPedals, ConstantPedals, LcmPedals, SerialPedals, BrowserPedals] = dc.field(
        default_factory=ScriptedPedals)
    panda: typing.Union[SimPanda, KinematicPanda, LcmPanda] = dc.field(default_factory=SimPanda)
    gripper_drive: typing.Union[SimGripper, Epos4Gripper] = dc.field(default_factory=SimGripper)
    mapping: Mapping = dc.field(default_factory=Mapping)
    robot: Robot = dc.field(default_factory=Robot)
    gripper: Gripper = dc.field(default_factory=Gripper)
    safety: Safety = dc.field(default_factory=Safety)
    initial_posture: InitialPosture = dc.field(default_factory=InitialPosture)
    realtime: Realtime = dc.field(default_factory=Realtime)
    feedback: typing.Optional[Feedback] = None
    """Haptic force feedback; None: off."""
    view_corridor: typing.Optional[ViewCorridor] = None
    """The view-corridor constraint; None: off."""
    entrance: typing.Optional[Entrance] = None
    """The laryngoscope entrance as registered on the real set-up (``uadt-drake register``
    writes it); null: the model's (``directives``)."""
    base_dir: str = ""
    """Folder that relative file names in this scenario are taken from (set by the loader)."""

    def uses_browser(self) -> bool:
        """Whether the browser console plays the haptic device or the pedals."""
        return isinstance(self.haptic, BrowserHaptic) or isinstance(self.pedals, BrowserPedals)

    def uses_lcm(self) -> bool:
        """Whether a device talks LCM (its config is one of LCM_DEVICES)."""
        return any(isinstance(device, LCM_DEVICES) for device in (self.haptic, self.pedals, self.panda))

    def lcm_bus_params(self) -> dict:
        """The LCM buses to create (name -> DrakeLcmParams), defaults filled in."""
        if self.lcm_buses:
            return dict(self.lcm_buses)
        url = DEFAULT_HARDWARE_LCM_URL if self.uses_lcm() else "memq://"
        return {"default": DrakeLcmParams(lcm_url=url)}

    def resolve(self, filename: str) -> Path:
        path = Path(filename)
        return path if path.is_absolute() else Path(self.base_dir or ".") / path
