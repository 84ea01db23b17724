"""The serial foot-pedal driver, through a real pty pair playing the Arduino Nano.

The reader opens the pty's slave as a serial port; the test writes the Nano's bytes on the
master. No result is decided by sleeping: every check waits for a condition with a bounded
polling loop, and staleness is judged at an explicit ``now`` or with a small stale_after.
"""

import math
import os
import socket
import time
import tty

import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from uadt_drake.config import SerialPedals
from uadt_drake.drivers.pedal_serial import PedalSerialReader, PedalState, SerialPedalSource, check

TIMEOUT = 3.0  # generous for a loaded 2-core machine; a passing wait returns in milliseconds


def wait_until(predicate, timeout=TIMEOUT, interval=0.002, what="condition"):
    """Polls predicate until it is truthy (returns its value) or fails the test after timeout s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


class FakeNano:
    """The Arduino's side of a pty pair: write bytes on the master, the reader opens the slave."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)                # no echo / line editing before pyserial configures it
        os.set_blocking(self.master, False)  # a full buffer fails the test instead of hanging it
        self.path = os.ttyname(self.slave)

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def unplug(self) -> None:
        """Closes both ends: the reader sees a hang-up and the device node disappears."""
        for fd in (self.master, self.slave):
            if fd is not None:
                os.close(fd)
        self.master = self.slave = None


@pytest.fixture
def nano():
    device = FakeNano()
    yield device
    device.unplug()


@pytest.fixture
def make_reader(nano):
    """make_reader(port, **config) -> a started reader (closed at teardown). Defaults for tests:
    no reset grace, no staleness unless asked for, fast reconnects. (It depends on ``nano`` so
    that readers are closed before the pty goes away: a retrying reader must not open a pty
    that another process was given the freed number of.)"""
    readers = []

    def make(port, **overrides):
        fields = dict(port=port, reset_grace=0.0, stale_after=60.0, reconnect_initial=0.01, reconnect_max=0.05)
        fields.update(overrides)
        reader = PedalSerialReader(SerialPedals(**fields))
        readers.append(reader)
        return reader

    yield make
    for reader in readers:
        reader.close()


def connected_reader(make_reader, nano, **overrides):
    reader = make_reader(nano.path, **overrides)
    wait_until(lambda: reader.state().connected, what="the reader to open the pty")
    return reader


def test_one_presses_zero_releases(make_reader, nano):
    reader = connected_reader(make_reader, nano)
    state = reader.state()
    assert isinstance(state, PedalState)
    assert (state.pressed, state.connected, state.age, state.malformed) == (False, True, math.inf, 0)

    nano.write(b"1\n")
    wait_until(lambda: reader.state().pressed, what="pressed after '1'")
    nano.write(b"0\n")
    wait_until(lambda: not reader.state().pressed, what="released after '0'")
    state = reader.state()
    assert state.connected and state.age < 60.0 and state.malformed == 0


def test_line_split_across_writes_and_crlf(make_reader, nano):
    reader = connected_reader(make_reader, nano)
    nano.write(b"1")
    nano.write(b"\n")
    wait_until(lambda: reader.state().pressed, what="a line split across two writes")
    nano.write(b"0\r\n")
    wait_until(lambda: not reader.state().pressed, what="'0\\r\\n' to release")
    nano.write(b"1\r\n")
    wait_until(lambda: reader.state().pressed, what="'1\\r\\n' to press")
    assert reader.state().malformed == 0


def test_garbage_is_ignored_counted_and_keeps_the_last_valid_state(make_reader, nano):
    reader = connected_reader(make_reader, nano)
    nano.write(b"1\n")
    wait_until(lambda: reader.state().pressed, what="pressed")

    # Six malformed lines: a wrong digit, a doubled one, binary noise, trailing junk, an empty
    # line, a leading space.
    nano.write(b"2\n11\n\x00\xff\x80\n1x\n\n 1\n")
    wait_until(lambda: reader.state().malformed >= 6, what="six malformed lines counted")
    assert reader.state().malformed == 6
    assert reader.state().pressed
    assert reader.state().lines == 7      # every complete line counts, valid or not

    # A partial line completed by the next write is one line: "10" is malformed.
    nano.write(b"1")
    nano.write(b"0\n")
    wait_until(lambda: reader.state().malformed >= 7, what="'1' + '0\\n' counted as one malformed line")
    assert reader.state().pressed

    nano.write(b"0\n")
    wait_until(lambda: not reader.state().pressed, what="released")
    nano.write(b"x1\n\x01\x02\x03\n" + b"1" * 100 + b"\n")  # an over-long line counts once
    wait_until(lambda: reader.state().malformed >= 10, what="three more malformed lines")
    state = reader.state()
    assert state.malformed == 10 and not state.pressed and state.connected
    assert state.lines == 12              # the over-long line counts once, as it is malformed once


def test_bootloader_garbage_right_after_open_does_not_press(make_reader, nano):
    grace = 0.8
    before_open = time.monotonic()  # a lower bound of the reader's open time
    reader = connected_reader(make_reader, nano, reset_grace=grace)
    # Bootloader noise with valid-looking lines in it, ending inside a line.
    noise = b"\x00\xf8\x1b1\n1\n\xff\xfe\n1\n1"
    nano.write(noise)
    wait_until(lambda: reader.state().discarded >= len(noise), what="the noise to be read and discarded")
    assert time.monotonic() - before_open < grace, "machine too slow for this test's reset grace"
    state = reader.state()
    assert not state.pressed and state.age == math.inf and state.malformed == 0
    assert state.lines == 0               # lines in the grace are not taken in

    # After the grace the line begun in it ("1" + "\n") is dropped whole, then lines count.
    def press():
        nano.write(b"1\n")
        return reader.state().pressed
    wait_until(press, what="pressed once the reset grace is over")
    assert time.monotonic() - before_open >= grace
    assert reader.state().malformed == 0


def test_silence_releases_at_an_explicit_now(make_reader, nano):
    reader = connected_reader(make_reader, nano, stale_after=0.1)
    nano.write(b"1\n")
    wait_until(lambda: reader.state().age < math.inf, what="a valid line")
    now = time.monotonic()
    t_line = now - reader.state(now).age
    assert reader.state(now=t_line + 0.05).pressed
    assert reader.state(now=t_line + 0.1 - 1e-6).pressed          # (exactly 0.1 is at the mercy of rounding)
    late = reader.state(now=t_line + 0.1 + 1e-3)
    assert not late.pressed and late.connected and late.age > 0.1


def test_silence_releases_in_real_time(make_reader, nano):
    reader = connected_reader(make_reader, nano, stale_after=0.05)

    def press():
        nano.write(b"1\n")
        return reader.state().pressed
    wait_until(press, what="pressed while '1' keeps coming")
    # The last line was "1"; the Nano goes silent.
    wait_until(lambda: not reader.state().pressed, what="released by silence")
    state = reader.state()
    assert state.connected and state.age > 0.05


def test_unplug_releases_and_retries(make_reader, nano, tmp_path):
    # Through a link, removed with the device, so the retries cannot find another process's
    # pty at the freed /dev/pts number.
    link = tmp_path / "ttyPEDALS"
    os.symlink(nano.path, link)
    reader = make_reader(str(link))
    wait_until(lambda: reader.state().connected, what="the reader to open the pty")
    nano.write(b"1\n")
    wait_until(lambda: reader.state().pressed, what="pressed")
    nano.unplug()
    link.unlink()
    wait_until(lambda: not reader.state().connected, what="the hang-up to be seen")
    assert not reader.state().pressed
    wait_until(lambda: reader.state().reconnects >= 2, what="re-open attempts")
    state = reader.state()
    assert not state.connected and not state.pressed
    assert reader.last_error


def test_reconnects_when_the_port_appears(make_reader, tmp_path):
    link = tmp_path / "ttyPEDALS"
    reader = make_reader(str(link))
    wait_until(lambda: reader.state().reconnects >= 2, what="retries of a missing port")
    assert not reader.state().connected and not reader.state().pressed
    assert "No such file" in reader.last_error

    device = FakeNano()
    try:
        os.symlink(device.path, link)
        wait_until(lambda: reader.state().connected, what="the reader to open the new port")
        device.write(b"1\n")
        wait_until(lambda: reader.state().pressed, what="pressed on the new port")
        assert reader.state().reconnects >= 2
    finally:
        reader.close()
        device.unplug()


def test_close_stops_the_thread_and_releases(make_reader, nano):
    reader = connected_reader(make_reader, nano)
    nano.write(b"1\n")
    wait_until(lambda: reader.state().pressed, what="pressed")
    reader.close()
    state = reader.state()
    assert not state.connected and not state.pressed
    assert not reader._thread.is_alive()


def test_url_port_over_a_socket(make_reader):
    with socket.create_server(("127.0.0.1", 0)) as server:
        server.settimeout(TIMEOUT)
        reader = make_reader(f"socket://127.0.0.1:{server.getsockname()[1]}")
        connection, _ = server.accept()
        with connection:
            wait_until(lambda: reader.state().connected, what="connected over socket://")
            connection.sendall(b"1\n")
            wait_until(lambda: reader.state().pressed, what="pressed over socket://")
        wait_until(lambda: not reader.state().connected, what="the closed socket to be seen")
        assert not reader.state().pressed


def _simulated_source(reader):
    builder = DiagramBuilder()
    source = builder.AddNamedSystem("pedal_source", SerialPedalSource(reader, period=0.001))
    builder.ExportOutput(source.GetOutputPort("pedal"), "pedal")
    builder.ExportOutput(source.GetOutputPort("pedal_status"), "pedal_status")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    context = simulator.get_context()

    def step():
        simulator.AdvanceTo(context.get_time() + 0.005)
        return (diagram.GetOutputPort("pedal").Eval(context)[0],
                diagram.GetOutputPort("pedal_status").Eval(context))
    return step


def test_source_in_a_diagram_follows_the_pedals(make_reader, nano):
    reader = connected_reader(make_reader, nano)
    step = _simulated_source(reader)
    pedal, status = step()
    assert pedal == 0.0 and status[0] == math.inf and status[1] == 0.0

    nano.write(b"1\n")
    wait_until(lambda: step()[0] == 1.0, what="pedal port 1 after '1'")
    nano.write(b"0\n")
    wait_until(lambda: step()[0] == 0.0, what="pedal port 0 after '0'")
    nano.write(b"junk\n")
    wait_until(lambda: step()[1][1] == 1.0, what="the malformed count on pedal_status")
    pedal, status = step()
    assert pedal == 0.0 and status[0] < 60.0


def test_source_releases_on_silence(make_reader, nano):
    reader = connected_reader(make_reader, nano, stale_after=0.05)
    step = _simulated_source(reader)

    def press():
        nano.write(b"1\n")
        return step()[0] == 1.0
    wait_until(press, what="pedal port 1")
    wait_until(lambda: step()[0] == 0.0, what="pedal port 0 once the Nano is silent")


def test_source_alone_with_eval_unique_periodic_discrete_update(nano):
    source = SerialPedalSource(SerialPedals(port=nano.path, reset_grace=0.0, stale_after=60.0), period=0.01)
    try:
        context = source.CreateDefaultContext()
        pedal = source.GetOutputPort("pedal")
        assert pedal.Eval(context)[0] == 0.0
        wait_until(lambda: source.reader.state().connected, what="connected")

        def poll():
            context.SetDiscreteState(source.EvalUniquePeriodicDiscreteUpdate(context))
            return pedal.Eval(context)[0]
        nano.write(b"1\n")
        wait_until(lambda: poll() == 1.0, what="pedal 1")
        nano.write(b"0\n")
        wait_until(lambda: poll() == 0.0, what="pedal 0")
    finally:
        source.close()
    assert not source.reader.state().connected


def test_check_reports_missing_and_found(tmp_path, nano):
    missing = str(tmp_path / "ttyUSB9")
    assert check(SerialPedals(port=missing)) == (False, f"pedals: {missing} missing (No such file or directory)")
    assert check(SerialPedals(port=nano.path)) == (True, f"pedals: {nano.path} found")


def test_config_loads_from_yaml():
    config = yaml_load_typed(schema=SerialPedals, data="port: /dev/ttyACM0\nstale_after: 0.2\n")
    assert config == SerialPedals(port="/dev/ttyACM0", stale_after=0.2)
    assert SerialPedals() == SerialPedals(port="/dev/ttyUSB0", baudrate=115200, stale_after=0.1, reset_grace=1.5,
                                          reconnect_initial=0.1, reconnect_max=2.0)
