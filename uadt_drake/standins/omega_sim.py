"""A simulated Omega.7 held by a simulated hand, behind the calls of forcedimension_core.dhd.

``SimulatedOmega7`` has the functions of ``forcedimension_core.dhd`` that
uadt_drake.drivers.omega and the surgeon-side bridge call, with their signatures and return
conventions, so ``OmegaDevice(dhd=SimulatedOmega7(...))`` runs the driver's own code. It is
written from forcedimension-core 1.0.0's ``dhd/__init__.py`` (``pip download
forcedimension-core --no-deps``); each behaviour names its function there:

- ``open()`` (l. 259): the device ID, or -1 (``errorGetLastStr``, l. 73, says why) when no
  device is plugged in (``plugged=False``). ``openID(index)`` (l. 351) likewise for index 0.
- Every call with an ID that is not open returns -1 (the SDK's "no device" error).
- ``getSystemType`` (l. 573): 35, ``DeviceType.OMEGA7_RIGHT`` (constants.py l. 54);
  ``getSystemName`` (l. 638); ``hasGripper`` (l. 1165): True.
- ``getLinearVelocity`` (l. 2929): the velocity estimator needs two position updates in its
  window, so the first call after opening fails (-1, TIMEOUT) and later ones succeed;
  ``out`` must take item assignment of 3 values (IndexError otherwise, as documented).
- ``getAngularVelocityRad`` (l. 3040), ``getGripperGap`` (l. 2444, a ``c_double`` out),
  ``getGripperAngleRad`` (l. 2405), ``getButtonMask`` (l. 950).
- ``enableForce(enable)`` (l. 499): the controller's force mode; while it is off a commanded
  force is accepted but not applied (the handle is free).
- ``setForceAndTorqueAndGripperForce(f, t, fg)`` (l. 2706): ``f`` and ``t`` need 3 elements
  (IndexError), every value a C double (ctypes.ArgumentError for anything else, here a
  TypeError naming it); returns 0, or ``MOTOR_SATURATED`` (2, constants.py l. 23) when the
  force exceeds what the device renders, in which case it is clipped to ``max_force``
  (12 N) and ``max_gripper_force`` (8 N): FACTS.md lists both as unverified figures from memory.

The handle is a point mass (the device's moving parts and the hand's, ``mass``) on three
translations, held by a hand modelled as a spring-damper toward a set-point the test moves
(``hand_set_point``): a surgeon's grip around an intended position. ``advance(dt)`` integrates it
(semi-implicit Euler) under the hand's force and the rendered force, so the caller owns the
clock. Rotations and the gripper are held still; the gripper gap is ``gripper_gap``.
"""

from __future__ import annotations

import ctypes
import math
import types

import numpy as np

MOTOR_SATURATED = 2
OMEGA7_RIGHT = 35


class SimulatedOmega7:
    """The dhd calls over a simulated handle and hand (module docstring).

    Args:
        mass: moving mass of handle and hand (kg).
        hand_stiffness, hand_damping: the grip (N/m, N·s/m).
        max_force, max_gripper_force: what the device renders at most (N).
        plugged: False plays an unplugged device (open fails).
    """

    def __init__(self, *, mass: float = 0.3, hand_stiffness: float = 150.0, hand_damping: float = 2.0,
                 max_force: float = 12.0, max_gripper_force: float = 8.0, plugged: bool = True,
                 initialized: bool = True):
        self.mass = float(mass)
        self.initialized = bool(initialized)
        self.hand_stiffness = float(hand_stiffness)
        self.hand_damping = float(hand_damping)
        self.max_force = float(max_force)
        self.max_gripper_force = float(max_gripper_force)
        self.plugged = plugged
        self.position = np.zeros(3)
        self.velocity = np.zeros(3)
        self.hand_set_point = np.zeros(3)
        self.gripper_gap = 0.0
        self.buttons = 0
        self.force_enabled = False
        self.force = np.zeros(3)
        self.gripper_force = 0.0
        self.commands = 0
        self._open = False
        self._velocity_reads = 0
        self._error = "no error"

    # Simulation (the caller's clock) ------------------------------------------------------
    def applied_force(self) -> np.ndarray:
        """The force the device applies to the hand now (N, in {in})."""
        return self.force.copy() if self._open and self.force_enabled else np.zeros(3)

    def advance(self, dt: float) -> None:
        """Moves the handle for ``dt`` s under the hand's grip and the applied force."""
        hand = self.hand_stiffness * (self.hand_set_point - self.position) - self.hand_damping * self.velocity
        self.velocity = self.velocity + dt * (hand + self.applied_force()) / self.mass
        self.position = self.position + dt * self.velocity

    # drd ------------------------------------------------------------------------------------
    @property
    def drd(self):
        """The drd calls the driver makes at start-up (forcedimension-core 1.0.0's
        ``drd/__init__.py``: open, openID, close, isInitialized, autoInit, isRunning, stop).
        The simulated device is calibrated (``initialized``) unless a test says otherwise;
        ``autoInit`` calibrates it."""
        def is_initialized(ID: int = -1) -> bool:
            return self._valid(ID) and self.initialized

        def auto_init(ID: int = -1) -> int:
            if not self._valid(ID):
                return -1
            self.initialized = True
            return 0

        return types.SimpleNamespace(
            open=self.open, openID=self.openID, close=self.close, isInitialized=is_initialized,
            autoInit=auto_init, isRunning=lambda ID=-1: False,
            stop=lambda force_on, ID=-1: 0 if self._valid(ID) else -1)

    # dhd ------------------------------------------------------------------------------------
    def _valid(self, ID) -> bool:
        if not self._open or ID not in (-1, 0):
            self._error = "no device available"
            return False
        return True

    def open(self) -> int:
        if not self.plugged:
            self._error = "no device found"
            return -1
        self._open = True
        self._velocity_reads = 0
        return 0

    def openID(self, index: int) -> int:
        return self.open() if index == 0 else -1

    def close(self, ID: int = -1) -> int:
        if not self._valid(ID):
            return -1
        self._open = False
        self.force_enabled = False
        return 0

    def errorGetLastStr(self) -> str:
        return self._error

    def getSystemType(self, ID: int = -1) -> int:
        return OMEGA7_RIGHT if self._valid(ID) else -1

    def getSystemName(self, ID: int = -1):
        return "omega.7" if self._valid(ID) else None

    def hasGripper(self, ID: int = -1) -> bool:
        return self._valid(ID)

    def enableForce(self, enable: bool, ID: int = -1) -> int:
        if not self._valid(ID):
            return -1
        self.force_enabled = bool(enable)
        return 0

    def getPosition(self, out, ID: int = -1) -> int:
        if not self._valid(ID):
            return -1
        out[0], out[1], out[2] = (float(x) for x in self.position)
        return 0

    def getLinearVelocity(self, out, ID: int = -1) -> int:
        if not self._valid(ID):
            return -1
        self._velocity_reads += 1
        if self._velocity_reads < 2:
            self._error = "timeout"
            return -1
        out[0], out[1], out[2] = (float(x) for x in self.velocity)
        return 0

    def getAngularVelocityRad(self, out, ID: int = -1) -> int:
        if not self._valid(ID):
            return -1
        out[0], out[1], out[2] = 0.0, 0.0, 0.0
        return 0

    def getGripperGap(self, out: ctypes.c_double, ID: int = -1) -> int:
        if not self._valid(ID):
            return -1
        out.value = float(self.gripper_gap)
        return 0

    def getGripperAngleRad(self, out: ctypes.c_double, ID: int = -1) -> int:
        if not self._valid(ID):
            return -1
        out.value = 0.0
        return 0

    def getButtonMask(self, ID: int = -1) -> int:
        return int(self.buttons) if self._valid(ID) else -1

    def setForceAndTorqueAndGripperForce(self, f, t, fg: float, ID: int = -1) -> int:
        values = [f[0], f[1], f[2], t[0], t[1], t[2], fg]     # IndexError for short f or t
        for value in values:
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise TypeError(f"setForceAndTorqueAndGripperForce: {value!r} is not a C double")
        if not self._valid(ID):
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
