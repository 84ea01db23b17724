"""The scenario: every parameter of a teleoperation run, loaded from YAML into dataclasses.

Named scenarios live together in ``uadt_drake/scenarios.yaml``. A run is configured by
``load_scenario("default")``, by a YAML file holding one scenario at its root, or by
``FILE.yaml:NAME`` for a named scenario inside a file. The YAML is checked field by field
before it is loaded (pydrake.common.yaml does the loading), so a misspelt field, a wrong
type or an out-of-range value stops the program with a message naming the field and what
it allows, before anything is built or moves.
"""


import collections.abc
import dataclasses as dc
import math
import reprlib
import typing
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed
from pydrake.lcm import DrakeLcmParams

from uadt_drake.drivers.lcm_haptic import LcmHaptic, LcmPedals
from uadt_drake.drivers.epos4 import Epos4Gripper
from uadt_drake.drivers.omega import OmegaConfig
from uadt_drake.drivers.pedal_serial import SerialPedals
from uadt_drake.drivers.panda_lcm import LcmPanda
from uadt_drake.apps.register import Entrance

PACKAGE_DIR = Path(__file__).resolve().parent.parent
SCENARIOS_FILE = PACKAGE_DIR / "scenarios.yaml"
# The models ship inside the package (``uadt_drake/models`` in a wheel, mapped from the
# top-level ``models/`` by pyproject.toml); a checkout or an editable install reads them there.
MODELS_DIR = next((d for d in (PACKAGE_DIR / "models", PACKAGE_DIR.parent / "models")
                   if (d / "package.xml").is_file()), PACKAGE_DIR / "models")


DEFAULT_HARDWARE_LCM_URL = "udpm://239.255.76.67:7667?ttl=0"


class ScenarioError(ValueError):
    """A scenario is invalid; the message names the field and what it allows."""


# Devices: each is a tagged config (``!ScriptedHaptic {...}``) that says which device plays
# the role. Hardware devices join these unions; the Diagram's ports stay the same.

@dc.dataclass
class ScriptedHaptic:
    """An Omega.7 stand-in replaying a haptic CSV (t,vx,vy,vz,wx,wy,wz,gripper,pedal).
    A relative path is taken from the folder of the file that names it."""
    file: str = "sessions/demo.csv"


@dc.dataclass
class HandOnHaptic:
    """The operator's hand holding the Omega.7 (uadt_drake/standins/hand.py): a haptic CSV says
    how the hand means to move, the handle follows it through the grip (a spring-damper) and
    the feedback force (``feedback``) pushes it back. A relative path is taken from the folder
    of the file that names it."""
    file: str = "sessions/demo.csv"
    mass: float = 0.3
    """Handle and hand (kg)."""
    stiffness: float = 150.0
    """The grip (N/m)."""
    damping: float = 5.0
    """The grip (N·s/m)."""


@dc.dataclass
class ZeroHaptic:
    """The haptic device held still, its gripper at ``gripper_opening`` (0 closed, 1 open)."""
    gripper_opening: float = 0.0


@dc.dataclass
class Omega7(OmegaConfig):
    """The Force Dimension Omega.7 on this machine, through the Force Dimension SDK
    (optional extra: pip install forcedimension-core, and the SDK's libdrd.so)."""


@dc.dataclass
class BrowserHaptic:
    """The keyboard and a gamepad of the browser console (``uadt-drake sim --interactive``).
    A key or a full stick deflection moves the hand at ``linear_speed`` / ``angular_speed``
    in the direction it names on the monitor; the mapping then scales it like the Omega.7's."""
    linear_speed: float = 0.03
    """Hand speed of one motion key (m/s), before the translational scaling."""
    angular_speed: float = 1.0
    """Hand roll rate of one roll key (rad/s), before the rotational scaling."""
    gripper_speed: float = 1.5
    """Rate at which a jaw key opens or closes the gripper (full range per s)."""
    gripper_opening: float = 0.5
    """Gripper opening at start-up (0 closed, 1 open)."""
    sample_period: float = 0.01
    """How often the browser's latest input is sampled into the Diagram (s)."""


@dc.dataclass
class BrowserPedals:
    """The browser console's pedals: both held (the hold button, keys Z and X together,
    or a gamepad's two shoulder buttons). A page silent for ``timeout`` reads as released."""
    timeout: float = 0.75
    """Wall-clock age after which the console's last input no longer counts as held (s)."""


@dc.dataclass
class ScriptedPedals:
    """The pedals as recorded in the ``pedal`` column of the scripted haptic CSV."""


@dc.dataclass
class ConstantPedals:
    """Both pedals held (``pressed: true``) or released for the whole run."""
    pressed: bool = False


@dc.dataclass
class SimPanda:
    """A simulated Panda in joint-velocity mode: the velocity command is integrated to a
    joint reference that an inverse-dynamics controller (the Panda's own joint controller,
    with gravity compensation) tracks on a discrete MultibodyPlant."""
    time_step: float = 0.001
    kp: float = 2500.0
    kd: float = 100.0
    ki: float = 0.0


@dc.dataclass
class SimGripper:
    """A simulated jaw drive: a PD position servo limited to ``max_motor_torque``."""
    kp: float = 2.0
    kd: float = 0.05


@dc.dataclass
class Mapping:
    """Equations (1)-(5): scaling, view rotation and the RCM."""
    alpha_t: float = 0.2
    """Translational scaling a_t (eq. 1)."""
    alpha_r: float = 0.5
    """Rotational scaling a_r (eq. 1)."""
    R_C_in_rpy_deg: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 180.0])
    """R_C_in as roll-pitch-yaw (deg): takes the Omega.7 frame into the view frame {C}.
    The default maps a push away from the surgeon to insertion, hand right to image right
    and hand up to image up."""
    view_rpy_deg: typing.Optional[typing.List[float]] = None
    """Orientation of the view frame {C} in W as roll-pitch-yaw (deg); x looks into the
    scene, z is monitor-up. None: the laryngoscope's frame (the exoscope looks down it)."""
    rcm_distance: float = 0.13
    """RCM location along the shaft, measured back from the tip (m)."""
    k: float = 20.0
    """Drift-correction gain k of eq. 5 (1/s)."""
    min_lever: float = 0.01
    """Smallest RCM-to-tip lever used in eq. 3 (m)."""


@dc.dataclass
class Robot:
    """The robot-side velocity controller (differential IK at the control rate)."""
    control_period: float = 0.001
    """The Panda's 1 kHz command rate (s)."""
    velocity_limit_fraction: float = 0.5
    """Fraction of the Panda's joint velocity limits that differential IK may use."""
    acceleration_limit_fraction: float = 0.5
    """Fraction of the Panda's joint acceleration limits that differential IK may use."""
    position_limit_margin: float = 0.05
    """Margin kept from each joint position limit (rad)."""


@dc.dataclass
class Gripper:
    """Forceps jaw: range, speed and the motor torque limit."""
    jaw_closed: float = 0.0
    """Jaw angle when closed (rad)."""
    jaw_open: float = 0.35
    """Jaw angle when fully open (rad)."""
    max_jaw_speed: float = 1.5
    """Largest jaw set-point speed (rad/s)."""
    max_motor_torque: float = 0.5
    """Motor torque limit (N·m); the paper's motor gives at most 0.5."""
    max_output_torque: float = 0.5
    """Torque limit at the gearhead output, the forceps (N·m; the paper's 0.5): the EPOS4's
    current limit is derived from it with the drive's torque constant and gear."""
    update_period: float = 0.01
    """Period of the jaw set-point (s): 100 Hz, the rate the EPOS4 takes set-points at."""


@dc.dataclass
class Safety:
    """The safety layer: watchdogs, engage ramp, command limits and the virtual fixture."""
    engage_ramp: float = 0.3
    """Time over which the command ramps in after the pedals close (s)."""
    command_filter_time_constant: float = 0.03
    """Time constant of the first-order smoothing of the engaged command (s); 0: none."""
    haptic_timeout: float = 0.05
    """A haptic sample older than this stops the motion (s)."""
    pedal_timeout: float = 0.1
    """A pedal signal older than this stops the motion (s)."""
    robot_timeout: float = 0.05
    """A robot status older than this stops the motion (s)."""
    max_haptic_linear_speed: float = 1.0
    """A haptic sample faster than this is dropped as absurd (m/s)."""
    max_haptic_angular_speed: float = 10.0
    """A haptic sample faster than this is dropped as absurd (rad/s)."""
    cartesian_limit_fraction: float = 0.5
    """Fraction of the Panda's Cartesian velocity limits (1.7 m/s, 2.5 rad/s) a command may use."""
    jerk_limit_fraction: float = 0.5
    """Fraction of the Panda's joint jerk limits a command may use."""
    singularity_slowdown: float = 17.0
    """Condition number of the end-effector Jacobian where commands start to slow down
    (MoveIt Servo's threshold; about 9 at the default posture)."""
    singularity_stop: float = 30.0
    """Condition number where commands stop."""
    lumen_clearance: float = 0.001
    """Clearance kept between the shaft and the laryngoscope's inner wall (m)."""
    shaft_radius: float = 0.002
    """Radius of the forceps shaft (m)."""
    lumen_radius: float = 0.008
    """Inner radius of the laryngoscope (m)."""
    lumen_length: float = 0.12
    """Length of the laryngoscope from its entrance (m)."""
    tip_workspace_radius: float = 0.007
    """The tip stays within this distance of the laryngoscope axis (m)."""
    tip_depth_range: typing.List[float] = dc.field(default_factory=lambda: [0.10, 0.142])
    """The tip stays within this depth range along the laryngoscope axis from its entrance (m)."""
    fixture_margin: float = 0.001
    """Distance from a boundary where the fixture starts to slow the approach (m)."""
    max_tip_speed: float = 0.03
    """Largest commanded speed of the forceps tip (m/s); a faster command is scaled down as a whole."""
    max_roll_speed: float = 1.0
    """Largest commanded roll of the forceps about its shaft (rad/s); scaled down as a whole."""
    max_tip_stop_distance: float = 0.00025
    """The command is slowed (as a whole) so that, braked, the tip stops within this distance (m);
    the arm's tracking adds to it (0.5 mm in all, measured by the fault suite's fast-hand rows)."""
    max_overrun: float = 0.02
    """With a real Panda (``!LcmPanda``): the Diagram falling behind the wall clock by more
    than this (s) latches the gate ("controller overrun") and stops the arm, which would
    otherwise run each command longer than the Diagram meant."""


@dc.dataclass
class Feedback:
    """Haptic force feedback (uadt_drake/systems/haptic_feedback.py): what the safety layer
    removes from the command, rendered on the Omega.7 as a spring-damper in {in}, and the
    jaw's torque as a gripper force. Published on LCM when the haptic device is !LcmHaptic."""
    stiffness: float = 300.0
    """Spring toward the admissible motion, on the hand's excess displacement in {in} (N/m)."""
    damping: float = 5.0
    """Damper on the removed hand velocity in {in} (N·s/m)."""
    max_force: float = 3.0
    """Cap on the translational feedback force (N)."""
    gripper_force_per_torque: float = 4.0
    """Gripper force per jaw motor torque (N per N·m)."""
    max_gripper_force: float = 2.0
    """Cap on the gripper force (N)."""
    channel: str = "UADT_HAPTIC_FEEDBACK"
    """LCM channel of uadt.lcmt_haptic_feedback."""
    publish_period: float = 0.001
    """How often the feedback is published (s)."""


@dc.dataclass
class ViewCorridor:
    """The microscope's line of sight through the laryngoscope, kept clear of the shaft
    (uadt_drake/systems/view_corridor.py): a cone with its apex at ``target``, around the
    axis from ``target`` to ``eye``. None for either point: the exoscope's view (its camera
    and target, uadt_drake.apps.interactive.camera_poses)."""
    half_angle_deg: float = 1.0
    """Half-angle of the cone (deg)."""
    eye: typing.Optional[typing.List[float]] = None
    """The viewer's position in W (m); None: the exoscope camera."""
    target: typing.Optional[typing.List[float]] = None
    """Where the line of sight ends, the cone's apex, in W (m); None: the exoscope's target."""
    tip_length: float = 0.03
    """The shaft's last stretch before the tip, left out of the check: the tip works where the
    line of sight ends (m)."""
    margin: float = 0.0005
    """Distance from the cone where the slow-down starts (m)."""


@dc.dataclass
class InitialPosture:
    """How the starting posture is solved: the shaft through the laryngoscope entrance at
    the RCM location, along the laryngoscope's axis; IK picks the joints."""
    q_seed: typing.List[float] = dc.field(
        default_factory=lambda: [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    """Seed and nominal posture for the IK (rad)."""
    joint_margin: float = 0.15
    """Margin from the joint limits that the solved posture keeps (rad)."""


@dc.dataclass
class Scenario:
    """One teleoperation run."""
    duration: float = 12.0
    """Simulated time (s)."""
    log_period: float = 0.005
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
    panda: typing.Union[SimPanda, LcmPanda] = dc.field(default_factory=SimPanda)
    gripper_drive: typing.Union[SimGripper, Epos4Gripper] = dc.field(default_factory=SimGripper)
    mapping: Mapping = dc.field(default_factory=Mapping)
    robot: Robot = dc.field(default_factory=Robot)
    gripper: Gripper = dc.field(default_factory=Gripper)
    safety: Safety = dc.field(default_factory=Safety)
    initial_posture: InitialPosture = dc.field(default_factory=InitialPosture)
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
        return any(type(device).__name__.startswith("Lcm")
                   for device in (self.haptic, self.pedals, self.panda))

    def lcm_bus_params(self) -> dict:
        """The LCM buses to create (name -> DrakeLcmParams), defaults filled in."""
        if self.lcm_buses:
            return dict(self.lcm_buses)
        url = DEFAULT_HARDWARE_LCM_URL if self.uses_lcm() else "memq://"
        return {"default": DrakeLcmParams(lcm_url=url)}

    def resolve(self, filename: str) -> Path:
        path = Path(filename)
        return path if path.is_absolute() else Path(self.base_dir or ".") / path


# Value checks: (field path, predicate, what is allowed). -------------------------------
def _positive(x): return x > 0
def _nonnegative(x): return x >= 0
def _fraction(x): return 0 < x <= 1


_VALUE_RULES: dict[str, tuple[typing.Callable, str]] = {
    "duration": (_positive, "a duration > 0 s"),
    "log_period": (lambda x: 0 < x <= 0.01, "a period in (0, 0.01] s (100 Hz or faster)"),
    "haptic.gripper_opening": (lambda x: 0 <= x <= 1, "an opening in [0, 1]"),
    "haptic.mass": (lambda x: 0 < x <= 5, "a mass in (0, 5] kg"),
    "haptic.stiffness": (lambda x: 0 < x <= 5000, "a stiffness in (0, 5000] N/m"),
    "haptic.damping": (lambda x: 0 <= x <= 100, "a damping in [0, 100] N·s/m"),
    "haptic.linear_speed": (lambda x: 0 < x <= 0.2, "a hand speed in (0, 0.2] m/s"),
    "haptic.angular_speed": (lambda x: 0 < x <= 3, "a roll rate in (0, 3] rad/s"),
    "haptic.gripper_speed": (lambda x: 0 < x <= 10, "a rate in (0, 10] openings/s"),
    "haptic.sample_period": (lambda x: 0 < x <= 0.05, "a period in (0, 0.05] s"),
    "haptic.timeout": (lambda x: 0 < x <= 1, "a timeout in (0, 1] s"),
    "haptic.frozen_timeout": (lambda x: 0 <= x <= 5, "a time in [0, 5] s (0: not checked)"),
    "panda.status_timeout": (lambda x: 0 < x <= 60, "a timeout in (0, 60] s"),
    "panda.status_loss_timeout": (lambda x: 0 < x <= 1, "a timeout in (0, 1] s"),
    "panda.min_status_rate": (lambda x: 0 <= x <= 1000, "a rate in [0, 1000] Hz"),
    "pedals.timeout": (lambda x: 0 < x <= 1, "a timeout in (0, 1] s"),
    "haptic.gripper_source": (lambda x: x in ("gap", "angle"), "'gap' or 'angle'"),
    "panda.time_step": (lambda x: 0 < x <= 0.002, "a plant time step in (0, 0.002] s"),
    "panda.kp": (_positive, "a gain > 0"),
    "panda.kd": (_positive, "a gain > 0"),
    "panda.ki": (_nonnegative, "a gain >= 0"),
    "gripper_drive.kp": (_positive, "a gain > 0"),
    "gripper_drive.kd": (_nonnegative, "a gain >= 0"),
    "mapping.alpha_t": (lambda x: 0 < x <= 1, "a scaling in (0, 1]"),
    "mapping.alpha_r": (lambda x: 0 < x <= 1, "a scaling in (0, 1]"),
    "mapping.R_C_in_rpy_deg": (lambda v: len(v) == 3, "3 angles [roll, pitch, yaw] in degrees"),
    "mapping.view_rpy_deg": (lambda v: v is None or len(v) == 3,
                             "null (the laryngoscope frame) or 3 angles in degrees"),
    "mapping.rcm_distance": (lambda x: 0.01 <= x <= 0.22, "a distance from the tip in [0.01, 0.22] m (on the 0.22 m shaft)"),
    "mapping.k": (lambda x: 0 <= x <= 200, "a gain in [0, 200] 1/s"),
    "mapping.min_lever": (lambda x: 0.001 <= x <= 0.1, "a lever in [0.001, 0.1] m"),
    "robot.control_period": (lambda x: 0 < x <= 0.01, "a period in (0, 0.01] s"),
    "robot.velocity_limit_fraction": (_fraction, "a fraction in (0, 1]"),
    "robot.acceleration_limit_fraction": (_fraction, "a fraction in (0, 1]"),
    "robot.position_limit_margin": (lambda x: 0 <= x <= 0.3, "a margin in [0, 0.3] rad"),
    "gripper.max_jaw_speed": (_positive, "a speed > 0 rad/s"),
    "gripper.update_period": (lambda x: 0 < x <= 0.1, "a period in (0, 0.1] s"),
    "gripper.max_motor_torque": (lambda x: 0 < x <= 0.5, "a torque in (0, 0.5] N·m (the paper's motor limit)"),
    "gripper.max_output_torque": (lambda x: 0 < x <= 0.5, "a torque in (0, 0.5] N·m (the paper's output limit)"),
    "initial_posture.q_seed": (lambda v: len(v) == 7, "7 joint angles in rad"),
    "safety.engage_ramp": (lambda x: 0 <= x <= 5, "a ramp time in [0, 5] s"),
    "safety.command_filter_time_constant": (lambda x: 0 <= x <= 0.5, "a time constant in [0, 0.5] s"),
    "safety.haptic_timeout": (lambda x: 0 < x <= 1, "a timeout in (0, 1] s"),
    "safety.pedal_timeout": (lambda x: 0 < x <= 1, "a timeout in (0, 1] s"),
    "safety.robot_timeout": (lambda x: 0 < x <= 1, "a timeout in (0, 1] s"),
    "safety.max_haptic_linear_speed": (_positive, "a speed > 0 m/s"),
    "safety.max_haptic_angular_speed": (_positive, "a speed > 0 rad/s"),
    "safety.cartesian_limit_fraction": (_fraction, "a fraction in (0, 1]"),
    "safety.jerk_limit_fraction": (_fraction, "a fraction in (0, 1]"),
    "safety.singularity_slowdown": (lambda x: x > 1, "a condition number > 1"),
    "safety.singularity_stop": (lambda x: x > 1, "a condition number > 1"),
    "safety.lumen_clearance": (_nonnegative, "a clearance >= 0 m"),
    "safety.shaft_radius": (_positive, "a radius > 0 m"),
    "safety.lumen_radius": (_positive, "a radius > 0 m"),
    "safety.lumen_length": (_positive, "a length > 0 m"),
    "safety.tip_workspace_radius": (_positive, "a radius > 0 m"),
    "safety.tip_depth_range": (lambda v: len(v) == 2 and v[0] < v[1], "[min, max] depths in m, min < max"),
    "safety.fixture_margin": (_positive, "a margin > 0 m"),
    "safety.max_tip_speed": (lambda x: 0 < x <= 0.2, "a speed in (0, 0.2] m/s"),
    "safety.max_roll_speed": (lambda x: 0 < x <= 5, "a speed in (0, 5] rad/s"),
    "safety.max_tip_stop_distance": (lambda x: 0 < x <= 0.01, "a distance in (0, 0.01] m"),
    "safety.max_overrun": (lambda x: 0 < x <= 1, "a lag in (0, 1] s"),
    "initial_posture.joint_margin": (lambda x: 0 <= x <= 0.5, "a margin in [0, 0.5] rad"),
    "feedback.stiffness": (lambda x: 0 <= x <= 2000, "a stiffness in [0, 2000] N/m"),
    "feedback.damping": (lambda x: 0 <= x <= 50, "a damping in [0, 50] N·s/m"),
    "feedback.max_force": (lambda x: 0 < x <= 3, "a force cap in (0, 3] N"),
    "feedback.gripper_force_per_torque": (_nonnegative, "a gain >= 0 N/(N·m)"),
    "feedback.max_gripper_force": (lambda x: 0 < x <= 2, "a force cap in (0, 2] N"),
    "feedback.publish_period": (lambda x: 0 < x <= 0.01, "a period in (0, 0.01] s"),
    "view_corridor.half_angle_deg": (lambda x: 0 < x < 30, "a half-angle in (0, 30) deg"),
    "view_corridor.eye": (lambda v: v is None or len(v) == 3, "null (the exoscope) or a point [x, y, z] in m"),
    "view_corridor.target": (lambda v: v is None or len(v) == 3, "null (the exoscope) or a point [x, y, z] in m"),
    "view_corridor.margin": (_positive, "a margin > 0 m"),
    "view_corridor.tip_length": (lambda x: 0 <= x < 0.2, "a length in [0, 0.2) m (on the 0.22 m shaft)"),
    "entrance.center": (lambda v: len(v) == 3, "3 coordinates in m"),
    "entrance.axis": (lambda v: len(v) == 3 and sum(x * x for x in v) > 0.5, "a unit vector of 3 components"),
    "entrance.radius": (lambda x: 0.002 < x <= 0.05, "a radius in (0.002, 0.05] m"),
    "entrance.residual_mm": (_nonnegative, "a residual >= 0 mm"),
}


MAX_SCENARIO_BYTES = 1_000_000
"""The largest scenario file read (a scenario takes a few kB)."""
MAX_YAML_VALUES = 10_000
"""The most values a scenario's YAML may hold once its aliases are expanded (a scenario has
about 150); bounds what an alias bomb (an alias of aliases of aliases...) can cost."""


_REPR = reprlib.Repr()
_REPR.maxstring, _REPR.maxother, _REPR.maxlist, _REPR.maxdict, _REPR.maxlevel = 60, 60, 8, 8, 2


def _show(value) -> str:
    """``value`` for a message: its repr, cut short (a huge value is not repeated back)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10 ** 30:
        return f"a {len(str(abs(value)))}-digit integer"
    text = _REPR.repr(value)
    return text if len(text) <= 120 else text[:117] + "..."


def _type_name(tp) -> str:
    if typing.get_origin(tp) is typing.Union:
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if typing.get_origin(tp) in (list, typing.List):
        return f"a list of {_type_name(typing.get_args(tp)[0])}"
    return {float: "a number", int: "an integer", bool: "true/false", str: "a string",
            type(None): "null"}.get(tp, getattr(tp, "__name__", str(tp)))


def _check(value, tp, path: str, where: str) -> None:
    """Walks raw YAML ``value`` against the dataclass type ``tp``; raises ScenarioError."""
    origin = typing.get_origin(tp)
    if origin is typing.Union:
        options = typing.get_args(tp)
        if value is None and type(None) in options:
            return
        classes = [o for o in options if dc.is_dataclass(o)]
        if classes:
            tag = getattr(value, "_yaml_tag", None)
            names = [c.__name__ for c in classes]
            match = [c for c in classes if c.__name__ == tag]
            if tag is None and len(classes) > 1:
                raise ScenarioError(
                    f"{where}: field '{path}' needs a type tag, one of {', '.join('!' + n for n in names)}")
            if tag is not None and not match:
                raise ScenarioError(
                    f"{where}: field '{path}' has tag !{tag}; allowed: {', '.join('!' + n for n in names)}")
            _check(value, match[0] if match else classes[0], path, where)
            return
        non_none = [o for o in options if o is not type(None)]
        _check(value, non_none[0], path, where)
        return
    if origin in (dict, typing.Mapping, collections.abc.Mapping):
        if not isinstance(value, dict):
            raise ScenarioError(f"{where}: field '{path}' must be a mapping of names to settings")
        for key, sub in value.items():
            if not isinstance(key, str):
                raise ScenarioError(f"{where}: field '{path}' has a non-string key {_show(key)}")
            _check(sub, typing.get_args(tp)[1], f"{path}.{key}", where)
        return
    if hasattr(tp, "__fields__") and not dc.is_dataclass(tp):   # Drake's bound config structs
        if not isinstance(value, dict):
            raise ScenarioError(f"{where}: field '{path}' must be a mapping of {tp.__name__}'s fields")
        fields = {f.name: f.type for f in tp.__fields__}
        for key, sub in value.items():
            if key not in fields:
                raise ScenarioError(
                    f"{where}: unknown field '{path}.{key}'; {tp.__name__} has: {', '.join(fields)}")
            _check(sub, fields[key], f"{path}.{key}", where)
        return
    if dc.is_dataclass(tp):
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise ScenarioError(f"{where}: field '{path}' must be a mapping of {tp.__name__}'s fields")
        fields = {f.name: f for f in dc.fields(tp)}
        for key, sub in value.items():
            if key not in fields:
                prefix = f"{path}." if path else ""
                raise ScenarioError(
                    f"{where}: unknown field '{prefix}{key}'; {tp.__name__} has: {', '.join(fields)}")
            hints = typing.get_type_hints(tp)
            _check(sub, hints[key], f"{path}.{key}" if path else key, where)
        return
    if origin in (list, typing.List):
        if not isinstance(value, list):
            raise ScenarioError(f"{where}: field '{path}' must be {_type_name(tp)}, got {_show(value)}")
        for i, item in enumerate(value):
            _check(item, typing.get_args(tp)[0], f"{path}[{i}]", where)
        _check_rule(value, path, where)
        return
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not _finite(value):
            raise ScenarioError(f"{where}: field '{path}' must be a finite number, got {_show(value)}")
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, int) or not -2 ** 63 <= value < 2 ** 63:
            raise ScenarioError(f"{where}: field '{path}' must be an integer (64-bit), got {_show(value)}")
    elif tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: field '{path}' must be true or false, got {_show(value)}")
    elif tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: field '{path}' must be a string, got {_show(value)}")
    _check_rule(value, path, where)


def _finite(x) -> bool:
    try:
        return math.isfinite(x)
    except OverflowError:   # an integer too large for a float
        return False


def _check_rule(value, path: str, where: str) -> None:
    rule = _VALUE_RULES.get(path.split("[")[0])
    if rule and "[" not in path and not rule[0](value):
        raise ScenarioError(f"{where}: field '{path}' is {_show(value)}; allowed: {rule[1]}")


class _TaggedDict(dict):
    _yaml_tag = None


def _raw_loader():
    class Loader(yaml.SafeLoader):
        pass

    def tagged(loader, tag_suffix, node):
        data = _TaggedDict(loader.construct_mapping(node, deep=True) if isinstance(node, yaml.MappingNode) else {})
        data._yaml_tag = tag_suffix
        return data

    Loader.add_multi_constructor("!", tagged)
    return Loader


def _check_cross_fields(s: Scenario, where: str) -> None:
    if not s.gripper.jaw_open > s.gripper.jaw_closed:
        raise ScenarioError(f"{where}: field 'gripper.jaw_open' ({s.gripper.jaw_open}) must exceed "
                            f"'gripper.jaw_closed' ({s.gripper.jaw_closed})")
    if isinstance(s.pedals, ScriptedPedals) and not isinstance(s.haptic, (ScriptedHaptic, HandOnHaptic)):
        raise ScenarioError(f"{where}: field 'pedals' is !ScriptedPedals, which reads the scripted haptic "
                            "file, but 'haptic' is not !ScriptedHaptic; use !ConstantPedals")
    if not s.safety.singularity_stop > s.safety.singularity_slowdown:
        raise ScenarioError(f"{where}: field 'safety.singularity_stop' ({s.safety.singularity_stop}) must "
                            f"exceed 'safety.singularity_slowdown' ({s.safety.singularity_slowdown})")
    if not s.safety.lumen_radius > s.safety.shaft_radius + s.safety.lumen_clearance:
        raise ScenarioError(f"{where}: field 'safety.lumen_clearance': the shaft ({s.safety.shaft_radius} m) "
                            f"plus the clearance must fit in the lumen ({s.safety.lumen_radius} m)")
    for device in (s.haptic, s.pedals, s.panda):
        bus = getattr(device, "lcm_bus", None)
        if bus is not None and s.lcm_buses and bus not in s.lcm_buses:
            raise ScenarioError(f"{where}: LCM bus {bus!r} is not in 'lcm_buses' (has: {', '.join(s.lcm_buses)})")
    for name, params in s.lcm_bus_params().items():
        if not params.lcm_url.startswith(("udpm://", "memq://", "file://", "tcpq://")):
            raise ScenarioError(f"{where}: field 'lcm_buses.{name}.lcm_url' is {params.lcm_url!r}; "
                                "allowed: udpm://, memq://, file:// or tcpq:// URLs")
    if isinstance(s.haptic, (ScriptedHaptic, HandOnHaptic)) and not s.resolve(s.haptic.file).is_file():
        raise ScenarioError(f"{where}: field 'haptic.file': {s.resolve(s.haptic.file)} does not exist")


def _cut(text: str, most: int = 400) -> str:
    return text if len(text) <= most else text[:most] + "..."


def _check_expanded_size(root, where: str) -> None:
    """Raises ScenarioError if the YAML node graph ``root`` (aliases are shared nodes) holds
    more than MAX_YAML_VALUES values once expanded; counted without expanding."""
    sizes: dict[int, int] = {}
    uses: dict[int, int] = {}
    nodes: dict[int, object] = {}

    def size(node) -> int:
        key = id(node)
        uses[key] = uses.get(key, 0) + 1
        if key in sizes:
            return sizes[key]
        nodes[key] = node
        sizes[key] = 1   # a cycle counts once (PyYAML refuses recursive aliases later)
        if isinstance(node, yaml.SequenceNode):
            total = 1 + sum(size(child) for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            total = 1 + sum(size(k) + size(v) for k, v in node.value)
        else:
            total = 1
        sizes[key] = total
        return total

    if root is not None and size(root) > MAX_YAML_VALUES:
        shared = max((k for k in uses if uses[k] > 1), key=lambda k: sizes[k] * uses[k], default=None)
        at = (f" (the anchor at line {nodes[shared].start_mark.line + 1}, of {sizes[shared]} values, is "
              f"referenced {uses[shared]} times)") if shared else ""
        raise ScenarioError(f"{where}: the YAML holds more than {MAX_YAML_VALUES} values once its aliases are "
                            f"expanded{at}; a scenario has a few hundred at most")


def scenario_from_yaml(text: str, *, where: str, base_dir: Path, child_name: typing.Optional[str] = None) -> Scenario:
    """Checks and loads one scenario from YAML text (``child_name``: a named one in it)."""
    try:
        _check_expanded_size(yaml.compose(text, Loader=_raw_loader()), where)
        raw = yaml.load(text, Loader=_raw_loader())
    except yaml.YAMLError as e:
        raise ScenarioError(f"{where}: not valid YAML: {_cut(str(e))}") from None
    except RecursionError:
        raise ScenarioError(f"{where}: YAML nested too deeply for a scenario") from None
    if raw is None:
        raise ScenarioError(f"{where}: empty; a scenario is a mapping of fields, e.g. 'duration: 12.0' "
                            "('{}' for every default)")
    if child_name is not None:
        if not isinstance(raw, dict) or child_name not in raw:
            names = ", ".join(raw) if isinstance(raw, dict) else "none"
            raise ScenarioError(f"{where}: no scenario named {child_name!r}; available: {names}")
        raw = raw[child_name]
        where = f"{where}, scenario {child_name!r}"
    _check(raw, Scenario, "", where)
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text, child_name=child_name)
    except (RuntimeError, ValueError, TypeError) as e:   # what the field checks above did not foresee
        raise ScenarioError(f"{where}: {_cut(str(e))}") from None
    scenario.base_dir = str(base_dir)
    _check_cross_fields(scenario, where)
    return scenario


def scenario_names(path: Path = SCENARIOS_FILE) -> list[str]:
    return [n for n in yaml.load(path.read_text(), Loader=_raw_loader()) if not n.startswith(".")]


def read_scenario_text(path: Path) -> str:
    """The text of a scenario file; raises ScenarioError naming the file (and the line and
    column of a byte that is not UTF-8) when it cannot be read, is too large or is not text."""
    try:
        with path.open("rb") as f:
            data = f.read(MAX_SCENARIO_BYTES + 1)
    except OSError as e:
        raise ScenarioError(f"scenario file {path}: cannot read it: {e.strerror or e}") from None
    if len(data) > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"scenario file {path}: larger than {MAX_SCENARIO_BYTES} bytes; a scenario takes a few kB")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        column = e.start - (data.rfind(b"\n", 0, e.start) + 1) + 1
        raise ScenarioError(f"scenario file {path}, line {line}, column {column}: not UTF-8 text "
                            f"(byte {data[e.start:e.start + 1]!r})") from None


def load_scenario(name_or_file: str) -> Scenario:
    """``NAME`` (in uadt_drake/scenarios.yaml), ``FILE.yaml`` or ``FILE.yaml:NAME``."""
    path_text, _, child = name_or_file.partition(":")
    path = Path(path_text)
    if path.suffix in (".yaml", ".yml"):
        if not path.is_file():
            raise ScenarioError(f"scenario file {path} not found" if not path.exists()
                                else f"scenario file {path} is not a file")
        return scenario_from_yaml(read_scenario_text(path), where=str(path), base_dir=path.resolve().parent,
                                  child_name=child or None)
    return scenario_from_yaml(SCENARIOS_FILE.read_text(), where=str(SCENARIOS_FILE),
                              base_dir=PACKAGE_DIR, child_name=name_or_file)
