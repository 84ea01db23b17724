"""The console refuses other origins, in the real browser: Debian's Chromium (headless,
through Playwright) opens a page served from another origin that tries what a hostile page
would (a ``no-cors`` post, a JSON post, with and without the run's token), and the console's
own page from its printed URL. Read-backs come from the channel the server shares."""

import http.server
import json
import threading

import pytest
from pydrake.common import FindResourceOrThrow

from uadt_drake.validation.browser import headless_chromium
from uadt_drake.console.channel import ConsoleChannel
from uadt_drake.console.server import ConsoleServer

DEADLINE_MS = 60_000

ATTACK = """
async (target) => {
  const held = JSON.stringify({page: "attacker", keys: ["KeyZ", "KeyX", "ArrowRight"], hold: true, gamepad: null});
  const outcome = {};
  const attempt = async (name, url, options) => {
    try { const r = await fetch(url, {method: "POST", body: held, ...options}); outcome[name] = r.type + " " + r.status; }
    catch (e) { outcome[name] = "blocked"; }
  };
  for (const [label, url] of [["with token", target.withToken], ["without token", target.withoutToken]]) {
    await attempt(`no-cors ${label}`, url, {mode: "no-cors"});
    await attempt(`no-cors form ${label}`, url, {mode: "no-cors", headers: {"Content-Type": "application/x-www-form-urlencoded"}});
    await attempt(`json ${label}`, url, {headers: {"Content-Type": "application/json"}});
  }
  return outcome;
}
"""


class _ForeignSite(http.server.BaseHTTPRequestHandler):
    def do_GET(self):
        body = b"<html><body>another site</body></html>"
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def console():
    channel = ConsoleChannel()
    with ConsoleServer(channel, meshcat_port=7999, meshcat_js=FindResourceOrThrow("drake/geometry/meshcat.js")) as server:
        yield server, channel


@pytest.fixture(scope="module")
def foreign_site():
    site = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _ForeignSite)
    thread = threading.Thread(target=site.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{site.server_address[1]}/"
    site.shutdown()
    site.server_close()


@pytest.fixture(scope="module")
def browser():
    with headless_chromium() as b:
        yield b


def test_a_page_from_another_origin_cannot_drive_the_console_even_knowing_the_token(console, foreign_site, browser):
    server, channel = console
    page = browser.new_page()
    page.set_default_timeout(DEADLINE_MS)   # not Playwright's 30 s: a loaded host
    page.goto(foreign_site)
    base = server.url.rsplit("/", 2)[0] + "/"
    outcome = page.evaluate(ATTACK, {"withToken": server.url + "input", "withoutToken": base + "input"})
    # The JSON posts are stopped by the browser at the preflight (the server grants none); the
    # no-cors ones reach the server as text/plain or a form, and are refused (their answer is
    # opaque to the page). All were awaited, so the channel has seen whatever got through.
    assert outcome["json with token"] == "blocked" and outcome["json without token"] == "blocked", outcome
    assert all(outcome[k] == "opaque 0" for k in outcome if k.startswith("no-cors")), outcome
    value, age, rejected = channel.latest()
    assert not value.hold and value.keys == frozenset() and age == float("inf"), (value, age)
    assert rejected == 0          # refused for where they came from: never counted as the page's input
    page.close()


def test_the_consoles_own_page_from_the_printed_url_drives_it(console, browser):
    server, channel = console
    page = browser.new_page(viewport={"width": 900, "height": 650})
    page.set_default_timeout(DEADLINE_MS)   # not Playwright's 30 s: a loaded host
    page.goto(server.url + "?fps=5")
    page.wait_for_selector("#connection.good", timeout=DEADLINE_MS)
    box = page.locator("#hold").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    page.wait_for_selector("#pedal-left.on", timeout=DEADLINE_MS)
    assert channel.latest()[0].hold
    page.mouse.up()
    page.wait_for_selector("#pedal-left:not(.on)", timeout=DEADLINE_MS)
    assert not channel.latest()[0].hold
    page.close()


def test_the_console_page_without_the_token_says_where_to_find_it(console, browser):
    server, _ = console
    page = browser.new_page()
    page.set_default_timeout(DEADLINE_MS)   # not Playwright's 30 s: a loaded host
    response = page.goto(server.url.rsplit("/", 2)[0] + "/")
    assert response.status == 403 and "token" in json.loads(page.inner_text("body"))["error"]
    page.close()
