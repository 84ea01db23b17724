"""`uadt-drake register`: registration of the laryngoscope's entrance on the real set-up.

The laryngoscope is wherever the surgeon put it. With the arm hand-guided (the driver reports
``robot_mode == kGuiding``), the surgeon touches at least four points of the entrance rim with
the forceps tip and presses the pedals once on each; the tip position of each touch (forward
kinematics of the status's joint positions, in the robot's world frame W) is captured. The
entrance is then fitted:

- the rim's plane by least squares (the smallest singular vector of the centred points is
  its normal: the laryngoscope's axis, signed to point the way the shaft pointed, into it);
- the circle in that plane by the algebraic least-squares fit (centre and radius);
- the residual: the RMS distance of the touches from the fitted circle, in 3-D (mm).

The result is a scenario overlay: the input scenario file with an ``entrance:`` block (centre,
axis, radius, residual). With it, the lumen fixture and the view take the registered entrance
in place of the model's (``entrance_pose``; the lumen's radius is the fitted one), and
``run`` places the RCM where the shaft crosses the registered entrance, refusing to start
when the shaft is not inside the registered lumen (``shaft_in_lumen``).
"""


import time

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from uadt_drake.config import Entrance

MIN_POINTS = 4


def fit_entrance(points_W, shaft_directions_W=None) -> Entrance:
    """Fits the rim circle to >= 4 points (N x 3, m); see the module docstring."""
    p = np.asarray(points_W, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < MIN_POINTS or not np.isfinite(p).all():
        raise ValueError(f"registration needs at least {MIN_POINTS} finite 3-D points, got {p.shape}")
    mean = p.mean(axis=0)
    _, singular, vt = np.linalg.svd(p - mean)
    axis = vt[2]
    if singular[1] < 1e-3 * max(singular[0], 1e-12):
        raise ValueError("the touched points lie on a line: touch points spread around the rim")
    if shaft_directions_W is not None and np.dot(np.mean(shaft_directions_W, axis=0), axis) < 0:
        axis = -axis
    u, v = vt[0], vt[1]
    x, y = (p - mean) @ u, (p - mean) @ v
    # x^2 + y^2 = 2 a x + 2 b y + c, c = r^2 - a^2 - b^2.
    A = np.c_[2 * x, 2 * y, np.ones_like(x)]
    (a, b, c), *_ = np.linalg.lstsq(A, x * x + y * y, rcond=None)
    radius = float(np.sqrt(c + a * a + b * b))
    center = mean + a * u + b * v
    d = p - center
    out_of_plane = d @ axis
    in_plane = np.linalg.norm(d - np.outer(out_of_plane, axis), axis=1)
    residual = float(np.sqrt(np.mean(out_of_plane ** 2 + (in_plane - radius) ** 2)))
    return Entrance(center=[float(c) for c in center], axis=[float(a) for a in axis], radius=radius,
                    residual_mm=residual * 1e3)


def entrance_pose(scenario) -> RigidTransform:
    """X_WL: the laryngoscope's entrance frame (x into it): the registered one if the scenario
    has ``entrance``, with z the model's z made orthogonal to the axis (monitor-up kept); else
    the model's frame ``entrance``."""
    from uadt_drake.station import scene_pose

    model = scene_pose(scenario.directives, "entrance")
    entrance = getattr(scenario, "entrance", None)
    if entrance is None:
        return model
    x = np.asarray(entrance.axis, float) / np.linalg.norm(entrance.axis)
    z = model.rotation().matrix()[:, 2]
    z = z - x * np.dot(z, x)
    if np.linalg.norm(z) < 1e-6:
        z = np.cross(x, [0.0, 1.0, 0.0])
    z /= np.linalg.norm(z)
    return RigidTransform(RotationMatrix(np.c_[x, np.cross(z, x), z]), np.asarray(entrance.center, float))


def lumen_radius(scenario) -> float:
    entrance = getattr(scenario, "entrance", None)
    return scenario.safety.lumen_radius if entrance is None else float(entrance.radius)


def tip_pose(q) -> RigidTransform:
    """X_WF of the forceps tip at joint positions q (the controller's model)."""
    from uadt_drake.station import TIP_FRAME

    plant = _plant()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.asarray(q, float))
    return plant.GetFrameByName(TIP_FRAME).CalcPoseInWorld(context)


_PLANT = []


def _plant():
    from uadt_drake.station import make_controller_plant

    if not _PLANT:
        _PLANT.append(make_controller_plant())
    return _PLANT[0]


def shaft_in_lumen(scenario, q) -> tuple[bool, str, float]:
    """Whether the shaft (the tip's x axis, back from the tip) crosses the registered entrance
    inside the lumen with its radius and clearance to spare. Returns (ok, line, rcm_distance):
    the distance back from the tip where the shaft crosses the entrance plane (the RCM)."""
    X_WF = tip_pose(q)
    X_WL = entrance_pose(scenario)
    x_L, p_WL = X_WL.rotation().matrix()[:, 0], X_WL.translation()
    shaft = X_WF.rotation().matrix()[:, 0]
    p_tip = X_WF.translation()
    along = np.dot(shaft, x_L)
    if along < 0.2:
        return False, (f"entrance: the shaft is {np.degrees(np.arccos(np.clip(along, -1, 1))):.0f} deg off the "
                       "registered laryngoscope axis: not inside the registered lumen"), np.nan
    s = np.dot(p_tip - p_WL, x_L) / along             # back from the tip to the entrance plane
    crossing = p_tip - s * shaft
    distance = float(np.linalg.norm(crossing - p_WL))
    allowance = lumen_radius(scenario) - scenario.safety.shaft_radius - scenario.safety.lumen_clearance
    if distance > allowance or s <= 0:
        return False, (f"entrance: the shaft is not inside the registered lumen: it crosses the entrance "
                       f"{distance * 1e3:.1f} mm from its centre (at most {allowance * 1e3:.1f} mm allowed)"
                       + ("" if s > 0 else "; the tip is not inside the laryngoscope")), float(s)
    return True, (f"entrance: registered (residual {scenario.entrance.residual_mm:.2f} mm), the shaft crosses "
                  f"it {distance * 1e3:.2f} mm from its centre, RCM {s * 1e3:.1f} mm behind the tip"), float(s)


def overlay_text(scenario_text: str, entrance: Entrance) -> str:
    """The scenario file's text with the registered ``entrance:`` block (replacing one)."""
    lines = scenario_text.rstrip("\n").splitlines()
    kept, skipping = [], False
    for line in lines:
        if line.startswith("entrance:"):
            skipping = True
            continue
        if skipping and (line.startswith((" ", "\t")) or not line.strip()):
            continue
        skipping = False
        kept.append(line)
    fmt = lambda v: "[" + ", ".join(f"{x:.6f}" for x in v) + "]"
    kept += ["# Registered by uadt-drake register " + time.strftime("%Y-%m-%d %H:%M:%S"),
             "entrance:",
             f"  center: {fmt(entrance.center)}",
             f"  axis: {fmt(entrance.axis)}",
             f"  radius: {entrance.radius:.6f}",
             f"  residual_mm: {entrance.residual_mm:.4f}"]
    return "\n".join(kept) + "\n"


def register(scenario, *, scenario_text: str, out_path: str, points: int = MIN_POINTS,
             timeout: float = 300.0, out=print) -> int:
    """Captures ``points`` touches (a fresh pedal press each, the arm hand-guided), fits the
    entrance, writes the overlay. Returns the exit code (0, or 2 when it cannot)."""
    import lcm as lcm_module
    from drake import lcmt_panda_status

    from uadt_drake.config import LcmPanda, LcmPedals
    from uadt_drake.lcmtypes.uadt import lcmt_pedal_state
    from uadt_drake.drivers.panda_lcm import robot_mode_name

    if not isinstance(scenario.panda, LcmPanda) or not isinstance(scenario.pedals, LcmPedals):
        out("register: needs a scenario with panda: !LcmPanda and pedals: !LcmPedals (the surgeon bridge)")
        return 2
    if points < MIN_POINTS:
        out(f"register: at least {MIN_POINTS} points are needed, got {points}")
        return 2
    buses = scenario.lcm_bus_params()
    bus = lcm_module.LCM(buses[scenario.panda.lcm_bus].lcm_url)
    pedal_bus = bus if buses[scenario.pedals.lcm_bus].lcm_url == buses[scenario.panda.lcm_bus].lcm_url else \
        lcm_module.LCM(buses[scenario.pedals.lcm_bus].lcm_url)
    state = {"status": None, "pressed": None, "guiding_seen": False}
    touches, shafts = [], []

    def on_status(_, data):
        try:
            status = lcmt_panda_status.decode(data)
        except ValueError:
            return
        state["status"] = status
        state["guiding_seen"] |= status.robot_mode == lcmt_panda_status.kGuiding

    def on_pedal(_, data):
        try:
            message = lcmt_pedal_state.decode(data)
        except ValueError:
            return
        pressed = bool(message.pressed) and bool(message.connected)
        if pressed and state["pressed"] is False:      # a fresh press captures one touch
            status = state["status"]
            if status is None or status.robot_mode != lcmt_panda_status.kGuiding or len(status.joint_position) != 7:
                mode = "no status" if status is None else f"robot_mode {robot_mode_name(status.robot_mode)}"
                out(f"register: touch ignored: the arm is not hand-guided ({mode}; hold Desk's guiding buttons)")
            else:
                X_WF = tip_pose(status.joint_position)
                touches.append(X_WF.translation())
                shafts.append(X_WF.rotation().matrix()[:, 0])
                out(f"register: touch {len(touches)}/{points} at {np.round(touches[-1] * 1e3, 2).tolist()} mm")
        state["pressed"] = pressed

    bus.subscribe(scenario.panda.status_channel, on_status)
    pedal_bus.subscribe(scenario.pedals.channel, on_pedal)
    out(f"register: hand-guide the arm and touch {points} points of the laryngoscope's entrance rim with the "
        "forceps tip, pressing the pedals once on each")
    deadline = time.monotonic() + timeout
    while len(touches) < points and time.monotonic() < deadline:
        bus.handle_timeout(10)
        if pedal_bus is not bus:
            pedal_bus.handle_timeout(0)
    if len(touches) < points:
        out(f"register: {len(touches)} of {points} touches within {timeout:g} s"
            + ("" if state["guiding_seen"] else "; robot_mode kGuiding was never seen") + ": nothing written")
        return 2
    try:
        entrance = fit_entrance(touches, shafts)
    except ValueError as e:
        out(f"register: {e}: nothing written")
        return 2
    out(f"register: entrance centre {np.round(np.array(entrance.center) * 1e3, 2).tolist()} mm, axis "
        f"{np.round(entrance.axis, 4).tolist()}, radius {entrance.radius * 1e3:.2f} mm, residual "
        f"{entrance.residual_mm:.3f} mm RMS")
    with open(out_path, "w") as f:
        f.write(overlay_text(scenario_text, entrance))
    out(f"register: wrote {out_path} (the scenario with the registered entrance)")
    return 0
