"""The forceps jaw's Maxon motor on a Maxon EPOS4 over CANopen (CiA 402, profile position mode).

Three layers:

- ``Epos4Gripper``: the configuration (Drake's yaml loader reads it; SI units at the jaw).
- ``Epos4Driver``: the CANopen master side, on canopen's ``Network`` (python-can) and
  ``BaseNode402``. It checks the drive is there (SDO 0x1000, heartbeat), sets the heartbeat
  producer time, reads the drive's PDO configuration (``setup_402_state_machine``), starts the
  node (NMT OPERATIONAL), configures profile position mode, the profile, the software position
  limits and the current limit by SDO, and walks the CiA 402 state machine to OPERATION ENABLED
  with canopen. ``set_jaw`` writes the target position and toggles the new-set-point bit.
  Set-points and status go by SDO (confirmed transfers: 2 reads per tick, plus 3 writes when
  the set-point changes; well under 1 ms each at 1 Mbit/s); PDOs for them are a later
  optimization. The controlword of ``set_jaw`` always goes by SDO; canopen's state changes
  use an RxPDO instead if the drive has a valid one with the controlword mapped (it then
  sends that whole PDO, so check what else it maps: the driver logs a warning).
- ``Epos4GripperSystem``: the Drake system between ``GripperController.jaw_position_desired``
  and the drive; it talks to the drive only in its periodic discrete update.

Fail-safe rules: the driver sends no new set-point while the drive's heartbeat is older than
``heartbeat_timeout``, its NMT state is not OPERATIONAL, it reports FAULT or an EMCY error is
active, or it rebooted (boot-up message): the EPOS4 keeps regulating the last target, so the
jaw holds. Heartbeat loss clears itself when the heartbeat comes back; a fault or a reboot
needs ``reset_fault()`` (an operator's decision).

Units and assumptions (verify against the actual motor, gearhead and EPOS4 set-up):

- Position: EPOS4 increments (quadcounts) of the motor encoder. Default ``counts_per_rad``
  54,759.6 inc/rad = 1024-line encoder x 4 (quadrature) = 4096 inc per motor revolution,
  times an assumed 84:1 gearhead whose output turns the jaw 1:1, over 2 pi.
- Velocity 0x6081 in rpm and acceleration 0x6083/0x6084/0x6085 in rpm/s of the motor shaft:
  the EPOS4 defaults (SI unit velocity 0x60A9 = rpm, no gear set in the drive); converted from
  jaw rad/s with counts_per_rad / encoder_counts_per_rev motor revolutions per jaw radian.
- Current limit 0x3001 sub 2 in mA = floor(max_motor_torque / torque_constant), so that
  current limit x torque constant <= max_motor_torque <= 0.5 N·m (the paper's motor limit,
  taken at the motor shaft as the brief states; a limit meant at the gearhead output would
  be divided by gear ratio x efficiency). ``torque_constant`` default 0.06 N·m/A is an
  assumed round value for a 24 V Maxon motor of this size class, not a catalog number.
- Increasing increments open the jaw, and 0 increments is the closed jaw: the drive must be
  homed (mode 6, or the jaw closed at power-up) before use; this driver does no homing. A
  drive that reboots loses that reference too (``reset_fault()`` re-configures, not re-homes).

No ``from __future__ import annotations`` here: pydrake.common.yaml reads the real type hints
of ``Epos4Gripper``.
"""

import dataclasses
import logging
import math
import os
import threading
import time
import typing

import can
import canopen
import numpy as np
from canopen.emcy import EmcyError
from canopen.profiles.p402 import BaseNode402, State402
from canopen.sdo import SdoAbortedError, SdoCommunicationError
from pydrake.systems.framework import LeafSystem

logger = logging.getLogger(__name__)

EPOS4_EDS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "epos4.eds")
"""The bundled minimal EPOS4 object dictionary (the objects used here)."""

ENCODER_LINES = 1024
QUADRATURE = 4
ENCODER_COUNTS_PER_REV = ENCODER_LINES * QUADRATURE
"""4096 increments per motor revolution."""
GEAR_RATIO = 84.0
"""Assumed gearhead reduction (motor revolutions per jaw revolution)."""
DEFAULT_COUNTS_PER_RAD = ENCODER_COUNTS_PER_REV * GEAR_RATIO / (2.0 * math.pi)
"""54,759.6 increments per radian of jaw angle."""
DEFAULT_TORQUE_CONSTANT = 0.06
"""N·m/A, assumed (see the module docstring)."""
MAX_MOTOR_TORQUE = 0.5
"""The paper's Maxon motor: 0.5 N·m maximum."""

PROFILE_POSITION = 1
CW_ENABLE_OPERATION = State402.CW_OPERATION_ENABLED   # 0x0F
CW_NEW_SETPOINT = CW_ENABLE_OPERATION | 0x10 | 0x20   # 0x3F: + new set-point + change immediately
CW_QUICK_STOP = State402.CW_QUICK_STOP                 # 0x02
CW_DISABLE_VOLTAGE = State402.CW_DISABLE_VOLTAGE       # 0x00
CIA402_DEVICE_PROFILE = 402
NMT_OPERATIONAL = 5
_NMT_NAMES = {0: "BOOT-UP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}


@dataclasses.dataclass
class Epos4Gripper:
    """The forceps jaw on a Maxon EPOS4 (CANopen node ``node_id``) on a python-can interface."""
    interface: str = "socketcan"
    """python-can interface name (``socketcan``, ``pcan``, ``virtual``, ...)."""
    channel: str = "can0"
    bitrate: int = 1000000
    """bit/s (ignored by socketcan, whose bitrate is set with ``ip link``)."""
    node_id: int = 1
    counts_per_rad: float = DEFAULT_COUNTS_PER_RAD
    """Encoder increments per radian of jaw angle (default: 1024 lines x 4 x 84:1 / 2 pi)."""
    encoder_counts_per_rev: float = float(ENCODER_COUNTS_PER_REV)
    """Increments per motor revolution; with counts_per_rad it converts rad/s to motor rpm."""
    jaw_closed: float = 0.0
    """Jaw angle (rad) at the closed end: the software position limit min (0x607D sub 1,
    rounded up to an increment)."""
    jaw_open: float = 0.35
    """Jaw angle (rad) at the open end: the software position limit max (0x607D sub 2,
    rounded down to an increment)."""
    profile_velocity: float = 2.0
    """Jaw rad/s of the position profile (written to 0x6081 as motor rpm)."""
    profile_acceleration: float = 20.0
    """Jaw rad/s² of the profile's acceleration and deceleration (0x6083, 0x6084, motor rpm/s)."""
    quick_stop_deceleration: float = 50.0
    """Jaw rad/s² of the quick stop (0x6085, motor rpm/s)."""
    max_motor_torque: float = MAX_MOTOR_TORQUE
    """N·m, at most 0.5: with torque_constant gives the current limit (0x3001 sub 2, mA)."""
    torque_constant: float = DEFAULT_TORQUE_CONSTANT
    """Motor torque constant (N·m/A) of the data sheet."""
    heartbeat_timeout: float = 0.1
    """Seconds without a heartbeat after which set-points stop; the drive is told to beat
    every heartbeat_timeout / 4."""
    connect_timeout: float = 0.5
    """How long start-up waits for the drive (heartbeat, NMT state) (s)."""
    eds: str = ""
    """Object dictionary file; empty: the bundled epos4.eds."""

    def validate(self):
        """Raises ValueError on an inconsistent configuration."""
        problems = []
        if not 1 <= self.node_id <= 127:
            problems.append(f"node_id must be 1..127, got {self.node_id}")
        if not self.counts_per_rad > 0:
            problems.append(f"counts_per_rad must be > 0, got {self.counts_per_rad}")
        if not self.encoder_counts_per_rev > 0:
            problems.append(f"encoder_counts_per_rev must be > 0, got {self.encoder_counts_per_rev}")
        if not self.jaw_open > self.jaw_closed:
            problems.append(f"jaw_open ({self.jaw_open}) must exceed jaw_closed ({self.jaw_closed})")
        for name in ("profile_velocity", "profile_acceleration", "quick_stop_deceleration",
                     "torque_constant", "heartbeat_timeout", "connect_timeout"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.max_motor_torque <= MAX_MOTOR_TORQUE:
            problems.append(f"max_motor_torque must be in (0, {MAX_MOTOR_TORQUE}] N·m, "
                            f"got {self.max_motor_torque}")
        if problems:
            raise ValueError("Epos4Gripper: " + "; ".join(problems))

    # Unit conversions (drive units are integers: increments, rpm, rpm/s, mA).

    def to_counts(self, angle: float) -> int:
        """Jaw angle (rad) -> increments."""
        return int(round(angle * self.counts_per_rad))

    def to_angle(self, counts: float) -> float:
        """Increments -> jaw angle (rad)."""
        return float(counts) / self.counts_per_rad

    def to_rpm(self, rate: float) -> int:
        """Jaw rad/s (or rad/s²) -> motor rpm (or rpm/s), at least 1."""
        motor_revolutions_per_rad = self.counts_per_rad / self.encoder_counts_per_rev
        return max(1, int(round(rate * motor_revolutions_per_rad * 60.0)))

    @property
    def position_limits(self) -> typing.Tuple[int, int]:
        """(min, max) software position limits, increments: the jaw range rounded inward."""
        return (int(math.ceil(self.jaw_closed * self.counts_per_rad - 1e-9)),
                int(math.floor(self.jaw_open * self.counts_per_rad + 1e-9)))

    @property
    def current_limit_ma(self) -> int:
        """Output current limit (mA): current x torque_constant <= max_motor_torque."""
        return int(math.floor(self.max_motor_torque / self.torque_constant * 1000.0))

    @property
    def heartbeat_period_ms(self) -> int:
        """Producer heartbeat time written to the drive's 0x1017."""
        return max(1, int(self.heartbeat_timeout * 1000.0 / 4.0))


class Epos4Error(RuntimeError):
    """The drive is missing, refused the configuration or could not be enabled.

    ``reason`` is the short phrase of the start-up line ("missing (no heartbeat in 0.5 s)")."""

    def __init__(self, config: Epos4Gripper, reason: str):
        super().__init__(f"EPOS4 node {config.node_id} on {config.channel}: {reason}")
        self.reason = reason


@dataclasses.dataclass(frozen=True)
class Epos4Status:
    """A snapshot of the driver's view of the drive."""
    state: str
    """CiA 402 state name from the last statusword ("OPERATION ENABLED", "FAULT", ...,
    "UNKNOWN" before the first)."""
    enabled: bool
    """OPERATION ENABLED, no fault, heartbeat fresh, NMT OPERATIONAL: set-points go out."""
    fault: bool
    """FAULT / FAULT REACTION ACTIVE, an active EMCY error, or a reboot of the drive."""
    fault_code: int
    """Last EMCY error code (or 0x603F), 0 when none."""
    message: str
    """Why set-points are held now (fault, reboot, lost heartbeat, state) or the last SDO
    failure; "" when all is well."""
    last_error: str
    """The last fault message seen (kept after a reset), "" if none yet."""
    heartbeat_ok: bool
    heartbeat_age: float
    """Seconds since the last heartbeat (inf if none)."""
    nmt_state: str
    """From the last heartbeat ("OPERATIONAL", "PRE-OPERATIONAL", "STOPPED", "BOOT-UP")."""
    position: float
    """Jaw angle (rad) from the last 0x6064 read (nan before the first)."""
    statusword: int
    """Last statusword read (-1 before the first)."""


def _state_name(statusword: typing.Optional[int]) -> str:
    if statusword is None:
        return "UNKNOWN"
    for state, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return state
    return "UNKNOWN"


_SDO_ERRORS = (SdoCommunicationError, SdoAbortedError, can.CanError)


class Epos4Driver:
    """The EPOS4 of the forceps jaw, brought up to OPERATION ENABLED in profile position mode.

    ``bus``: an open python-can bus to use instead of opening ``config.interface/channel``
    (the driver shuts it down in ``close()``). The constructor raises ``Epos4Error`` if the
    drive is missing, is not a CiA 402 drive, refuses the configuration or the mode, or cannot
    be enabled; a drive found in FAULT is configured but left disabled (``status().fault``,
    ``reset_fault()``). Thread-safe: one lock serializes the SDO transfers.
    """

    def __init__(self, config: Epos4Gripper, *, bus: typing.Optional[can.BusABC] = None):
        config.validate()
        self.config = config
        self._lock = threading.RLock()
        self._events = threading.Condition()
        self._last_heartbeat: typing.Optional[float] = None
        self._nmt_state: typing.Optional[int] = None
        self._configured = False
        self._rebooted = False
        self._emcy_active = False
        self._fault_code = 0
        self._message = ""        # the active fault / reboot (cleared by reset_fault)
        self._last_error = ""     # the last fault message (kept)
        self._comm_message = ""   # the last SDO failure (cleared by the next good transfer)
        self._statusword: typing.Optional[int] = None
        self._position: typing.Optional[int] = None
        self._last_target: typing.Optional[int] = None
        self._commanded: float = math.nan
        self._connected = False

        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.1  # bounds how long close() waits for the receive thread
        self.node = BaseNode402(config.node_id, config.eds or EPOS4_EDS)
        self.network.add_node(self.node)
        self.node.nmt.add_heartbeat_callback(self._on_heartbeat)
        self.node.emcy.add_callback(self._on_emcy)
        try:
            if bus is None:
                self.network.connect(interface=config.interface, channel=config.channel,
                                     bitrate=config.bitrate)
            else:
                self.network.connect()
        except Exception as exc:  # python-can raises CanError, OSError, ValueError, ImportError
            raise Epos4Error(config, f"unavailable (CAN interface {config.interface}/"
                                     f"{config.channel}: {exc})") from exc
        self._connected = True
        try:
            self._bring_up()
        except BaseException:
            self._disconnect()
            raise

    # ------------------------------------------------------------------ bring-up

    def _bring_up(self):
        """Brings the drive up; every failure is an Epos4Error."""
        try:
            self._bring_up_steps()
        except Epos4Error:
            raise
        except (SdoCommunicationError, SdoAbortedError, can.CanError, AssertionError,
                RuntimeError) as exc:
            raise Epos4Error(self.config, f"bring-up failed ({type(exc).__name__}: {exc})") from exc

    def _bring_up_steps(self):
        config = self.config
        with self._lock:
            started = time.monotonic()
            try:
                device_type = self.node.sdo[0x1000].raw
            except SdoCommunicationError:
                remaining = config.connect_timeout - (time.monotonic() - started)
                if not self._wait(lambda: self._last_heartbeat is not None, remaining):
                    raise Epos4Error(config, f"missing (no heartbeat in {config.connect_timeout:g} s)")
                if self._nmt_state == 4:  # STOPPED: no SDO until pre-operational
                    self.node.nmt.state = "PRE-OPERATIONAL"
                try:
                    device_type = self.node.sdo[0x1000].raw
                except SdoCommunicationError:
                    raise Epos4Error(config, "missing (heartbeat but no SDO answer)") from None
            if device_type & 0xFFFF != CIA402_DEVICE_PROFILE:
                raise Epos4Error(config, f"not a CiA 402 drive (device type 0x{device_type:08X})")

            # Heartbeat producer: beat at a quarter of our timeout (the write restarts it).
            written = time.monotonic()
            self._sdo_write(0x1017, None, config.heartbeat_period_ms)
            beat_wait = max(config.connect_timeout, 4 * config.heartbeat_period_ms / 1000.0)
            if not self._wait(lambda: (self._last_heartbeat or -math.inf) >= written, beat_wait):
                raise Epos4Error(config, f"missing (no heartbeat in {beat_wait:g} s)")

            # Read the drive's PDO configuration: canopen then uses the TxPDO that carries the
            # statusword (and an RxPDO with the controlword, if the drive has one valid).
            self.node.setup_402_state_machine(read_pdos=True)
            self._warn_about_rpdo()

            self.node.nmt.state = "OPERATIONAL"
            if not self._wait(lambda: self._nmt_state == NMT_OPERATIONAL, beat_wait):
                raise Epos4Error(config, "did not enter NMT OPERATIONAL (heartbeat state "
                                         f"{_NMT_NAMES.get(self._nmt_state, self._nmt_state)})")

            self._refresh()
            faulted = _state_name(self._statusword) in ("FAULT", "FAULT REACTION ACTIVE")
            if not faulted and _state_name(self._statusword) != "SWITCH ON DISABLED":
                self._change_state("SWITCH ON DISABLED")  # configure with the power stage off
            self._configure()
            self._configured = True
            if faulted:
                self._read_fault_code()
                self._set_fault_message(
                    f"drive in FAULT at start-up (error code 0x{self._fault_code:04X})")
                logger.warning("EPOS4 node %d: %s", config.node_id, self._message)
            else:
                self._enable()

    def _configure(self):
        config = self.config
        try:
            self.node.op_mode = "PROFILED POSITION"  # canopen checks 0x6502, writes 0x6060
        except TypeError as exc:  # not in the drive's supported modes
            raise Epos4Error(config, f"wrong mode ({exc})") from None
        mode = self._sdo_read(0x6061)
        if mode != PROFILE_POSITION:
            raise Epos4Error(config, f"wrong mode (0x6061 = {mode}, expected {PROFILE_POSITION} "
                                     "profile position)")
        low, high = config.position_limits
        self._sdo_write(0x6081, None, config.to_rpm(config.profile_velocity))
        self._sdo_write(0x6083, None, config.to_rpm(config.profile_acceleration))
        self._sdo_write(0x6084, None, config.to_rpm(config.profile_acceleration))
        self._sdo_write(0x6085, None, config.to_rpm(config.quick_stop_deceleration))
        self._sdo_write(0x607D, 1, low)
        self._sdo_write(0x607D, 2, high)
        self._sdo_write(0x3001, 2, config.current_limit_ma)
        current_limit = self._sdo_read(0x3001, 2)
        if current_limit > config.current_limit_ma:
            raise Epos4Error(config, f"current limit not accepted (0x3001 sub 2 reads "
                                     f"{current_limit} mA, wrote {config.current_limit_ma} mA)")
        if (self._sdo_read(0x607D, 1), self._sdo_read(0x607D, 2)) != (low, high):
            raise Epos4Error(config, "software position limits not accepted")

    def _enable(self):
        self._change_state("OPERATION ENABLED")
        self._refresh()
        state = _state_name(self._statusword)
        if state != "OPERATION ENABLED":
            raise Epos4Error(self.config, f"could not enable (state {state})")
        self._last_target = None
        self._message = ""

    def _change_state(self, target: str):
        try:
            self.node.state = target  # canopen's CiA 402 transition table
        except (RuntimeError, ValueError) as exc:
            raise Epos4Error(self.config, f"could not reach {target} ({exc}; state "
                                          f"{_state_name(self._try_read_statusword())})") from None

    def _warn_about_rpdo(self):
        pointer = self.node.rpdo_pointers.get(0x6040)
        if pointer is not None:
            others = [f"0x{v.index:04X}" for v in pointer.pdo_parent if v.index != 0x6040]
            if others:
                logger.warning(
                    "EPOS4 node %d: the RxPDO with the controlword also maps %s; canopen's state "
                    "changes send that whole PDO", self.config.node_id, ", ".join(others))

    # ------------------------------------------------------------------ callbacks (CAN thread)

    def _on_heartbeat(self, state: int):
        with self._events:
            self._last_heartbeat = time.monotonic()
            self._nmt_state = state
            if state == 0 and self._configured:
                self._rebooted = True
                self._set_fault_message("drive rebooted (boot-up message): reset_fault() to re-configure")
            self._events.notify_all()

    def _on_emcy(self, error: EmcyError):
        with self._events:
            if error.code & 0xFF00 == 0:
                self._emcy_active = False
            else:
                self._emcy_active = True
                self._fault_code = error.code
                self._set_fault_message(f"EMCY 0x{error.code:04X} ({error.get_desc() or 'unknown'}), "
                                        f"error register 0x{error.register:02X}")
            self._events.notify_all()

    def _set_fault_message(self, message: str):
        self._message = message
        self._last_error = message

    def _wait(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + max(timeout, 0.0)
        with self._events:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._events.wait(min(remaining, 0.01))
        return True

    # ------------------------------------------------------------------ SDO helpers

    def _sdo_read(self, index: int, subindex: typing.Optional[int] = None):
        entry = self.node.sdo[index]
        return (entry if subindex is None else entry[subindex]).raw

    def _sdo_write(self, index: int, subindex: typing.Optional[int], value):
        entry = self.node.sdo[index]
        try:
            (entry if subindex is None else entry[subindex]).raw = value
        except SdoAbortedError as exc:
            where = f"0x{index:04X}" + ("" if subindex is None else f" sub {subindex}")
            raise Epos4Error(self.config, f"refused {where} = {value} ({exc})") from None

    def _try_read_statusword(self) -> typing.Optional[int]:
        try:
            return self._sdo_read(0x6041)
        except _SDO_ERRORS:
            return None

    def _refresh(self):
        """Reads statusword and position actual (SDO)."""
        self._statusword = self._sdo_read(0x6041)
        self._position = self._sdo_read(0x6064)

    def _read_fault_code(self):
        try:
            code = self._sdo_read(0x603F)
        except _SDO_ERRORS:
            return
        if code:
            self._fault_code = code

    # ------------------------------------------------------------------ public API

    def heartbeat_age(self) -> float:
        last = self._last_heartbeat
        return math.inf if last is None else time.monotonic() - last

    def heartbeat_ok(self) -> bool:
        """The drive's last heartbeat is at most ``heartbeat_timeout`` old."""
        return self.heartbeat_age() <= self.config.heartbeat_timeout

    def _hold_reason(self) -> str:
        """Why no set-point may go out now ("" if one may)."""
        if not self._connected:
            return "driver closed"
        if not self.heartbeat_ok():
            return f"heartbeat lost ({self.heartbeat_age():.3f} s old)"
        if self._rebooted:
            return self._message
        if self._emcy_active:
            return self._message
        if self._nmt_state != NMT_OPERATIONAL:
            return f"NMT state {_NMT_NAMES.get(self._nmt_state, self._nmt_state)}"
        states = {_state_name(self._statusword)}
        if 0x6041 in self.node.tpdo_pointers:
            states.add(_state_name(self.node.tpdo_values.get(0x6041)))
        if states != {"OPERATION ENABLED"}:
            return "drive " + "/".join(sorted(states))
        return ""

    def poll(self) -> Epos4Status:
        """Reads statusword and position actual by SDO (skipped while the heartbeat is lost,
        so that a missing drive does not block on SDO timeouts) and returns the status."""
        with self._lock:
            if self._connected and self.heartbeat_ok():
                try:
                    self._refresh()
                except _SDO_ERRORS as exc:
                    self._comm_message = f"SDO: {exc}"
                else:
                    self._comm_message = ""
                    if _state_name(self._statusword) in ("FAULT", "FAULT REACTION ACTIVE"):
                        self._read_fault_code()
                        if not self._message:
                            self._set_fault_message(
                                f"drive in FAULT (error code 0x{self._fault_code:04X})")
            return self.status(refresh=False)

    def status(self, refresh: bool = True) -> Epos4Status:
        """The status; ``refresh`` reads the drive first (``poll()``)."""
        if refresh:
            return self.poll()
        with self._lock:
            state = _state_name(self._statusword)
            fault = (state in ("FAULT", "FAULT REACTION ACTIVE") or self._emcy_active
                     or self._rebooted)
            hold = self._hold_reason()
            message = self._message or hold or self._comm_message
            return Epos4Status(
                state=state, enabled=not hold and not fault, fault=fault,
                fault_code=self._fault_code if fault else 0, message=message,
                last_error=self._last_error,
                heartbeat_ok=self.heartbeat_ok(), heartbeat_age=self.heartbeat_age(),
                nmt_state=_NMT_NAMES.get(self._nmt_state, str(self._nmt_state)),
                position=math.nan if self._position is None else self.config.to_angle(self._position),
                statusword=-1 if self._statusword is None else self._statusword)

    def set_jaw(self, angle: float) -> bool:
        """Commands the jaw angle (rad), clamped to [jaw_closed, jaw_open]: writes the target
        position 0x607A, then controlword 0x3F (new set-point, change immediately) and 0x0F,
        all by SDO. Returns False, sending nothing, while a fault, a reboot or a lost heartbeat
        holds the jaw (``status().message`` says why) or when a transfer fails. An unchanged
        target (same increment) is not sent again."""
        if not math.isfinite(angle):
            return False
        config = self.config
        angle = min(max(float(angle), config.jaw_closed), config.jaw_open)
        low, high = config.position_limits
        counts = min(max(config.to_counts(angle), low), high)
        with self._lock:
            reason = self._hold_reason()
            if reason:
                return False
            if counts == self._last_target:
                return True
            try:
                self.node.sdo[0x607A].raw = counts
                self.node.sdo[0x6040].raw = CW_NEW_SETPOINT
                self.node.sdo[0x6040].raw = CW_ENABLE_OPERATION
            except _SDO_ERRORS as exc:
                self._last_target = None
                self._comm_message = f"set-point not sent: {exc}"
                return False
            self._comm_message = ""
            self._last_target = counts
            self._commanded = angle
            return True

    @property
    def commanded_jaw(self) -> float:
        """The last jaw angle sent (rad, clamped), nan before the first."""
        return self._commanded

    def jaw_angle(self) -> float:
        """The jaw angle (rad) from the position actual value 0x6064 (SDO)."""
        with self._lock:
            self._position = self._sdo_read(0x6064)
            return self.config.to_angle(self._position)

    def reset_fault(self) -> Epos4Status:
        """Clears a fault (canopen's reset_from_fault: fault reset, then to OPERATION ENABLED)
        or, after a reboot of the drive, configures it again. Raises Epos4Error on failure."""
        with self._lock:
            if not self.heartbeat_ok():
                raise Epos4Error(self.config, "cannot reset: heartbeat lost")
            if self._rebooted:
                with self._events:
                    self._rebooted = False
                    self._emcy_active = False
                    self._message = ""
                self._configured = False
                self._bring_up()
                return self.status(refresh=False)
            self._refresh()
            try:
                if _state_name(self._statusword) in ("FAULT", "FAULT REACTION ACTIVE"):
                    self.node.reset_from_fault()
                else:
                    self.node.state = "OPERATION ENABLED"
            except (RuntimeError, ValueError) as exc:
                raise Epos4Error(self.config, f"fault reset failed ({exc})") from None
            self._refresh()
            state = _state_name(self._statusword)
            if state != "OPERATION ENABLED":
                self._read_fault_code()
                raise Epos4Error(self.config, f"fault reset failed (state {state}, error code "
                                              f"0x{self._fault_code:04X})")
            with self._events:
                self._emcy_active = False
                self._fault_code = 0
                self._message = ""
            self._last_target = None
            return self.status(refresh=False)

    def close(self, *, hold: bool = False):
        """Quick stop, disable voltage, disconnect. Idempotent.

        With ``hold`` the drive is left in Operation Enabled at its last target, so the jaw
        keeps its grip (what a shutdown of the teleoperation does), and only the CAN
        connection is closed."""
        with self._lock:
            if not self._connected:
                return
            if not hold and self.heartbeat_ok():
                for controlword in (CW_QUICK_STOP, CW_DISABLE_VOLTAGE):
                    try:
                        self.node.sdo[0x6040].raw = controlword
                    except _SDO_ERRORS as exc:
                        logger.warning("EPOS4 node %d: controlword 0x%02X not sent on close: %s",
                                       self.config.node_id, controlword, exc)
                        break
            self._disconnect()

    def _disconnect(self):
        self._connected = False
        try:
            self.network.disconnect()
        except Exception as exc:  # a receive-thread error re-raised by canopen's check()
            logger.warning("EPOS4 node %d: disconnect: %s", self.config.node_id, exc)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def check(config: Epos4Gripper, *, bus: typing.Optional[can.BusABC] = None) -> typing.Tuple[bool, str]:
    """Start-up check: brings the drive up (connect, configure, OPERATION ENABLED), reports,
    and closes again (quick stop, disable). Returns (ok, one line), e.g.
    ``(True, "gripper: EPOS4 node 1 on can0 found, state OPERATION ENABLED")``,
    ``(False, "gripper: EPOS4 node 1 on can0 missing (no heartbeat in 0.5 s)")`` or
    ``(False, "gripper: EPOS4 node 1 on can0 wrong mode (...)")``."""
    prefix = f"gripper: EPOS4 node {config.node_id} on {config.channel}"
    try:
        config.validate()
    except ValueError as exc:
        return False, f"{prefix} not configured ({exc})"
    try:
        driver = Epos4Driver(config, bus=bus)
    except Epos4Error as exc:
        return False, f"{prefix} {exc.reason}"
    try:
        status = driver.poll()
    finally:
        driver.close()
    if status.fault:
        return False, f"{prefix} found, state {status.state}: {status.message}"
    if not status.enabled:
        return False, f"{prefix} found, state {status.state} ({status.message})"
    return True, f"{prefix} found, state {status.state}"


class Epos4GripperSystem(LeafSystem):
    """The jaw drive in the diagram: the set-point to the EPOS4, the measured jaw back.

    .. pydrake_system::

        name: Epos4GripperSystem
        input_ports:
        - jaw_position_desired
        output_ports:
        - jaw_position_measured
        - gripper_status

    - ``jaw_position_desired`` (1): jaw angle set-point (rad), e.g. from GripperController;
      clamped to [jaw_closed, jaw_open]. Non-finite or unconnected: no new set-point.
    - ``jaw_position_measured`` (1): jaw angle (rad) from the drive's position actual value at
      the last update (the last good value while the drive cannot be read).
    - ``gripper_status`` (3): [enabled, fault, heartbeat_ok] (1.0 / 0.0) at the last update.

    All bus traffic happens in one periodic discrete update (``period`` s): poll the drive,
    then send the set-point if the drive is enabled (``Epos4Driver.set_jaw``), and latch the
    results in the discrete state the outputs show. On a fault or a lost heartbeat no new
    set-point is sent, so the drive holds the last one, and the status keeps being reported.
    The system does not own the driver: the caller closes it.
    """

    def __init__(self, driver: Epos4Driver, period: float = 0.01):
        super().__init__()
        if not period > 0:
            raise ValueError(f"Epos4GripperSystem: period must be > 0, got {period}")
        self._driver = driver
        status = driver.status(refresh=False)
        q0 = status.position if math.isfinite(status.position) else driver.config.jaw_closed
        self._desired = self.DeclareVectorInputPort(name="jaw_position_desired", size=1)
        self._measured = self.DeclareDiscreteState(np.array([q0]))
        self._status = self.DeclareDiscreteState(self._status_vector(status))
        self._setpoint = self.DeclareDiscreteState(np.array([driver.commanded_jaw]))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=float(period), offset_sec=0.0, update=self._update)
        self.DeclareStateOutputPort("jaw_position_measured", self._measured)
        self.DeclareStateOutputPort("gripper_status", self._status)

    @staticmethod
    def _status_vector(status: Epos4Status) -> np.ndarray:
        return np.array([float(status.enabled), float(status.fault), float(status.heartbeat_ok)])

    def last_setpoint(self, context) -> float:
        """The last set-point sent (rad; nan before the first), from the discrete state."""
        return context.get_discrete_state(self._setpoint).GetAtIndex(0)

    def _update(self, context, discrete_state):
        desired = self._desired.Eval(context)[0] if self._desired.HasValue(context) else math.nan
        status = self._driver.poll()
        setpoint = context.get_discrete_state(self._setpoint).GetAtIndex(0)
        if status.enabled and math.isfinite(desired) and self._driver.set_jaw(desired):
            setpoint = self._driver.commanded_jaw
        measured = context.get_discrete_state(self._measured).GetAtIndex(0)
        if math.isfinite(status.position):
            measured = status.position
        discrete_state.set_value(self._measured, [measured])
        discrete_state.set_value(self._status, self._status_vector(status))
        discrete_state.set_value(self._setpoint, [setpoint])


class Epos4GripperDrive(Epos4GripperSystem):
    """An Epos4GripperSystem that owns its driver: connects from a config, reports faults to
    the run supervisor, and on close holds the jaw where it is and closes the CAN port."""

    def __init__(self, config: Epos4Gripper, period: float = 0.01, *, bus=None):
        self._owned_driver = Epos4Driver(config, bus=bus)
        super().__init__(self._owned_driver, period=period)

    def fault_message(self, context):
        enabled, fault, heartbeat_ok = self.GetOutputPort("gripper_status").Eval(context)
        if fault:
            return "EPOS4 fault (jaw held)"
        if not heartbeat_ok:
            return "EPOS4 heartbeat lost (jaw held)"
        return None

    def close(self):
        self._owned_driver.close(hold=True)
