"""An LCM subscriber that the Diagram polls once per control tick, as drake-franka-driver polls
its commands.

Drake's ``LcmSubscriberSystem`` is fed by ``LcmInterfaceSystem``, which handles the bus at
every Simulator step and, whenever it has handled a message, holds the Diagram's time for one
more step (drake/systems/lcm/lcm_interface_system.cc, ``DoCalcNextUpdateTime``: "time is
prevented from advancing while there are messages in LCM receive queue"); the subscriber then
takes the message in an unrestricted update at that same time. A 1 kHz stream therefore costs
one more Simulator step per message: in ``run`` against a driver's 1 kHz status every control
tick was two Simulator steps, the second one (event collection over the whole Diagram, the
subscriber's update, the run's monitor) about 170 us of the tick's 730 us on this 2-core host.

drake-franka-driver does it the other way round: once per control tick it takes every queued
message (franka_driver.cc 366, ``while (lcm_.handleTimeout(0) > 0)``). ``LcmPoller`` does the
same inside the Diagram: a periodic unrestricted update every ``period`` at offset 0 takes every
message queued on its channel and keeps the newest one in its abstract state; its output port
is that message, as LcmSubscriberSystem's is (the lcm_type's default before the first). Being an
unrestricted update, it is applied before the discrete updates of the same tick, so a system
that reads it in a discrete update at that tick (PandaStatusMonitor) sees the message that came
in before the tick, not the one before that.

The poller listens on an LCM instance of its own (the ``lcm`` module on the bus's ``udpm://``
URL; UDP multicast reaches every instance), so the bus's DrakeLcm has no subscription of it and
LcmInterfaceSystem never holds time for it. ``add_subscriber`` adds one on a ``udpm://`` bus; on
any other bus (``memq://``: in one process a second instance would hear nothing) it adds Drake's
LcmSubscriberSystem as before.

A stall (the process held back by a loaded host, or stopped) leaves the newest messages lost:
LCM queues at most ``QUEUE_CAPACITY`` messages a subscription and drops a message for which no
subscription has room (lcm/lcm_udpm.c, the ``lcm_try_enqueue_message`` calls: "is there a subscriber
that still wants it?"), so a full queue holds the stall's oldest messages. A poll that takes a
full queue therefore drops it and counts it (``overflowed``): its newest message is as old as the
stall, and read as new it would be a stale "pedal pressed", or a sender's utime that seems far
from this machine's clock (the LCM receivers refuse that as a second voice). The next poll takes
what came after.

A datagram the lcm_type cannot decode is dropped and counted (``undecodable``), as lcm-cpp's
typed handler drops it before drake-franka-driver's handler sees it. Only the newest message of
a tick is decoded. ``wait_timeout`` (s): at initialisation, drop what queued while the Diagram
was built and wait up to this long for a fresh message (LcmSubscriberSystem's
``wait_for_message_on_initialization_timeout``).
"""

from __future__ import annotations

import time

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from uadt_drake import stopping

#: Messages LCM queues for a poller's subscription (lcm-c's default, set explicitly); a poll that
#: takes this many found the queue full (see the module's docstring).
QUEUE_CAPACITY = 30


def polled_url(lcm) -> str | None:
    """The URL an LcmPoller listens on for the bus ``lcm`` (a DrakeLcm or the LcmInterfaceSystem
    that ApplyLcmBusConfig makes): its URL when it is UDP multicast, else None."""
    url = lcm.get_lcm_url() if hasattr(lcm, "get_lcm_url") else ""
    return url if url.startswith("udpm://") else None


def add_subscriber(builder, name: str, *, channel: str, lcm_type, lcm, period: float, wait_timeout: float = 0.0):
    """The subscriber of ``channel`` on the bus ``lcm``, added to ``builder`` as ``name``: an LcmPoller
    on a ``udpm://`` bus, else Drake's LcmSubscriberSystem (Python serializer; pumped by the
    Diagram's LcmInterfaceSystem). Either way its output port 0 is the latest message."""
    url = polled_url(lcm)
    if url is not None:
        return builder.AddNamedSystem(name, LcmPoller(channel=channel, lcm_type=lcm_type, url=url, period=period,
                                                      wait_timeout=wait_timeout))
    from pydrake.systems.lcm import LcmSubscriberSystem

    return builder.AddNamedSystem(name, LcmSubscriberSystem.Make(
        channel=channel, lcm_type=lcm_type, lcm=lcm, use_cpp_serializer=False,
        wait_for_message_on_initialization_timeout=wait_timeout))


class LcmPoller(LeafSystem):
    """The newest message on a channel, taken once per period (``channel``, ``period``).

    .. pydrake_system::

        name: LcmPoller
        output_ports:
        - y0

    ``lcm_type``: a class with ``decode(bytes)`` and a no-argument constructor (an lcm-gen
    Python type, or a wrapper such as StatusMessage or RawLcmMessage). ``url``: the bus's
    ``udpm://`` URL, listened on with an LCM instance of the poller's own."""

    def __init__(self, *, channel: str, lcm_type, url: str, period: float, wait_timeout: float = 0.0):
        super().__init__()
        self._type = lcm_type
        self._channel = channel
        self._newest: bytes | None = None
        self.undecodable = 0
        self.overflowed = 0
        import lcm as lcm_module

        self._lcm = lcm_module.LCM(url)
        self._lcm.subscribe(channel, self._receive).set_queue_capacity(QUEUE_CAPACITY)
        self._wait_timeout = wait_timeout
        self._state = self.DeclareAbstractState(AbstractValue.Make(lcm_type()))
        self.DeclareStateOutputPort("y0", self._state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._poll)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initial_poll)

    def _receive(self, _channel, data) -> None:
        self._newest = data

    def _pump(self, timeout_ms: int = 0) -> int:
        """Every message queued now (after waiting up to ``timeout_ms`` for the first); how many.
        A stop signal that interrupts the wait (lcm raises OSError) ends it: the run stops at
        its next step (uadt_drake.stopping)."""
        handled = 0
        with stopping.interruptible():
            while self._lcm.handle_timeout(timeout_ms) > 0:
                timeout_ms, handled = 0, handled + 1
        return handled

    def _pump_newest(self, timeout_ms: int = 0) -> int:
        """``_pump``, and a full queue dropped (the module's docstring)."""
        handled = self._pump(timeout_ms)
        if handled >= QUEUE_CAPACITY:   # a full queue: its newest is from before a stall
            self._newest = None
            self.overflowed += 1
        return handled

    def handle(self, timeout_ms: int = 0) -> int:
        """For a harness that steps the Diagram itself (as ``DrakeLcm.HandleSubscriptions`` is
        used): takes the messages queued now (waiting up to ``timeout_ms`` for the first) and
        returns how many; the newest is the one the next poll outputs."""
        return self._pump_newest(timeout_ms)

    def _take(self, state) -> EventStatus:
        data, self._newest = self._newest, None
        if data is None:
            return EventStatus.DidNothing()
        try:
            message = self._type.decode(data)
        except Exception:   # (lcm-gen raises ValueError on a wrong fingerprint, struct.error on short data)
            self.undecodable += 1
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._state).set_value(message)
        return EventStatus.Succeeded()

    def _poll(self, context, state):
        self._pump_newest()
        return self._take(state)

    def _initial_poll(self, context, state):
        # What queued while the Diagram was being built is old (and a full queue keeps its
        # oldest messages, dropping the new ones): drop it, then wait for a message sent now.
        deadline = time.monotonic() + self._wait_timeout
        self._pump()
        self._newest = None
        while self._newest is None and time.monotonic() < deadline and not stopping.requested():
            self._pump(max(1, int(1000 * min(0.05, deadline - time.monotonic()))))
        return self._take(state)
