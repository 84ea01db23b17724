"""The browser console's web server: the page, and the input and read-out channel.

Drake's Meshcat serves the 3D scene and its controls over its own websocket; the console
page shows that scene with Drake's viewer (``meshcat.js``, served from pydrake's install)
and adds what Meshcat's page cannot carry. Meshcat reports a key only as a button click
on key-down (no release, and the browser repeats only the last key held), and a gamepad
only when it changes (so a closed tab would leave a held button held). A surgeon's
controls are *hold to move*: the page therefore posts what is held, on every change and
at least every ``POST_PERIOD_MS``, and the Diagram treats a silent page as released.

Routes: ``GET /`` the page; ``GET /config`` the Meshcat port and the key bindings;
``POST /input`` what is held (see ``parse_console_input``), answered with the read-outs;
``GET /state`` the read-outs (for scripts and tests).
"""

from __future__ import annotations

import json
import multiprocessing
import signal
import socket
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

from uadt_drake.console.channel import ConsoleChannel
from uadt_drake.console.protocol import ACTION_HELP, GAMEPAD_HELP, KEY_BINDINGS, ConsoleBusyError, ConsoleInputError

POST_PERIOD_MS = 50
MAX_POST_BYTES = 4096
START_TIMEOUT = 60.0
_STATIC = {"/": ("console.html", "text/html; charset=utf-8"),
           "/console.js": ("console.js", "text/javascript; charset=utf-8"),
           "/console.css": ("console.css", "text/css; charset=utf-8")}


class ConsoleStartError(RuntimeError):
    """The console (its web server or Meshcat) could not listen where it was asked to."""


ANY_ADDRESS = ("0.0.0.0", "")
"""Host values that listen on every interface."""


def display_host(host: str) -> str:
    """The host to put in a URL for a server listening on ``host``: ``localhost`` for the
    loopback, this machine's name for every interface, else ``host`` itself."""
    if host in ("127.0.0.1", "::1", "localhost"):
        return "localhost"
    if host in ANY_ADDRESS:
        return socket.gethostname()
    return host


def check_host(host: str) -> None:
    """Raises ConsoleStartError unless a server can listen on ``host`` (resolvable, and one
    of this machine's addresses), in a fraction of a second; Meshcat itself takes minutes
    to give up on a name that does not resolve."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            probe.bind((host, 0))
    except (OSError, UnicodeError) as exc:
        raise ConsoleStartError(f"cannot listen on {host!r}: {getattr(exc, 'strerror', None) or exc}") from exc


class ConsoleServer:
    """Serves the console on ``host:port`` (port 0: any free port) from a process of its own
    (see channel.py for why), sharing ``channel`` with the simulation."""

    def __init__(self, channel: ConsoleChannel, *, meshcat_port: int, meshcat_js: str,
                 host: str = "localhost", port: int = 0):
        self.channel = channel
        config = {"meshcat_port": meshcat_port, "post_period_ms": POST_PERIOD_MS,
                  "keys": [{"code": code, "action": action, "help": ACTION_HELP[action]}
                           for code, action in KEY_BINDINGS.items()],
                  "gamepad": GAMEPAD_HELP}
        ctx = multiprocessing.get_context("spawn")
        self._ready, child_end = ctx.Pipe(duplex=False)
        self._process = ctx.Process(target=_serve, name="uadt-console-server", daemon=True,
                                    args=(channel, json.dumps(config).encode(), meshcat_js, host, port, child_end))
        self._address = None

    @property
    def port(self) -> int:
        return self._address[1]

    @property
    def url(self) -> str:
        host, port = self._address
        return f"http://{display_host(host)}:{port}/"

    def start(self) -> "ConsoleServer":
        self._process.start()
        if not self._ready.poll(START_TIMEOUT):
            self.close()
            raise ConsoleStartError(f"the console's web server did not start within {START_TIMEOUT:g} s")
        answer = self._ready.recv()
        if isinstance(answer, str):
            self.close()
            raise ConsoleStartError(f"the console's web server could not listen on {answer}")
        self._address = answer
        return self

    def close(self) -> None:
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(5)
            if self._process.is_alive():
                self._process.kill()
                self._process.join()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()


def _serve(channel: ConsoleChannel, config: bytes, meshcat_js: str, host: str, port: int, ready) -> None:
    """The server process: Ctrl-C is the simulation's to handle; it ends this process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        files = {path: (resources.files("uadt_drake.console").joinpath("static", name).read_bytes(), kind)
                 for path, (name, kind) in _STATIC.items()}
        with open(meshcat_js, "rb") as f:
            files["/meshcat.js"] = (f.read(), "text/javascript; charset=utf-8")
        files["/config"] = (config, "application/json")
        httpd = ThreadingHTTPServer((host, port), _make_handler(channel, files))
    except OSError as exc:
        ready.send(f"{host}:{port}: {exc}")
        return
    httpd.daemon_threads = True
    ready.send(httpd.server_address[:2])
    httpd.serve_forever()


def readouts(channel: ConsoleChannel) -> dict:
    """The Diagram's read-outs and, from the page's last post, each pedal and the keys."""
    value, age, rejected = channel.latest()
    left, right = value.pedals()
    return {**channel.status(), "input_age_s": age if age != float("inf") else None,
            "pedal_left": left, "pedal_right": right, "keys": sorted(value.keys), "rejected_posts": rejected}


def _make_handler(channel: ConsoleChannel, files: dict):
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_request(self, code="-", size="-"):  # the console's polling would flood the terminal
            pass

        def _send(self, code: int, body: bytes, kind: str) -> None:
            self.send_response(code)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def _json(self, code: int, value) -> None:
            self._send(code, json.dumps(value).encode(), "application/json")

        def do_GET(self):
            path = self.path.split("?", 1)[0]
            if path == "/state":
                self._json(HTTPStatus.OK, readouts(channel))
            elif path in files:
                self._send(HTTPStatus.OK, *files[path])
            else:
                self._json(HTTPStatus.NOT_FOUND, {"error": f"no such page: {path}"})

        def do_POST(self):
            if self.path != "/input":
                self._json(HTTPStatus.NOT_FOUND, {"error": f"no such endpoint: {self.path}"})
                return
            try:
                length = int(self.headers.get("Content-Length", ""))
            except ValueError:
                length = -1
            if not 0 <= length <= MAX_POST_BYTES:
                self.close_connection = True
                self._json(HTTPStatus.BAD_REQUEST, {"error": f"console input needs a Content-Length of at most "
                                                             f"{MAX_POST_BYTES} bytes"})
                return
            body = self.rfile.read(length)
            try:
                payload = json.loads(body)
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                channel.reject()
                self._json(HTTPStatus.BAD_REQUEST, {"error": f"console input is not JSON ({exc})"})
                return
            try:
                channel.submit(payload)
            except ConsoleInputError as exc:
                self._json(HTTPStatus.BAD_REQUEST, {"error": str(exc)})
                return
            except ConsoleBusyError as exc:
                self._json(HTTPStatus.CONFLICT, {"error": str(exc)})
                return
            self._json(HTTPStatus.OK, readouts(channel))

    return Handler
