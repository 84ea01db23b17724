"""A simulated Omega.7 held by a simulated hand, behind the Force Dimension SDK's calls.

``SimulatedOmega7`` is the SDK stand-in of uadt_drake/standins/forcedimension.py
(``ForceDimensionSdk``: forcedimension-core 1.0.0's dhd and drd calls, names and return
conventions, each behaviour named there) whose handle moves: its velocity is the simulated
handle's, and the forces it renders push the simulated hand. It offers the dhd calls as its own
methods, so ``OmegaDevice(dhd=SimulatedOmega7(...), drd=...)`` (or the surgeon bridge's
``dhd=``, which takes ``.drd`` from it) runs the driver's own code; a test may override one
call in a subclass. What it adds to the SDK stand-in, from forcedimension-core 1.0.0's
``dhd/__init__.py``:

- ``getPosition(out)``: the handle's position into a 3-item ``out``.
- ``getLinearVelocity`` (l. 2929): the simulated handle's velocity, with the estimator's
  first-sample failure of the SDK stand-in.
- ``setForceAndTorqueAndGripperForce(f, t, fg)`` (l. 2706): ``f`` and ``t`` need 3 elements
  (IndexError), every value a C double (ctypes.ArgumentError for anything else, here a
  TypeError naming it); returns 0, or ``MOTOR_SATURATED`` (2, constants.py l. 23) when the
  force exceeds what the device renders, in which case it is clipped to ``max_force``
  (12 N) and ``max_gripper_force`` (8 N): FACTS.md lists both as unverified figures from memory.
  While forces are off (``enableForce``) it is accepted but not applied (the handle is free).

The handle is a point mass (the device's moving parts and the hand's, ``mass``) on three
translations, held by a hand modelled as a spring-damper toward a set-point the test moves
(``hand_set_point``): a surgeon's grip around an intended position. ``advance(dt)`` integrates it
(semi-implicit Euler) under the hand's force and the rendered force, so the caller owns the
clock. Rotations and the gripper are held still; the gripper gap is ``gripper_gap``.
"""

from __future__ import annotations

import math

import numpy as np

from uadt_drake.standins.forcedimension import ForceDimensionSdk

MOTOR_SATURATED = 2
OMEGA7_RIGHT = 35

_DHD_CALLS = ("open", "openID", "close", "errorGetLastStr", "getSystemType", "getSystemName", "hasGripper",
              "enableForce", "setForceAndTorqueAndGripperForce", "getPosition", "getLinearVelocity",
              "getAngularVelocityRad", "getGripperGap", "getGripperAngleRad", "getButtonMask")


class SimulatedOmega7(ForceDimensionSdk):
    """The SDK stand-in over a simulated handle and hand (module docstring).

    Args:
        mass: moving mass of handle and hand (kg).
        hand_stiffness, hand_damping: the grip (N/m, N·s/m).
        max_force, max_gripper_force: what the device renders at most (N).
        plugged: False plays an unplugged device (open fails).
        initialized: the device is calibrated (drd.isInitialized); drd.autoInit calibrates it.
    """

    def __init__(self, *, mass: float = 0.3, hand_stiffness: float = 150.0, hand_damping: float = 2.0,
                 max_force: float = 12.0, max_gripper_force: float = 8.0, plugged: bool = True,
                 initialized: bool = True):
        super().__init__(present=plugged, device_type=OMEGA7_RIGHT, initialized=initialized)
        self.mass = float(mass)
        self.hand_stiffness = float(hand_stiffness)
        self.hand_damping = float(hand_damping)
        self.max_force = float(max_force)
        self.max_gripper_force = float(max_gripper_force)
        self.position = np.zeros(3)
        self.velocity = np.zeros(3)
        self.hand_set_point = np.zeros(3)
        self.force = np.zeros(3)
        self.gripper_force = 0.0
        self.commands = 0

    @property
    def force_enabled(self) -> bool:
        """The controller's force mode (dhd.enableForce; drd.autoInit's regulation turns it on)."""
        return self.forces_enabled

    @force_enabled.setter
    def force_enabled(self, value: bool):
        self.forces_enabled = bool(value)

    @property
    def gripper_gap(self) -> float:
        return self.gap

    @gripper_gap.setter
    def gripper_gap(self, value: float):
        self.gap = float(value)

    # Simulation (the caller's clock) ------------------------------------------------------
    def applied_force(self) -> np.ndarray:
        """The force the device applies to the hand now (N, in {in})."""
        return self.force.copy() if self.is_open and self.forces_enabled else np.zeros(3)

    def advance(self, dt: float) -> None:
        """Moves the handle for ``dt`` s under the hand's grip and the applied force."""
        hand = self.hand_stiffness * (self.hand_set_point - self.position) - self.hand_damping * self.velocity
        self.velocity = self.velocity + dt * (hand + self.applied_force()) / self.mass
        self.position = self.position + dt * self.velocity

    # dhd calls beyond the SDK stand-in's ------------------------------------------------------
    def _dhd_getPosition(self, out, ID: int = -1) -> int:
        if not self._ok(ID):
            return -1
        out[0], out[1], out[2] = (float(x) for x in self.position)
        return 0

    def _dhd_getLinearVelocity(self, out, ID: int = -1) -> int:
        return self._velocity(out, [float(x) for x in self.velocity], ID)

    def _dhd_setForceAndTorqueAndGripperForce(self, f, t, fg: float, ID: int = -1) -> int:
        values = [f[0], f[1], f[2], t[0], t[1], t[2], fg]     # IndexError for short f or t
        for value in values:
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise TypeError(f"setForceAndTorqueAndGripperForce: {value!r} is not a C double")
        if not self._ok(ID):
            return -1
        force = np.array(values[:3], dtype=float)
        gripper = float(fg)
        result = 0
        norm = math.sqrt(float(force.dot(force)))
        if norm > self.max_force:
            force *= self.max_force / norm
            result = MOTOR_SATURATED
        if abs(gripper) > self.max_gripper_force:
            gripper = math.copysign(self.max_gripper_force, gripper)
            result = MOTOR_SATURATED
        self.force = force
        self.gripper_force = gripper
        self.commands += 1
        return result


def _dhd_method(name):
    def call(self, *args, **kwargs):
        return getattr(self, "_dhd_" + name)(*args, **kwargs)
    call.__name__ = name
    call.__doc__ = f"dhd.{name}, as ForceDimensionSdk plays it (overridable in a subclass)."
    return call


for _name in _DHD_CALLS:  # the dhd calls as methods of the device (``dhd=`` the device itself)
    setattr(SimulatedOmega7, _name, _dhd_method(_name))
