"""LcmPoller (uadt_drake/drivers/lcm_polling.py): the newest message, taken once per tick, and no
Simulator step of its own, on a real UDP multicast bus (a private port, loopback only); on an
in-process bus ``add_subscriber`` keeps Drake's LcmSubscriberSystem."""

import secrets
import time
import uuid

import lcm
from drake import lcmt_panda_status
from pydrake.lcm import DrakeLcm, DrakeLcmParams
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.lcm import ApplyLcmBusConfig

from uadt_drake.drivers.lcm_polling import QUEUE_CAPACITY, LcmPoller, add_subscriber
from uadt_drake.drivers.panda_lcm import StatusMessage

PERIOD = 0.001


def status(utime):
    message = lcmt_panda_status()
    message.utime = utime
    return message.encode()


def build(url):
    """A Diagram as ``run`` builds its bus (ApplyLcmBusConfig adds LcmInterfaceSystem) with a poller
    on it; a monitor counts the Simulator's steps."""
    builder = DiagramBuilder()
    buses = ApplyLcmBusConfig({"default": DrakeLcmParams(lcm_url=url)}, builder)
    channel = f"POLL_{uuid.uuid4().hex[:8]}"
    poller = add_subscriber(builder, "status", channel=channel, lcm_type=StatusMessage,
                            lcm=buses.Find("test", "default"), period=PERIOD)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    steps = []
    simulator.set_monitor(lambda context: steps.append(context.get_time()) or EventStatus.Succeeded())
    context = poller.GetMyContextFromRoot(simulator.get_context())
    return simulator, poller, context, channel, steps


def test_udpm_one_step_per_tick_and_the_newest_message():
    url = f"udpm://239.255.76.67:{7300 + secrets.randbelow(300)}?ttl=0"
    simulator, poller, context, channel, steps = build(url)
    sender = DrakeLcm(url)
    simulator.Initialize()
    ticks, seen = 0, []
    for k in range(1, 301):   # a status sent every tick, as the driver sends it
        sender.Publish(channel, status(k))
        ticks += 1
        simulator.AdvanceTo(ticks * PERIOD)
        seen.append(poller.get_output_port().Eval(context).message.utime)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:   # the last ones still on their way (bounded wait)
        if seen[-1] == 300:
            break
        sender.Publish(channel, status(300))   # UDP may drop one on a loaded host: the driver sends again
        ticks += 1
        simulator.AdvanceTo(ticks * PERIOD)
        seen.append(poller.get_output_port().Eval(context).message.utime)
    assert seen[-1] == 300
    assert all(b >= a for a, b in zip(seen, seen[1:]))   # never an older message after a newer one
    # One Simulator step per tick: LcmInterfaceSystem never held time for the poller's messages
    # (with LcmSubscriberSystem every message costs a second step at the same time).
    assert len(steps) == len(set(steps)) == ticks + 1   # (+1: the monitor after Initialize)


def test_udpm_undecodable_dropped_and_counted():
    url = f"udpm://239.255.76.67:{7600 + secrets.randbelow(300)}?ttl=0"
    simulator, poller, context, channel, steps = build(url)
    assert isinstance(poller, LcmPoller)
    sender = DrakeLcm(url)
    simulator.Initialize()
    sender.Publish(channel, b"not a status")
    sender.Publish(channel, b"\x00" * 3)
    sender.Publish(channel, status(7))
    deadline, k = time.monotonic() + 10.0, 0
    while time.monotonic() < deadline:   # until the last one is in (bounded wait)
        k += 1
        simulator.AdvanceTo(k * PERIOD)
        if poller.get_output_port().Eval(context).message.utime == 7:
            break
    assert poller.get_output_port().Eval(context).message.utime == 7
    assert poller.undecodable <= 2   # (the two bad ones, when a tick's newest was one of them)


def _unread_datagrams(port):
    """Bytes waiting in the UDP sockets bound to ``port`` (Linux: /proc/net/udp's rx_queue):
    0 once every LCM instance's receive thread has read every datagram sent to it."""
    with open("/proc/net/udp") as table:
        rows = [line.split() for line in table.readlines()[1:]]
    return sum(int(row[4].split(":")[1], 16) for row in rows if int(row[1].split(":")[1], 16) == port)


def test_udpm_a_queue_filled_in_a_stall_is_dropped_not_read_as_new():
    """A stall longer than LCM's queue: LCM keeps the oldest QUEUE_CAPACITY messages and drops
    the rest, so the newest one in the queue is from the stall's start. The poll drops them all
    (it would have read utime 30 of 100 as new) and takes the message that comes next."""
    port = 7000 + secrets.randbelow(300)
    url = f"udpm://239.255.76.67:{port}?ttl=0"
    simulator, poller, context, channel, steps = build(url)
    listener = lcm.LCM(url)   # on the bus like the poller: when it has all, they have come
    heard = []
    listener.subscribe(channel, lambda _c, data: heard.append(data)).set_queue_capacity(0)   # (0: no bound)
    sender = DrakeLcm(url)
    simulator.Initialize()
    count = 3 * QUEUE_CAPACITY
    for k in range(1, count + 1):   # the stall: sent while the Diagram does not poll
        sender.Publish(channel, status(k))
    deadline = time.monotonic() + 10.0
    while len(heard) < count and time.monotonic() < deadline:
        listener.handle_timeout(20)
    assert len(heard) == count, "loopback lost a datagram; the queue's fill is unknown"
    # The poller's receive thread (LCM's own) may still be reading them from its socket.
    while _unread_datagrams(port) and time.monotonic() < deadline:
        listener.handle_timeout(1)
    assert _unread_datagrams(port) == 0
    simulator.AdvanceTo(PERIOD)
    assert poller.overflowed == 1
    assert poller.get_output_port().Eval(context).message.utime == 0   # nothing from the stall
    ticks, deadline = 1, time.monotonic() + 10.0
    while poller.get_output_port().Eval(context).message.utime == 0 and time.monotonic() < deadline:
        sender.Publish(channel, status(1000))   # the stream goes on (bounded wait)
        ticks += 1
        simulator.AdvanceTo(ticks * PERIOD)
        assert poller.get_output_port().Eval(context).message.utime in (0, 1000)
    assert poller.get_output_port().Eval(context).message.utime == 1000


def test_udpm_a_queue_not_full_gives_its_newest():
    url = f"udpm://239.255.76.67:{7000 + secrets.randbelow(300)}?ttl=0"
    simulator, poller, context, channel, steps = build(url)
    listener = lcm.LCM(url)
    heard = []
    listener.subscribe(channel, lambda _c, data: heard.append(data)).set_queue_capacity(0)
    sender = DrakeLcm(url)
    simulator.Initialize()
    count = QUEUE_CAPACITY - 5
    for k in range(1, count + 1):
        sender.Publish(channel, status(k))
    deadline = time.monotonic() + 10.0
    while len(heard) < count and time.monotonic() < deadline:
        listener.handle_timeout(20)
    ticks = 0
    while poller.get_output_port().Eval(context).message.utime != count and time.monotonic() < deadline:
        ticks += 1   # (the poller's receive thread may still be on its way: bounded wait)
        simulator.AdvanceTo(ticks * PERIOD)
    assert poller.get_output_port().Eval(context).message.utime == count
    assert poller.overflowed == 0


def test_memq_keeps_drakes_subscriber():
    simulator, subscriber, context, channel, steps = build("memq://")
    assert type(subscriber).__name__ == "LcmSubscriberSystem"


def test_a_stop_signal_that_interrupts_the_wait_ends_it_and_is_no_error():
    """A stop signal while the poller waits on its bus (lcm's select, interrupted: OSError
    'lcm_handle_timeout() returned -1') ends the wait with what came so far, once the command
    is running (uadt_drake.stopping: the run then stops at its next step and writes its log).
    CI's run stopped by SIGHUP in the poller's wait at initialization ended with "it
    interrupted OSError" and no log. The signal comes from a second thread, as in
    tests/test_signals.py."""
    import signal
    import threading

    from uadt_drake import stopping

    url = f"udpm://239.255.76.67:{7400 + secrets.randbelow(200)}?ttl=0"
    poller = LcmPoller(channel=f"POLL_{uuid.uuid4().hex[:8]}", lcm_type=StatusMessage, url=url, period=PERIOD)
    main = threading.main_thread().ident
    previous = signal.getsignal(signal.SIGHUP)
    stopping.install()
    try:
        stopping.begin_run()
        sender = threading.Timer(0.2, lambda: signal.pthread_kill(main, signal.SIGHUP))
        sender.start()
        start = time.monotonic()
        handled = poller.handle(timeout_ms=20_000)   # nothing is published: only the signal ends it
        waited = time.monotonic() - start
        sender.join()
        assert handled == 0 and stopping.requested() and waited < 10.0
    finally:
        stopping.finish(program=False)
        signal.signal(signal.SIGHUP, previous)
