"""--meshcat: the scene, the robot, the forceps and the nominal RCM point are drawn."""
import pytest

from pydrake.geometry import StartMeshcat

from uadt_drake.config import load_scenario
from uadt_drake.session import simulate
from uadt_drake.teleop import build_teleop_diagram


def test_meshcat_shows_robot_forceps_laryngoscope_and_rcm():
    meshcat = StartMeshcat()
    scenario = load_scenario("idle")
    teleop = build_teleop_diagram(scenario, meshcat=meshcat)
    simulate(teleop, 0.05)
    assert meshcat.web_url().startswith("http://")
    assert meshcat.HasPath("rcm/nominal_point")
    for model in ("panda", "forceps_ee", "forceps_jaw", "laryngoscope", "vocal_fold_phantom"):
        assert meshcat.HasPath(f"visualizer/{model}"), model


def test_meshcat_html_saves_the_recording_as_a_standalone_page(tmp_path, capsys):
    from uadt_drake.cli import main

    page = tmp_path / "run.html"
    assert main(["sim", "--scenario", "idle", "--duration", "0.1", "--log", str(tmp_path / "s.npz"),
                 "--meshcat-html", str(page)]) == 0
    assert str(page) in capsys.readouterr().out
    html = page.read_text()
    # StaticHtml: the scene and the recording embedded, nothing loaded from a server.
    assert html.lstrip().startswith("<!DOCTYPE html>") or "<html" in html[:200]
    assert 'id="embedded-json"' in html and "set_animation" in html
    assert "<script src=" not in html and "ws://localhost" not in html
    assert page.stat().st_mode & 0o044 == 0o044  # readable by others


def _msgpack_event(kind, name, value=None):
    """Drake's meshcat websocket message from the page (geometry/meshcat.cc, the websocket's
    message handler: a msgpack map {type, name, value} unpacked as UserInterfaceEvent; type
    "slider" sets a slider's value, "button" counts a click), encoded per the msgpack spec
    (fixmap, fixstr, float 64)."""
    import struct

    def text(s):
        data = s.encode()
        assert len(data) < 32
        return bytes([0xA0 | len(data)]) + data

    items = [("type", kind), ("name", name)] + ([("value", value)] if value is not None else [])
    out = bytes([0x80 | len(items)])
    for key, v in items:
        out += text(key) + (text(v) if isinstance(v, str) else b"\xcb" + struct.pack(">d", v))
    return out


def _websocket(port, origin):
    """An RFC 6455 client connection (handshake with ``origin``); returns the socket."""
    import base64
    import os
    import socket

    sock = socket.create_connection(("localhost", port), timeout=30)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET / HTTP/1.1\r\nHost: localhost:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nOrigin: {origin}\r\n\r\n").encode())
    answer = b""
    while b"\r\n\r\n" not in answer:
        answer += sock.recv(1)
    return sock, answer.split(b"\r\n", 1)[0].decode()


def _send_frame(sock, payload):
    import os
    import struct

    mask = os.urandom(4)
    head = bytes([0x82])    # FIN, binary
    n = len(payload)
    head += bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n)
    sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))


def test_a_foreign_origin_on_meshcats_websocket_changes_nothing_in_the_diagram():
    """Drake's Meshcat answers 101 to any Origin; the interactive Diagram reads nothing from
    it. Slider messages (in range, 1e9, -50, NaN) for the RCM control that Meshcat used to
    carry, and clicks on the camera views, change nothing the twin without them computes, and
    nothing crashes. (A probe slider of the test's own proves Meshcat took them in.)"""
    import math
    import time

    import numpy as np
    from pydrake.geometry import Meshcat
    from pydrake.systems.analysis import Simulator

    from uadt_drake.console.channel import ConsoleChannel

    meshcat = Meshcat()
    scenario = load_scenario("interactive")
    teleop = build_teleop_diagram(scenario, meshcat=meshcat, log=False, console=ConsoleChannel())
    assert meshcat.GetSliderNames() == [] and meshcat.GetButtonNames() == []
    meshcat.AddSlider("probe", min=0, max=10, step=1, value=0)

    def run(attack):
        simulator = Simulator(teleop.diagram)
        simulator.Initialize()
        simulator.AdvanceTo(0.1)
        if attack:
            sock, status = _websocket(meshcat.port(), "http://evil.example")
            assert " 101 " in status + " ", status
            for value in (140.0, 1e9, -50.0, math.nan, 60.0):
                _send_frame(sock, _msgpack_event("slider", "RCM from tip (mm)", value))
            for view in ("Room view", "Exoscope view"):
                _send_frame(sock, _msgpack_event("button", view))
            _send_frame(sock, _msgpack_event("slider", "probe", 7.0))
            deadline = time.monotonic() + 30
            while meshcat.GetSliderValue("probe") != 7.0:
                assert time.monotonic() < deadline, "Meshcat never took the messages in"
                time.sleep(0.01)
            sock.close()
        simulator.AdvanceTo(0.3)
        context = simulator.get_context()
        mapper = teleop.diagram.GetSubsystemByName("rcm_mapper")
        control = teleop.diagram.GetSubsystemByName("rcm_control")
        kinematics = teleop.diagram.GetSubsystemByName("tool_kinematics")
        return (float(control.GetOutputPort("rcm_distance").Eval(control.GetMyContextFromRoot(context))[0]),
                np.array(mapper.GetInputPort("rcm_distance").Eval(mapper.GetMyContextFromRoot(context))),
                kinematics.GetOutputPort("X_WF").Eval(kinematics.GetMyContextFromRoot(context)).GetAsMatrix4())

    quiet, attacked = run(False), run(True)
    assert attacked[0] == quiet[0] == scenario.mapping.rcm_distance
    np.testing.assert_array_equal(attacked[1], quiet[1])
    np.testing.assert_array_equal(attacked[2], quiet[2])
    assert meshcat.GetSliderNames() == ["probe"] and meshcat.GetButtonNames() == []


def test_the_console_scene_is_published_at_the_pages_frame_rate_the_plain_one_at_drakes():
    """The console's page draws at most 1 / FRAME_PERIOD frames a second: the scene is published
    at that rate (a recording's frame rate is the visualizer's publish rate), the plain Meshcat
    scene of ``sim --meshcat`` at Drake's default."""
    from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams

    from uadt_drake.console.channel import ConsoleChannel
    from uadt_drake.console.console_display import FRAME_PERIOD

    meshcat = Meshcat()
    rates = {}
    for name, console in (("interactive", ConsoleChannel()), ("default", None)):
        teleop = build_teleop_diagram(load_scenario(name), meshcat=meshcat, log=False, console=console)
        visualizer, = [s for s in teleop.diagram.GetSystems() if isinstance(s, MeshcatVisualizer)]
        visualizer.StartRecording()
        rates[name] = visualizer.get_mutable_recording().frames_per_second()
    assert rates["interactive"] == pytest.approx(1 / FRAME_PERIOD)
    assert rates["default"] == pytest.approx(1 / MeshcatVisualizerParams().publish_period)
    assert rates["interactive"] < rates["default"]
