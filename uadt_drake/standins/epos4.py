"""A simulated Maxon EPOS4: a CANopen slave on a python-can bus that plays the forceps-jaw drive.

``SimulatedEpos4`` is canopen's ``LocalNode`` loaded with ``epos4.eds`` (its SDO server, NMT
slave with the heartbeat producer of 0x1017, EMCY producer and TxPDO1) plus, in the node's
read/write callbacks, what canopen does not have: the CiA 402 drive state machine and profile
position mode. It stands in for the real drive in tests (python-can's ``virtual`` interface)
or on a real or virtual CAN interface (``start_thread``).

What it models:

- NMT: boots (boot-up message, then PRE-OPERATIONAL, heartbeat every 0x1017 ms), follows NMT
  commands (start, stop, pre-operational; reset node / reset communication reboot it with a
  new boot-up message; reset node also reloads the EDS defaults). TxPDO1 (by default
  statusword + modes of operation display) is sent while OPERATIONAL, on every change and
  every event-timer period (0x1800 sub 5). SDO is answered in every NMT state (a real drive
  does not in STOPPED).
- CiA 402 state machine, controlword 0x6040 -> statusword 0x6041 (values of
  ``canopen.profiles.p402.State402.SW_MASK``; bit 4 voltage enabled in OPERATION ENABLED and
  QUICK STOP ACTIVE, bit 10 target reached, bit 12 set-point acknowledge). Shutdown 0x06,
  switch on 0x07 (also "disable operation" from OPERATION ENABLED), enable operation 0x0F
  (also from READY TO SWITCH ON, transitions 3+4, and from QUICK STOP ACTIVE), quick stop
  0x02 (OPERATION ENABLED -> QUICK STOP ACTIVE, decelerating at 0x6085; from the other
  states -> SWITCH ON DISABLED), disable voltage 0x00, fault reset on a rising edge of bit 7
  (FAULT -> SWITCH ON DISABLED; while bit 7 is set nothing else is executed). Leaving
  OPERATION ENABLED other than by quick stop switches the power stage off: the jaw stops
  where it is (no load, no coasting).
- Modes 0x6060 (display 0x6061): the modes of ``modes`` are accepted (others abort the SDO
  write with 0x06090030); only profile position (1) moves. On a rising edge of controlword
  bit 4 in OPERATION ENABLED the target 0x607A (bit 6: relative to the last target) is
  clamped to the software position limits 0x607D and, with bit 5 (change set immediately)
  or when no move is under way, becomes the target at once; otherwise it is buffered until
  the current target is reached. Moves follow a trapezoidal profile at the profile velocity
  0x6081 (rpm), acceleration 0x6083 and deceleration 0x6084 (rpm/s) latched with the
  set-point, converted with ``counts_per_rev`` encoder increments per motor revolution.
  Bit 8 (halt) decelerates to a stop. 0x6064 position actual follows exactly (no following
  error); 0x6077 torque actual reads 0 (no load model).
- Faults: ``inject_fault(code)`` -> FAULT (the fault reaction is instantaneous), 0x603F =
  code, 0x1001 error register, 0x1003 error history, an EMCY frame; the fault reset sends
  the EMCY "error reset / no error" frame.
- ``stop_heartbeat()`` / ``resume_heartbeat()``: a drive whose heartbeat disappears (lost
  drive or CAN) while its SDO server still answers.

The motion advances only in ``step(dt)`` (deterministic tests) or in the optional background
thread of ``start_thread()``, which steps with the elapsed wall-clock time.
"""

import logging
import math
import os
import struct
import threading
import time
import typing

import can
import canopen
from canopen.profiles.p402 import State402
from canopen.sdo import SdoAbortedError

logger = logging.getLogger(__name__)

EPOS4_EDS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "epos4.eds")
"""The bundled minimal EPOS4 object dictionary."""

ENCODER_COUNTS_PER_REV = 4096
"""Increments per motor revolution: a 1024-line encoder read in x4 quadrature."""

SUPPORTED_MODES = (1, 3, 6, 8, 9, 10)
"""EPOS4 modes of operation: profile position, profile velocity, homing, CSP, CSV, CST."""

PROFILE_POSITION = 1
DEFAULT_FAULT_CODE = 0x2320
"""CiA 301 0x23xx "current, device output side" (an overcurrent)."""

# Controlword bits (CiA 402).
CW_SWITCH_ON = 1 << 0
CW_ENABLE_VOLTAGE = 1 << 1
CW_QUICK_STOP = 1 << 2  # active low
CW_ENABLE_OPERATION = 1 << 3
CW_NEW_SETPOINT = 1 << 4
CW_CHANGE_IMMEDIATELY = 1 << 5
CW_RELATIVE = 1 << 6
CW_FAULT_RESET = 1 << 7
CW_HALT = 1 << 8

# Statusword bits beyond the state bits.
SW_VOLTAGE_ENABLED = 1 << 4
SW_TARGET_REACHED = 1 << 10
SW_SETPOINT_ACK = 1 << 12
SW_FOLLOWING_ERROR = 1 << 13

ABORT_VALUE_RANGE = 0x06090030
"""SDO abort: value range of parameter exceeded."""

_SUBSTEP = 1e-3
"""Integration step of the motion (s)."""

NOT_READY = "NOT READY TO SWITCH ON"
SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
READY_TO_SWITCH_ON = "READY TO SWITCH ON"
SWITCHED_ON = "SWITCHED ON"
OPERATION_ENABLED = "OPERATION ENABLED"
QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
FAULT = "FAULT"

# Device control commands decoded from the controlword (bit 7 clear).
_DISABLE_VOLTAGE = "disable voltage"
_QUICK_STOP = "quick stop"
_SHUTDOWN = "shutdown"
_SWITCH_ON = "switch on"
_ENABLE_OPERATION = "enable operation"

_TRANSITIONS = {
    (SWITCH_ON_DISABLED, _SHUTDOWN): READY_TO_SWITCH_ON,                # 2
    (READY_TO_SWITCH_ON, _SWITCH_ON): SWITCHED_ON,                      # 3
    (READY_TO_SWITCH_ON, _ENABLE_OPERATION): OPERATION_ENABLED,         # 3 + 4
    (READY_TO_SWITCH_ON, _DISABLE_VOLTAGE): SWITCH_ON_DISABLED,         # 7
    (READY_TO_SWITCH_ON, _QUICK_STOP): SWITCH_ON_DISABLED,              # 7
    (SWITCHED_ON, _ENABLE_OPERATION): OPERATION_ENABLED,                # 4
    (SWITCHED_ON, _SHUTDOWN): READY_TO_SWITCH_ON,                       # 6
    (SWITCHED_ON, _DISABLE_VOLTAGE): SWITCH_ON_DISABLED,                # 10
    (SWITCHED_ON, _QUICK_STOP): SWITCH_ON_DISABLED,                     # 10
    (OPERATION_ENABLED, _SWITCH_ON): SWITCHED_ON,                       # 5
    (OPERATION_ENABLED, _SHUTDOWN): READY_TO_SWITCH_ON,                 # 8
    (OPERATION_ENABLED, _DISABLE_VOLTAGE): SWITCH_ON_DISABLED,          # 9
    (OPERATION_ENABLED, _QUICK_STOP): QUICK_STOP_ACTIVE,                # 11
    (QUICK_STOP_ACTIVE, _DISABLE_VOLTAGE): SWITCH_ON_DISABLED,          # 12
    (QUICK_STOP_ACTIVE, _ENABLE_OPERATION): OPERATION_ENABLED,          # 16
}


def _command(controlword: int) -> typing.Optional[str]:
    """The CiA 402 device control command of a controlword whose bit 7 is clear."""
    if not controlword & CW_ENABLE_VOLTAGE:
        return _DISABLE_VOLTAGE
    if not controlword & CW_QUICK_STOP:
        return _QUICK_STOP
    if not controlword & CW_SWITCH_ON:
        return _SHUTDOWN
    if not controlword & CW_ENABLE_OPERATION:
        return _SWITCH_ON
    return _ENABLE_OPERATION


def _error_register(code: int) -> int:
    """CiA 301 error register 0x1001 for an error code: bit 0 generic plus the class bit."""
    register = 0x01
    if code & 0xF000 == 0x2000:
        register |= 0x02  # current
    elif code & 0xF000 == 0x3000:
        register |= 0x04  # voltage
    elif code & 0xF000 == 0x4000:
        register |= 0x08  # temperature
    elif code & 0xFF00 == 0x8100:
        register |= 0x10  # communication
    elif code & 0xFF00 == 0xFF00:
        register |= 0x80  # manufacturer specific
    elif code & 0xF000 in (0x6000, 0x8000):
        register |= 0x20  # device profile specific
    return register


class SimulatedEpos4:
    """A simulated EPOS4 (CANopen node ``node_id``) on the python-can ``bus``.

    ``bus`` is used (and shut down by ``close()``) by this object only: give the driver its
    own bus object on the same channel. ``eds`` is the object dictionary (default: the
    bundled ``epos4.eds``); ``counts_per_rev`` converts the profile's rpm to increments;
    ``modes`` are the accepted modes of operation (0x6502 reports them). The drive boots
    at construction (``boot=False`` to boot later with ``boot()``).
    """

    def __init__(self, bus: can.BusABC, node_id: int = 1, *, eds: str = EPOS4_EDS,
                 counts_per_rev: float = ENCODER_COUNTS_PER_REV,
                 modes: typing.Sequence[int] = SUPPORTED_MODES, boot: bool = True,
                 notifier_cycle: float = 0.05):
        if not counts_per_rev > 0:
            raise ValueError(f"SimulatedEpos4: counts_per_rev must be > 0, got {counts_per_rev}")
        self._counts_per_rev = float(counts_per_rev)
        self._modes = tuple(int(m) for m in modes)
        self._lock = threading.RLock()
        self._init_drive()
        self._heartbeat_stopped = False
        self._tpdo_running = False
        self._thread: typing.Optional[threading.Thread] = None
        self._thread_stop = threading.Event()
        self._closed = False

        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = notifier_cycle  # bounds how long close() waits
        self.node = self.network.create_node(node_id, eds)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.node.tpdo.read(from_od=True)
        self.network.subscribe(0, self._on_nmt)  # after the NmtSlave's own handler
        self.network.connect()
        if boot:
            self.boot()

    # ------------------------------------------------------------------ life cycle

    def _init_drive(self):
        self._state = NOT_READY
        self._controlword = 0
        self._mode = 0
        self._position = 0.0       # increments (float; 0x6064 is its rounded value)
        self._velocity = 0.0       # increments/s
        self._target: typing.Optional[float] = None
        self._pending: typing.Optional[float] = None
        self._profile = (0.0, 0.0, 0.0)  # velocity, acceleration, deceleration (inc/s, inc/s²)
        self._quick_stop_decel = 0.0
        self._halt = False
        self._setpoint_ack = False
        self._error_code = 0
        self._error_register = 0
        self._history: typing.List[int] = []

    def boot(self):
        """Power-up: boot-up message, NMT PRE-OPERATIONAL with the heartbeat of 0x1017, and the
        drive's automatic transition NOT READY TO SWITCH ON -> SWITCH ON DISABLED."""
        with self._lock:
            self._state = SWITCH_ON_DISABLED
        self.node.nmt.state = "INITIALISING"     # sends the boot-up message
        self.node.nmt.state = "PRE-OPERATIONAL"  # starts the heartbeat producer
        if self._heartbeat_stopped:
            self.node.nmt.stop_heartbeat()

    def close(self):
        """Stops the thread, the heartbeat and the PDOs, and shuts the bus down."""
        if self._closed:
            return
        self._closed = True
        self.stop_thread()
        self.node.nmt.stop_heartbeat()
        self._stop_tpdos()
        self.network.disconnect()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ test hooks

    def inject_fault(self, code: int = DEFAULT_FAULT_CODE, register: typing.Optional[int] = None,
                     data: bytes = b""):
        """A drive fault: FAULT state (motion stops), 0x603F = code, 0x1001 = register (default
        from the code's class), 0x1003 history, and an EMCY frame (code, register, ``data``:
        up to 5 bytes of manufacturer-specific information)."""
        with self._lock:
            self._stop_motion()
            self._state = FAULT
            self._error_code = int(code) & 0xFFFF
            self._error_register = _error_register(code) if register is None else int(register) & 0xFF
            self._history.insert(0, self._error_code)
            del self._history[self._history_size():]
            register = self._error_register
        self.node.emcy.send(code & 0xFFFF, register, bytes(data)[:5])
        self._publish_tpdos()

    def stop_heartbeat(self):
        """The drive's heartbeat stops (a lost drive or CAN); SDO still answers."""
        self._heartbeat_stopped = True
        self.node.nmt.stop_heartbeat()

    def resume_heartbeat(self):
        """The heartbeat comes back with the period of 0x1017."""
        self._heartbeat_stopped = False
        period = self.node.sdo[0x1017].raw
        self.node.nmt.start_heartbeat(period)

    # ------------------------------------------------------------------ motion

    def step(self, dt: float):
        """Advances the simulated drive by ``dt`` seconds (in steps of at most 1 ms)."""
        if dt < 0 or not math.isfinite(dt):
            raise ValueError(f"SimulatedEpos4.step: dt must be finite and >= 0, got {dt}")
        with self._lock:
            remaining = float(dt)
            while remaining > 1e-12:
                h = min(remaining, _SUBSTEP)
                self._integrate(h)
                remaining -= h
        self._publish_tpdos()

    def start_thread(self, period: float = 0.002):
        """Steps the drive with wall-clock time in a background thread (a stand-in drive)."""
        if self._thread is not None:
            return
        self._thread_stop.clear()

        def run():
            last = time.monotonic()
            while not self._thread_stop.wait(period):
                now = time.monotonic()
                self.step(now - last)
                last = now

        self._thread = threading.Thread(target=run, name="SimulatedEpos4", daemon=True)
        self._thread.start()

    def stop_thread(self):
        if self._thread is not None:
            self._thread_stop.set()
            self._thread.join()
            self._thread = None

    def _integrate(self, h: float):
        if self._state == QUICK_STOP_ACTIVE:
            self._brake(self._quick_stop_decel, h)
        elif self._state == OPERATION_ENABLED and self._mode == PROFILE_POSITION:
            if self._halt:
                self._brake(self._profile[2], h)
            elif self._target is not None:
                self._move_toward(self._target, h)
        else:
            self._velocity = 0.0

    def _brake(self, decel: float, h: float):
        speed = max(abs(self._velocity) - decel * h, 0.0)
        self._velocity = math.copysign(speed, self._velocity)
        self._position += self._velocity * h

    def _move_toward(self, target: float, h: float):
        vmax, accel, decel = self._profile
        error = target - self._position
        if vmax <= 0 or accel <= 0 or decel <= 0:
            self._velocity = 0.0
            return
        if abs(error) < 0.5 and abs(self._velocity) <= decel * h:
            self._arrive(target)
            return
        # Fastest velocity toward the target from which the deceleration still stops on it.
        desired = math.copysign(min(vmax, math.sqrt(2.0 * decel * abs(error))), error)
        speeding_up = desired * self._velocity >= 0 and abs(desired) > abs(self._velocity)
        limit = (accel if speeding_up else decel) * h
        self._velocity += min(max(desired - self._velocity, -limit), limit)
        new_position = self._position + self._velocity * h
        if (target - new_position) * error <= 0:  # reached (or would cross) the target
            self._arrive(target)
        else:
            self._position = new_position

    def _arrive(self, target: float):
        self._position = target
        self._velocity = 0.0
        if self._pending is not None:
            self._target, self._pending = self._pending, None

    def _stop_motion(self):
        self._velocity = 0.0
        self._target = None
        self._pending = None

    def _moving(self) -> bool:
        if self._velocity != 0.0:
            return True
        return self._target is not None and abs(self._target - self._position) >= 0.5 and not self._halt

    # ------------------------------------------------------------------ state machine

    def _statusword(self) -> int:
        statusword = State402.SW_MASK[self._state][1]
        if self._state in (OPERATION_ENABLED, QUICK_STOP_ACTIVE):
            statusword |= SW_VOLTAGE_ENABLED
        if not self._moving():
            statusword |= SW_TARGET_REACHED
        if self._setpoint_ack:
            statusword |= SW_SETPOINT_ACK
        return statusword

    def _on_controlword(self, controlword: int):
        previous, self._controlword = self._controlword, controlword
        rising = controlword & ~previous
        state = self._state
        if state == FAULT:
            if rising & CW_FAULT_RESET:
                self._clear_fault()
                self._state = SWITCH_ON_DISABLED
            return
        if state in (FAULT_REACTION_ACTIVE, NOT_READY) or controlword & CW_FAULT_RESET:
            return
        new_state = _TRANSITIONS.get((state, _command(controlword)), state)
        if new_state != state:
            self._enter(new_state)
        elif state == OPERATION_ENABLED:
            self._profile_position(controlword, rising)

    def _enter(self, new_state: str):
        old_state, self._state = self._state, new_state
        self._setpoint_ack = False
        self._halt = False
        if new_state == QUICK_STOP_ACTIVE:
            self._target = None
            self._pending = None
            self._quick_stop_decel = self._to_increments(self.node.sdo[0x6085].raw)
        elif new_state == OPERATION_ENABLED:
            # A new enable holds the jaw where it is until the next set-point.
            self._stop_motion()
        elif old_state in (OPERATION_ENABLED, QUICK_STOP_ACTIVE):
            self._stop_motion()  # power stage off

    def _profile_position(self, controlword: int, rising: int):
        if self._mode != PROFILE_POSITION:
            return
        self._halt = bool(controlword & CW_HALT)
        if not controlword & CW_NEW_SETPOINT:
            self._setpoint_ack = False
            return
        if not rising & CW_NEW_SETPOINT:
            return
        target = float(self.node.sdo[0x607A].raw)
        if controlword & CW_RELATIVE:
            base = self._pending if self._pending is not None else self._target
            target += self._position if base is None else base
        low, high = self.node.sdo[0x607D][1].raw, self.node.sdo[0x607D][2].raw
        if low <= high:
            target = min(max(target, float(low)), float(high))
        self._profile = (self._to_increments(self.node.sdo[0x6081].raw),
                         self._to_increments(self.node.sdo[0x6083].raw),
                         self._to_increments(self.node.sdo[0x6084].raw))
        self._setpoint_ack = True
        if controlword & CW_CHANGE_IMMEDIATELY or not self._moving():
            self._target, self._pending = target, None
        else:
            self._pending = target

    def _clear_fault(self):
        self._error_code = 0
        self._error_register = 0
        self.node.emcy.reset(0)

    def _to_increments(self, rpm: float) -> float:
        """rpm (or rpm/s) of the motor -> increments/s (or increments/s²)."""
        return float(rpm) * self._counts_per_rev / 60.0

    def _history_size(self) -> int:
        entry = self.node.object_dictionary[0x1003]
        return max(len(entry) - 1, 0)

    # ------------------------------------------------------------------ object dictionary

    def _on_read(self, index, subindex, od, **kwargs):
        with self._lock:
            if index == 0x6041:
                return self._statusword()
            if index == 0x6061:
                return self._mode
            if index == 0x6064:
                return int(round(self._position))
            if index == 0x603F:
                return self._error_code
            if index == 0x1001:
                return self._error_register
            if index == 0x6077:
                return 0
            if index == 0x6502:
                return sum(1 << (mode - 1) for mode in self._modes if 1 <= mode <= 32)
            if index == 0x1003:
                if subindex == 0:
                    return len(self._history)
                return self._history[subindex - 1] if subindex <= len(self._history) else 0
        return None

    def _on_write(self, index, subindex, od, data, **kwargs):
        value = od.decode_raw(data)
        with self._lock:
            if index == 0x6040:
                self._on_controlword(value)
            elif index == 0x6060:
                if value != 0 and value not in self._modes:
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
                if value != self._mode:
                    self._stop_motion()  # a mode change ends the move; the jaw stops where it is
                self._mode = value
            elif index == 0x1003 and subindex == 0:
                if value != 0:
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
                self._history.clear()
            elif index == 0x1017 and self._heartbeat_stopped:
                self.node.nmt.stop_heartbeat()  # the NmtSlave restarted it for the new period
        if index in (0x6040, 0x6060):
            self._publish_tpdos()

    # ------------------------------------------------------------------ NMT and PDO

    def _on_nmt(self, can_id, data, timestamp):
        command, node_id = struct.unpack_from("BB", data)
        if node_id not in (0, self.node.id):
            return
        if command in (0x81, 0x82):  # reset node / reset communication
            self._stop_tpdos()
            self.node.nmt.stop_heartbeat()
            with self._lock:
                if command == 0x81:
                    self.node.data_store.clear()
                    self._init_drive()
                    self._state = SWITCH_ON_DISABLED
            self.boot()
            return
        if self.node.nmt.state == "OPERATIONAL":
            self._start_tpdos()
        else:
            self._stop_tpdos()

    def _start_tpdos(self):
        if self._tpdo_running:
            return
        self._tpdo_running = True
        self._publish_tpdos(force=True)
        for pdo_map in self.node.tpdo.values():
            if pdo_map.enabled and pdo_map.event_timer:
                pdo_map.start(pdo_map.event_timer / 1000.0)

    def _stop_tpdos(self):
        self._tpdo_running = False
        for pdo_map in self.node.tpdo.values():
            pdo_map.stop()

    def _publish_tpdos(self, force: bool = False):
        """Refreshes the enabled TxPDOs from the object dictionary; sends those that changed."""
        if not self._tpdo_running:
            return
        for pdo_map in self.node.tpdo.values():
            if not pdo_map.enabled:
                continue
            with self._lock:
                before = bytes(pdo_map.data)
                for variable in pdo_map:
                    variable.data = self.node.get_data(variable.index, variable.subindex)
                changed = bytes(pdo_map.data) != before
            if changed or force:
                try:
                    pdo_map.transmit()
                except (can.CanError, RuntimeError) as exc:
                    logger.debug("TxPDO not sent: %s", exc)

    # ------------------------------------------------------------------ inspection

    @property
    def state(self) -> str:
        """The CiA 402 state name (as canopen's BaseNode402.state spells it)."""
        with self._lock:
            return self._state

    @property
    def statusword(self) -> int:
        with self._lock:
            return self._statusword()

    @property
    def controlword(self) -> int:
        with self._lock:
            return self._controlword

    @property
    def mode(self) -> int:
        """Modes of operation display (0x6061)."""
        with self._lock:
            return self._mode

    @property
    def position(self) -> int:
        """Position actual value (0x6064), increments."""
        with self._lock:
            return int(round(self._position))

    @property
    def velocity(self) -> float:
        """Increments/s."""
        with self._lock:
            return self._velocity

    @property
    def target(self) -> typing.Optional[int]:
        """The target of the move under way or last reached (increments); None when there is
        none (not enabled, or enabled without a set-point since)."""
        with self._lock:
            return None if self._target is None else int(round(self._target))

    @property
    def error_code(self) -> int:
        with self._lock:
            return self._error_code

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    def value(self, index: int, subindex: int = 0):
        """An object of the drive's dictionary, as a remote SDO upload would read it."""
        entry = self.node.sdo[index]
        if isinstance(entry, canopen.sdo.SdoVariable):
            return entry.raw
        return entry[subindex].raw
