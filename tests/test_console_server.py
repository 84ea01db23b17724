"""The console's web server, in its own process, over HTTP on loopback."""

import http.client
import json

import pytest
from pydrake.common import FindResourceOrThrow

from uadt_drake.console.channel import ConsoleChannel
from uadt_drake.console.server import MAX_POST_BYTES, ConsoleServer, ConsoleStartError


@pytest.fixture(scope="module")
def served():
    channel = ConsoleChannel()
    channel.update_status(gate="idle", t=0.25)
    with ConsoleServer(channel, meshcat_port=7123, meshcat_js=FindResourceOrThrow("drake/geometry/meshcat.js")) as server:
        yield server, channel


def request(server, method, path, body=None, headers=None):
    host, port = server.url.split("//")[1].rstrip("/").split(":")
    connection = http.client.HTTPConnection(host, int(port), timeout=10)
    connection.request(method, path, body=body, headers=headers or {})
    response = connection.getresponse()
    data = response.read()
    connection.close()
    return response.status, response.getheader("Content-Type"), data


def test_the_page_its_scripts_and_drakes_viewer_are_served(served):
    server, _ = served
    status, kind, page = request(server, "GET", "/")
    assert status == 200 and kind.startswith("text/html")
    assert b"Hold to enable" in page and b"meshcat.js" in page and b"console.js" in page
    status, kind, script = request(server, "GET", "/meshcat.js")
    assert status == 200 and b"MeshCat" in script
    with open(FindResourceOrThrow("drake/geometry/meshcat.js"), "rb") as f:
        assert script == f.read()
    assert request(server, "GET", "/console.js")[0] == 200
    assert request(server, "GET", "/nothing")[0] == 404


def test_config_names_meshcats_port_and_every_key(served):
    server, _ = served
    config = json.loads(request(server, "GET", "/config")[2])
    assert config["meshcat_port"] == 7123
    codes = {k["code"]: k["help"] for k in config["keys"]}
    assert codes["ArrowRight"] == "tip right" and codes["KeyZ"] == "left pedal"


def test_a_post_reaches_the_channel_and_is_answered_with_the_read_outs(served):
    server, channel = served
    body = json.dumps({"seq": 1, "keys": ["KeyZ", "KeyX", "ArrowUp"], "hold": False, "gamepad": None})
    status, _, answer = request(server, "POST", "/input", body, {"Content-Type": "application/json"})
    assert status == 200
    readouts = json.loads(answer)
    assert readouts["gate"] == "idle" and readouts["t"] == 0.25
    assert readouts["pedal_left"] and readouts["pedal_right"] and readouts["keys"] == ["ArrowUp", "KeyX", "KeyZ"]
    value, age, _ = channel.latest()
    assert value.keys == {"KeyZ", "KeyX", "ArrowUp"} and age < 10
    assert json.loads(request(server, "GET", "/state")[2])["keys"] == ["ArrowUp", "KeyX", "KeyZ"]


@pytest.mark.parametrize("body, message", [
    (b"{not json", "not JSON"),
    (b'{"keys": ["ArrowUp"], "hold": "yes"}', "'hold'"),
    (b"\xff\xfe", "not JSON"),
])
def test_a_bad_post_is_refused_with_its_reason_and_moves_nothing(served, body, message):
    server, channel = served
    request(server, "POST", "/input", json.dumps({"keys": [], "hold": False}))
    before, _, rejected = channel.latest()
    status, _, answer = request(server, "POST", "/input", body)
    assert status == 400 and message in json.loads(answer)["error"]
    after, _, rejected_after = channel.latest()
    assert after == before and not after.hold and rejected_after == rejected + 1


def test_a_second_page_is_refused_while_the_first_is_in_control():
    channel = ConsoleChannel()
    with ConsoleServer(channel, meshcat_port=7000, meshcat_js=FindResourceOrThrow("drake/geometry/meshcat.js")) as server:
        request(server, "POST", "/input", json.dumps({"page": "a", "keys": [], "hold": True}))
        status, _, answer = request(server, "POST", "/input", json.dumps({"page": "b", "keys": [], "hold": False}))
        assert status == 409 and "another console page" in json.loads(answer)["error"]
        assert channel.latest()[0].hold


def test_an_oversized_post_is_refused_unread(served):
    server, _ = served
    status, _, answer = request(server, "POST", "/input", b"x" * (MAX_POST_BYTES + 1))
    assert status == 400 and "Content-Length" in json.loads(answer)["error"]


def test_a_taken_port_is_reported():
    channel = ConsoleChannel()
    js = FindResourceOrThrow("drake/geometry/meshcat.js")
    with ConsoleServer(channel, meshcat_port=7000, meshcat_js=js) as first:
        port = int(first.url.rstrip("/").rsplit(":", 1)[1])
        with pytest.raises(ConsoleStartError, match="could not listen on"):
            ConsoleServer(channel, meshcat_port=7000, meshcat_js=js, port=port).start()
