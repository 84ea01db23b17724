"""Haptic and pedal sources fed over LCM by the surgeon-side bridge.

The surgeon's machine (Omega.7 + foot pedals) runs ``uadt_drake.apps.surgeon_bridge`` and publishes
``uadt.lcmt_haptic_state`` and ``uadt.lcmt_pedal_state``; the patient-side Diagram receives them
with the sources built here. A source is a subscriber (on a UDP bus an ``LcmPoller``, the newest
message taken once per tick; uadt_drake/drivers/lcm_polling.py) followed by a receiver that checks and latches each new
message; the receiver carries the same output ports as the other
haptic sources (``V_in``, ``gripper_opening``) or pedal sources (``pedal``), plus a status port.

The caller owns the ``DrakeLcm``. On a ``udpm://`` bus the poller listens by itself; on any other
(``memq://``) messages only arrive when something pumps the DrakeLcm: add
``LcmInterfaceSystem(lcm)`` to the same Diagram, or call ``lcm.HandleSubscriptions(0)`` between
steps. Example::

    lcm = DrakeLcm("udpm://239.255.76.67:7667?ttl=0")
    builder.AddSystem(LcmInterfaceSystem(lcm))
    haptic = add_lcm_haptic_source(builder, lcm, LcmHaptic().channel)
    pedals = add_lcm_pedal_source(builder, lcm, LcmPedals().channel)
    builder.Connect(haptic.GetOutputPort("V_in"), ...)

Order: a message whose ``utime`` does not increase on the last one accepted (a duplicate, a
packet overtaken on the way, a replay of old traffic) is dropped: a delayed "pedal pressed"
never reads as fresh. It is counted in ``sequence_status``, not as a rejected sample (so a
reordered packet does not stop the motion; the message's age, which it does not renew, does
when only such packets come). The sender's clock may step back (NTP): after
``RESYNC_MESSAGES`` consecutive increasing messages below the last one accepted, the receiver
takes the new time line; until then the link reads as silent.

One voice: every message carries its bridge run's random ``source_id`` (new_source_id). A
receiver binds to the source of the first message it hears after start-up; a message from
another source, or (with ``max_clock_offset``) one whose ``utime`` is more than that far ahead of
this machine's clock (``clock``, epoch s: the wall clock unless a test gives its own), is
refused. A message from the bound source more than ``max_clock_offset`` behind the clock is
late: a stall of this process (a loaded host at start-up) delivers the bridge's messages late,
which is no second voice. It is dropped and counted with the out-of-order ones (``dropped``),
and the link reads its age on; only ``LATE_MESSAGES`` late ones in a row, with none on time
between, are a clock offset, refused as a second voice is. A refused message
changes nothing latched, is counted in ``link_status`` (LinkStatus), and the link
reads as silent (age inf, zero twist, pedals released) until no such message has come for
``REFUSE_HOLD`` s; the pedal gate's watchdog therefore latches at once, and
``fault_message`` / ``link_event`` name the second voice. (A second sender that copies the
bound id and keeps to the clock is not told apart: the link has no authentication.)

Frozen: with ``frozen_timeout_s``, a haptic stream whose nonzero twist stays bit-for-bit
the same for longer than that, while its timestamps stay fresh (a device read that hung
behind a bridge that keeps publishing), is flagged: counted once as a rejected sample and
read as zero twist until the values change. A real Omega.7's velocity, estimated from its
encoders at 1 kHz, never repeats exactly while the hand moves; a twist held at exactly
zero is not flagged.

Safety: the receivers latch the last valid message. If the link dies the latched values stay;
watch ``haptic_status[0]`` / ``pedal_status[0]`` (age of the latched message, in context time) or
pass ``timeout_s`` so that a stale message reads as zero twist / released pedals. A context-time
timeout is only meaningful when the Simulator runs at real-time rate 1.

The configs ``LcmHaptic`` and ``LcmPedals`` (channel, bus, timeouts) are in uadt_drake.config.
"""

import math
import struct
import time
from typing import Optional

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from uadt_drake.config import LcmHaptic, LcmPedals
from uadt_drake.drivers.lcm_polling import add_subscriber
from uadt_drake.lcmtypes.uadt import lcmt_haptic_state, lcmt_pedal_state
from uadt_drake.drivers.haptic_link import new_source_id  # noqa: F401  (the bridge's, and the receivers' peer)
from uadt_drake.registry import register_device
from uadt_drake.signals import SequenceStatus, SourceStatus, index

_AGE, _REJECTED = index(SourceStatus, "age"), index(SourceStatus, "rejected")
_DROPPED, _LATE_RUN = index(SequenceStatus, "dropped"), index(SequenceStatus, "late_run")

#: A haptic message whose linear speed |v| exceeds this (m/s) is rejected.
MAX_LINEAR_SPEED = 1.0
#: A haptic message whose angular speed |w| exceeds this (rad/s) is rejected.
MAX_ANGULAR_SPEED = 10.0
#: Default period (s) at which the receivers latch new messages.
DEFAULT_PERIOD = 1e-3
#: Consecutive increasing messages below the last accepted ``utime`` after which the receiver
#: takes them as the sender's new time line (its clock stepped back).
RESYNC_MESSAGES = 100
#: Late messages in a row (behind this machine's clock by more than ``max_clock_offset``) that
#: are a clock offset, not a stall's backlog (after one, the LcmPoller takes the newest message
#: queued, or drops a full queue: lcm_polling.py): 0.1 s of them at 1 kHz.
LATE_MESSAGES = 100
#: After a refused message (a second source, a utime beyond ``max_clock_offset``), the link reads
#: as silent until none has come for this long (s, context time).
REFUSE_HOLD = 0.1
#: Why a message was refused (LinkStatus.why, bits).
OTHER_SOURCE, CLOCK_OFFSET = 1, 2

LinkStatus = namedview("LinkStatus", ["bound", "refused", "refused_count", "source", "offset", "why",
                                      "refused_at"])
"""``link_status`` of an LCM receiver: the source id it bound to (-1 before the first message),
1.0 while the link is refused, the messages refused so far, the source id, utime offset from
this machine's clock (s; NaN without a clock check) and why (OTHER_SOURCE | CLOCK_OFFSET) of
the last refused one, and when it came (context time)."""
_BOUND, _REFUSED, _REFUSED_COUNT, _SOURCE, _OFFSET, _WHY, _REFUSED_AT = range(len(LinkStatus._fields))


def wall_clock(context=None) -> float:
    """This machine's clock, epoch seconds (what the bridge stamps ``utime`` with)."""
    return time.time()


def refusal(status) -> str:
    """The reason a LinkStatus (or its values) gives for its last refused message."""
    s = LinkStatus(np.asarray(status, dtype=float))
    parts = []
    if int(s.why) & OTHER_SOURCE:
        parts.append(f"a message from a second source {int(s.source):#x} (bound to {int(s.bound):#x})")
    if int(s.why) & CLOCK_OFFSET:
        parts.append(f"utime {s.offset:+.3f} s from this machine's clock")
    return ", ".join(parts) or "refused"


def link_event(channel: str):
    """``describe(before, now)`` for SafetyEventLog's ``watch`` of a receiver's ``link_status``:
    a fault when the link is refused, a recovery when it is taken again."""
    def describe(before, now):
        if now[_REFUSED] and not before[_REFUSED]:
            return [("fault", f"{channel}: {refusal(now)}: link refused, motion stopped")]
        if before[_REFUSED] and not now[_REFUSED]:
            return [("recovery", f"{channel}: no second voice for {REFUSE_HOLD:g} s; the link from "
                                 f"{int(now[_BOUND]):#x} is taken again (a fresh press re-engages)")]
        return []
    return describe


def haptic_message_problem(twist, gripper) -> Optional[str]:
    """Why a haptic sample (twist [wx,wy,wz,vx,vy,vz], gripper) is unacceptable, or None if it is fine.

    Rejected: any non-finite value, gripper outside [0, 1], |v| > MAX_LINEAR_SPEED or
    |w| > MAX_ANGULAR_SPEED.
    """
    V = np.asarray(twist, dtype=float).reshape(-1)
    if V.shape != (6,):
        return f"twist has {V.size} values; expected 6"
    if not (np.all(np.isfinite(V)) and math.isfinite(gripper)):
        return "non-finite value"
    if not 0.0 <= gripper <= 1.0:
        return f"gripper {gripper} outside [0, 1]"
    if np.linalg.norm(V[3:]) > MAX_LINEAR_SPEED:
        return f"|v| = {np.linalg.norm(V[3:]):.3g} m/s > {MAX_LINEAR_SPEED}"
    if np.linalg.norm(V[:3]) > MAX_ANGULAR_SPEED:
        return f"|w| = {np.linalg.norm(V[:3]):.3g} rad/s > {MAX_ANGULAR_SPEED}"
    return None


class RawLcmMessage:
    """An LCM "type" that keeps a message's bytes undecoded, so that the receiver, not the
    subscriber, decodes it: a malformed datagram is then rejected and counted instead of
    stopping the Diagram with a decode error."""

    def __init__(self, data: bytes = b""):
        self.data = data

    @staticmethod
    def decode(data):
        return RawLcmMessage(bytes(data))

    def encode(self) -> bytes:
        return self.data


class _LatchingReceiver(LeafSystem):
    """Shared machinery: a periodic unrestricted update latches each new, valid message.

    Discrete state: [*values, t_latched, rejected_count, have_valid].
    Abstract state: the encoded bytes of the last message seen (valid or not), so that a message
    is processed once however many steps it sits on the subscriber's output.
    Sequence state: [last accepted utime, utime of the last message below it, how many
    increasing ones below it in a row, dropped out-of-order count, time the values last
    changed, frozen flag] (see the module's docstring).
    """

    def __init__(self, input_name: str, message_type, num_values: int, period_s: float,
                 timeout_s: Optional[float], frozen_timeout_s: Optional[float] = None,
                 max_clock_offset: Optional[float] = None, clock=wall_clock):
        super().__init__()
        if not period_s > 0:
            raise ValueError(f"period_s {period_s} must be > 0")
        if timeout_s is not None and not timeout_s > 0:
            raise ValueError(f"timeout_s {timeout_s} must be > 0 or None")
        if max_clock_offset is not None and not max_clock_offset > 0:
            raise ValueError(f"max_clock_offset {max_clock_offset} must be > 0 or None")
        self._max_clock_offset = max_clock_offset
        self._clock = clock
        self._n = num_values
        self._timeout_s = timeout_s
        self._message_type = message_type
        default_message = RawLcmMessage()
        self._input = self.DeclareAbstractInputPort(input_name, AbstractValue.Make(default_message))
        # The subscriber's output before any message is a default-constructed message: treat it
        # as already seen. (A real message equal to the default, all zeros with utime 0, is
        # therefore ignored; senders always stamp utime.)
        self._state_index = self.DeclareDiscreteState(np.concatenate(
            [np.zeros(num_values), [0.0, 0.0, 0.0]]))
        self._seen_index = self.DeclareAbstractState(AbstractValue.Make(default_message.encode()))
        self._frozen_timeout_s = frozen_timeout_s or None
        initial = SequenceStatus.Zero()
        initial.last_utime, initial.below_utime = -1.0, -1.0
        self._sequence_index = self.DeclareDiscreteState(initial[:])
        self.DeclareStateOutputPort("sequence_status", self._sequence_index)
        link = LinkStatus.Zero()
        link.bound, link.offset, link.refused_at = -1.0, math.nan, -math.inf
        self._link_index = self.DeclareDiscreteState(link[:])
        self.DeclareStateOutputPort("link_status", self._link_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._latch)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._latch)

    # Subclasses: return (values, None) for a valid message or (None, reason) to reject it.
    def _parse(self, message):
        raise NotImplementedError

    def _on_reject(self, x):
        """What a rejected message does to the latched values (default: nothing)."""

    def set_clock(self, clock) -> None:
        """``clock(context)``: this machine's clock, epoch s, that ``utime`` is checked against."""
        self._clock = clock

    def _latch(self, context, state):
        encoded = self._input.Eval(context).encode()
        now = context.get_time()
        link = context.get_discrete_state(self._link_index)
        healed = bool(link.GetAtIndex(_REFUSED)) and now - link.GetAtIndex(_REFUSED_AT) > REFUSE_HOLD
        if healed:
            state.get_mutable_discrete_state(self._link_index).SetAtIndex(_REFUSED, 0.0)
        if encoded == context.get_abstract_state(self._seen_index).get_value():
            return EventStatus.Succeeded() if healed else EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._seen_index).set_value(encoded)
        x = state.get_mutable_discrete_state(self._state_index).get_mutable_value()
        try:
            message = self._message_type.decode(encoded)
        except (ValueError, IndexError, struct.error):
            message = None
        if message is not None and self._refuse(context, message, state):
            return EventStatus.Succeeded()
        values, _reason = self._parse(message) if message is not None else (None, "undecodable")
        if values is None:
            x[self._n + 1] += 1.0
            self._on_reject(x)
            return EventStatus.Succeeded()
        seq = state.get_mutable_discrete_state(self._sequence_index).get_mutable_value()
        if not self._in_order(float(message.utime), seq):
            return EventStatus.Succeeded()
        if not (x[self._n + 2] and np.array_equal(x[:self._n], values)):
            seq[4], seq[5] = now, 0.0                       # the values changed
        elif (self._frozen_timeout_s is not None and not seq[5] and self._can_freeze(values)
              and now - seq[4] > self._frozen_timeout_s):
            seq[5] = 1.0                                    # frozen: flagged once, as a rejected sample
            x[self._n + 1] += 1.0
        x[:self._n] = values
        x[self._n] = now
        x[self._n + 2] = 1.0
        return EventStatus.Succeeded()

    def _refuse(self, context, message, state) -> bool:
        """Whether ``message`` is not to be latched: a second voice (another source, or its
        utime too far from this machine's clock), or late (the module's docstring); binds to
        the first source heard; updates the link and sequence state."""
        link = state.get_mutable_discrete_state(self._link_index).get_mutable_value()
        source = float(message.source_id)
        why, offset = 0, math.nan
        if link[_BOUND] >= 0 and source != link[_BOUND]:
            why |= OTHER_SOURCE
        if self._max_clock_offset is not None:
            offset = message.utime * 1e-6 - self._clock(context)
            if not why:   # the bound source's (or the first heard): late ones are counted in a row
                late = offset < -self._max_clock_offset
                seq = state.get_mutable_discrete_state(self._sequence_index).get_mutable_value()
                seq[_LATE_RUN] = seq[_LATE_RUN] + 1.0 if late else 0.0
                if late and seq[_LATE_RUN] < LATE_MESSAGES:
                    seq[_DROPPED] += 1.0
                    return True
            if not abs(offset) <= self._max_clock_offset:
                why |= CLOCK_OFFSET
        if not why:
            if link[_BOUND] < 0:
                link[_BOUND] = source
            return False
        link[_REFUSED], link[_REFUSED_COUNT] = 1.0, link[_REFUSED_COUNT] + 1.0
        link[_SOURCE], link[_OFFSET], link[_WHY], link[_REFUSED_AT] = source, offset, float(why), context.get_time()
        return True

    def _refused(self, context) -> bool:
        return bool(context.get_discrete_state(self._link_index).GetAtIndex(_REFUSED))

    def fault_message(self, context) -> Optional[str]:
        """While the link is refused, why (hardware_run's device-fault watch stops the run)."""
        link = context.get_discrete_state(self._link_index).get_value()
        return f"LCM link refused: {refusal(link)}" if link[_REFUSED] else None

    @staticmethod
    def _in_order(utime: float, seq) -> bool:
        """Whether a message stamped ``utime`` is newer than the last accepted one (or starts
        the sender's new time line); updates the sequence state ``seq``."""
        if utime > seq[0]:
            seq[0], seq[2] = utime, 0.0
            return True
        seq[2] = seq[2] + 1.0 if utime > seq[1] and seq[2] > 0 else 1.0
        seq[1] = utime
        if seq[2] >= RESYNC_MESSAGES:                       # the sender's clock stepped back
            seq[0], seq[2] = utime, 0.0
            return True
        seq[3] += 1.0
        return False

    def _can_freeze(self, values) -> bool:
        """Whether these latched values, repeated exactly, betray a frozen stream."""
        return False

    def _frozen(self, context) -> bool:
        return bool(context.get_discrete_state(self._sequence_index).GetAtIndex(5))

    def _x(self, context):
        return context.get_discrete_state(self._state_index).get_value()

    def _age(self, context) -> float:
        x = self._x(context)
        if not x[self._n + 2] or self._refused(context):
            return math.inf
        return context.get_time() - x[self._n]

    def _fresh(self, context) -> bool:
        """A valid message is latched and (with a timeout) not stale."""
        age = self._age(context)
        return math.isfinite(age) and (self._timeout_s is None or age <= self._timeout_s)

    def _calc_status(self, context, output: BasicVector):
        # By index, not a view: this runs every tick (a view costs about 1 µs to build).
        output.SetAtIndex(_AGE, self._age(context))
        output.SetAtIndex(_REJECTED, self._x(context)[self._n + 1])

    def _state_and_time(self):
        return {self.all_state_ticket(), self.time_ticket()}


class LcmHapticReceiver(_LatchingReceiver):
    """Turns lcmt_haptic_state messages into the haptic-source ports.

    .. pydrake_system::

        name: LcmHapticReceiver
        input_ports:
        - haptic_message
        output_ports:
        - V_in
        - gripper_opening
        - haptic_status

    - ``haptic_message`` (abstract): the lcmt_haptic_state's bytes from the subscriber.
    - ``V_in`` (6): the handle twist in {in}, [wx, wy, wz, vx, vy, vz] (rad/s, m/s), as latched.
    - ``gripper_opening`` (1): 0 closed .. 1 open, as latched.
    - ``haptic_status`` (2): SourceStatus (uadt_drake/signals.py): age, rejected count; the age is the context time since
      the latched message arrived (inf before the first valid one).
    - ``sequence_status`` (7): SequenceStatus (uadt_drake/signals.py); ``dropped`` counts
      out-of-order and late messages, ``frozen`` is 1 while the stream is frozen.
    - ``link_status`` (7): LinkStatus: the bound source, and the refused messages of any
      other (see the module's docstring, "One voice").

    Every ``period_s`` a periodic unrestricted update looks at the input; a message not seen before
    is checked (haptic_message_problem): a bad one is counted and dropped, the last valid one
    stays latched, with zero twist (a dropped sample moves nothing); a datagram that does not
    decode is rejected the same way. Before the first valid message, and when ``timeout_s`` is given and the
    latched message is older than that, the outputs are zero twist and gripper 0. The outputs
    depend on state and time only (no direct feedthrough).
    """

    def __init__(self, period_s: float = DEFAULT_PERIOD, timeout_s: Optional[float] = None,
                 frozen_timeout_s: Optional[float] = None, max_clock_offset: Optional[float] = None,
                 clock=wall_clock):
        super().__init__("haptic_message", lcmt_haptic_state, 7, period_s, timeout_s, frozen_timeout_s,
                         max_clock_offset, clock)
        self.DeclareVectorOutputPort("V_in", 6, self._calc_V_in,
                                     prerequisites_of_calc=self._state_and_time())
        self.DeclareVectorOutputPort("gripper_opening", 1, self._calc_gripper,
                                     prerequisites_of_calc=self._state_and_time())
        self.DeclareVectorOutputPort("haptic_status", len(SourceStatus._fields), self._calc_status,
                                     prerequisites_of_calc=self._state_and_time())

    def _on_reject(self, x):
        x[:6] = 0.0   # a dropped sample moves nothing: zero twist until the next valid one

    def _can_freeze(self, values) -> bool:
        return bool(np.any(values[:6] != 0.0))

    def _parse(self, message):
        problem = haptic_message_problem(message.twist, message.gripper)
        if problem is not None:
            return None, problem
        return np.concatenate([np.asarray(message.twist, dtype=float), [message.gripper]]), None

    def _calc_V_in(self, context, output: BasicVector):
        output.SetFromVector(self._x(context)[:6] if self._fresh(context) and not self._frozen(context)
                             else np.zeros(6))

    def _calc_gripper(self, context, output: BasicVector):
        output.SetAtIndex(0, self._x(context)[6] if self._fresh(context) else 0.0)


class LcmPedalReceiver(_LatchingReceiver):
    """Turns lcmt_pedal_state messages into the pedal-source port.

    .. pydrake_system::

        name: LcmPedalReceiver
        input_ports:
        - pedal_message
        output_ports:
        - pedal
        - pedal_status

    - ``pedal_message`` (abstract): the lcmt_pedal_state's bytes from the subscriber.
    - ``pedal`` (1): 1 only if the latched message says pressed and connected, else 0; 0 before
      the first message and, with ``timeout_s``, once the latched message is older than that.
    - ``pedal_status`` (2): SourceStatus: age, rejected count (inf age before the first message).
      A message with a negative utime is rejected.
    - ``sequence_status`` (7): as LcmHapticReceiver's (a pedal stream is never frozen: a held
      pedal repeats itself).
    - ``link_status`` (7): LinkStatus, as LcmHapticReceiver's.
    """

    def __init__(self, period_s: float = DEFAULT_PERIOD, timeout_s: Optional[float] = None,
                 max_clock_offset: Optional[float] = None, clock=wall_clock):
        super().__init__("pedal_message", lcmt_pedal_state, 1, period_s, timeout_s,
                         max_clock_offset=max_clock_offset, clock=clock)
        self.DeclareVectorOutputPort("pedal", 1, self._calc_pedal,
                                     prerequisites_of_calc=self._state_and_time())
        self.DeclareVectorOutputPort("pedal_status", len(SourceStatus._fields), self._calc_status,
                                     prerequisites_of_calc=self._state_and_time())

    def _parse(self, message):
        if message.utime < 0:
            return None, f"negative utime {message.utime}"
        return [1.0 if (message.pressed and message.connected) else 0.0], None

    def _calc_pedal(self, context, output: BasicVector):
        output.SetAtIndex(0, self._x(context)[0] if self._fresh(context) else 0.0)


def _add_source(builder, lcm, channel, name, message_type, receiver, period_s):
    # Bytes in, decoded by the receiver (see RawLcmMessage); polled once per tick
    # (uadt_drake/drivers/lcm_polling.py), so a 1 kHz stream adds no Simulator step.
    subscriber = add_subscriber(builder, f"{name}_subscriber", channel=channel, lcm_type=RawLcmMessage, lcm=lcm,
                                period=period_s)
    builder.AddSystem(receiver)
    receiver.set_name(name)
    builder.Connect(subscriber.get_output_port(), receiver.get_input_port(0))
    return receiver


def add_lcm_haptic_source(builder, lcm, channel: str, name: str = "haptic_source", *,
                          period_s: float = DEFAULT_PERIOD, timeout_s: Optional[float] = None,
                          frozen_timeout_s: Optional[float] = None,
                          max_clock_offset: Optional[float] = None) -> LcmHapticReceiver:
    """Adds a subscriber (``add_subscriber``) on ``channel`` and an LcmHapticReceiver (named ``name``).

    Returns the receiver; its ``V_in``, ``gripper_opening`` and ``haptic_status`` ports are the
    source's ports (and ``link_status``; ``max_clock_offset``: see the module's docstring). ``lcm`` (a DrakeLcm) is the caller's;
    see the module docstring for who pumps it.
    """
    return _add_source(builder, lcm, channel, name, lcmt_haptic_state,
                       LcmHapticReceiver(period_s=period_s, timeout_s=timeout_s,
                                         frozen_timeout_s=frozen_timeout_s, max_clock_offset=max_clock_offset),
                       period_s)


def add_lcm_pedal_source(builder, lcm, channel: str, name: str = "pedal_source", *,
                         period_s: float = DEFAULT_PERIOD, timeout_s: Optional[float] = None,
                         max_clock_offset: Optional[float] = None) -> LcmPedalReceiver:
    """Adds a subscriber (``add_subscriber``) on ``channel`` and an LcmPedalReceiver (named ``name``).

    Returns the receiver (ports ``pedal``, ``pedal_status``); see add_lcm_haptic_source for who
    owns and pumps ``lcm``.
    """
    return _add_source(builder, lcm, channel, name, lcmt_pedal_state,
                       LcmPedalReceiver(period_s=period_s, timeout_s=timeout_s,
                                        max_clock_offset=max_clock_offset),
                       period_s)


# ------------------------------------------------------------------ surgeon side: publishers
def _now_utime() -> int:
    return int(time.time() * 1e6)


def _make_lc(lcm_url: Optional[str], lc):
    if lc is not None:
        return lc
    import lcm as lcm_module
    return lcm_module.LCM(lcm_url) if lcm_url else lcm_module.LCM()


class HapticPublisher:
    """Publishes lcmt_haptic_state with the ``lcm`` Python module (surgeon-side bridge).

    Args:
        channel: LCM channel (LcmHaptic.channel).
        lcm_url: LCM URL, e.g. ``udpm://239.255.76.67:7667?ttl=1``; None for LCM's default
            (``$LCM_DEFAULT_URL``). Ignored when ``lc`` is given.
        lc: an existing ``lcm.LCM`` instance to publish on.
        source_id: the id stamped in every message (the bridge run's, shared with its
            PedalPublisher); None: a new random one (new_source_id).

    Values are sent as given (no checks): the receiver rejects and counts bad ones, so a
    misbehaving device shows on the patient side.
    """

    def __init__(self, channel: str = LcmHaptic.channel, lcm_url: Optional[str] = None, lc=None,
                 source_id: Optional[int] = None):
        self.channel = channel
        self.lc = _make_lc(lcm_url, lc)
        self.source_id = new_source_id() if source_id is None else int(source_id)

    def publish(self, V_in, gripper: float, buttons: int = 0,
                utime: Optional[int] = None) -> lcmt_haptic_state:
        """Sends V_in ([wx,wy,wz,vx,vy,vz] in {in}), gripper (0..1) and buttons; returns the message."""
        message = lcmt_haptic_state()
        message.utime = _now_utime() if utime is None else int(utime)
        message.source_id = self.source_id
        twist = [float(x) for x in np.asarray(V_in, dtype=float).reshape(-1)]
        if len(twist) != 6:
            raise ValueError(f"V_in has {len(twist)} values; expected 6")
        message.twist = twist
        message.gripper = float(gripper)
        message.buttons = int(buttons)
        self.lc.publish(self.channel, message.encode())
        return message


class PedalPublisher:
    """Publishes lcmt_pedal_state with the ``lcm`` Python module (surgeon-side bridge).

    Arguments as HapticPublisher (default channel LcmPedals.channel).
    """

    def __init__(self, channel: str = LcmPedals.channel, lcm_url: Optional[str] = None, lc=None,
                 source_id: Optional[int] = None):
        self.channel = channel
        self.lc = _make_lc(lcm_url, lc)
        self.source_id = new_source_id() if source_id is None else int(source_id)

    def publish(self, pressed: bool, connected: bool = True,
                utime: Optional[int] = None) -> lcmt_pedal_state:
        """Sends the pedal state; returns the message."""
        message = lcmt_pedal_state()
        message.utime = _now_utime() if utime is None else int(utime)
        message.source_id = self.source_id
        message.pressed = bool(pressed)
        message.connected = bool(connected)
        self.lc.publish(self.channel, message.encode())
        return message


# The devices this driver plays (uadt_drake/registry.py). ----------------------------------

def lcm_message_arrives(url: str, channel: str, timeout: float) -> bool:
    """Whether a message on ``channel`` arrives on ``url`` within ``timeout`` s (wall clock)."""
    import lcm as lcm_module

    bus = lcm_module.LCM(url)
    received = []
    subscription = bus.subscribe(channel, lambda *_: received.append(True))
    deadline = time.monotonic() + timeout
    try:
        while not received and time.monotonic() < deadline:
            bus.handle_timeout(20)
    finally:
        bus.unsubscribe(subscription)
    return bool(received)


def _check_link(role):
    def check(config, devices):
        url = devices.lcm_url(config)
        if lcm_message_arrives(url, config.channel, timeout=1.0):
            return True, f"{role}: found ({config.channel} on {url})"
        return False, f"{role}: missing (no {config.channel} on {url} within 1 s; is the surgeon bridge running?)"
    return check


def _add_haptic(builder, config, devices, name):
    return add_lcm_haptic_source(builder, devices.lcm("haptic", config), config.channel, name,
                                 period_s=devices.period, timeout_s=config.timeout,
                                 frozen_timeout_s=config.frozen_timeout,
                                 max_clock_offset=devices.scenario.safety.max_clock_offset)


def _add_pedals(builder, config, devices, name):
    return add_lcm_pedal_source(builder, devices.lcm("pedals", config), config.channel, name,
                                period_s=devices.period, timeout_s=config.timeout,
                                max_clock_offset=devices.scenario.safety.max_clock_offset)


def add_feedback_publisher(builder, feedback, gate, config: LcmHaptic, devices):
    """The force back to the surgeon side: FeedbackMessageSender and an LcmPublisherSystem of
    ``feedback``'s outputs (HapticFeedback) on the scenario's feedback channel, on the haptic
    device's bus."""
    from pydrake.systems.lcm import LcmPublisherSystem

    from uadt_drake.drivers.haptic_link import FeedbackMessageSender
    from uadt_drake.lcmtypes.uadt import lcmt_haptic_feedback

    settings = devices.scenario.feedback
    sender = builder.AddNamedSystem("haptic_feedback_sender", FeedbackMessageSender())
    publisher = builder.AddNamedSystem("haptic_feedback_publisher", LcmPublisherSystem.Make(
        channel=settings.channel, lcm_type=lcmt_haptic_feedback, lcm=devices.lcm("haptic feedback", config),
        publish_period=settings.publish_period))
    builder.Connect(feedback.GetOutputPort("f_in"), sender.GetInputPort("f_in"))
    builder.Connect(feedback.GetOutputPort("gripper_force"), sender.GetInputPort("gripper_force"))
    builder.Connect(gate.GetOutputPort("enabled"), sender.GetInputPort("enabled"))
    builder.Connect(feedback.GetOutputPort("stored_energy"), sender.GetInputPort("stored_energy"))
    builder.Connect(sender.get_output_port(0), publisher.get_input_port())
    return publisher


register_device(LcmHaptic, role="haptic", hardware=True, add=_add_haptic, check=_check_link("haptic"),
                add_feedback=add_feedback_publisher,
                what="the Omega.7 on another machine: `uadt.lcmt_haptic_state` from `uadt-drake surgeon-bridge`")
register_device(LcmPedals, role="pedals", hardware=True, add=_add_pedals, check=_check_link("pedals"),
                what="the foot pedals on another machine: `uadt.lcmt_pedal_state` from `uadt-drake surgeon-bridge`")
