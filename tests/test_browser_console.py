"""The browser console end to end: `uadt-drake sim --interactive` in its own process, and
Debian's Chromium (headless, driven by Playwright) doing what a person at the page does.
The read-backs come from the running simulation (``GET /state``)."""

import json
import signal
import urllib.parse
import urllib.request

import numpy as np
import pytest

from uadt_drake.validation.browser import headless_chromium, interactive_simulation, read_state, wait_for_state
from uadt_drake.config import load_scenario
from uadt_drake.station import entrance_pose
from uadt_drake.teleop import view_rotation

DEADLINE = 60.0  # s of wall clock for anything to happen (the machine may be loaded)

R_WC = view_rotation(load_scenario("interactive")).matrix()
RIGHT_W, UP_W = R_WC @ [0.0, -1.0, 0.0], R_WC @ [0.0, 0.0, 1.0]
X_WL = entrance_pose(load_scenario("interactive"))   # x along the laryngoscope's axis
OPEN_PAGES = []


@pytest.fixture(scope="module")
def sim():
    """The interactive simulation in its own process: (process, the console's URL)."""
    with interactive_simulation("--duration", "600") as running:
        yield running


@pytest.fixture(autouse=True)
def close_pages():
    """A test that fails with its page open would keep the console's one seat taken and fail
    every test after it: whatever a test leaves open is closed when it ends."""
    yield
    while OPEN_PAGES:
        page = OPEN_PAGES.pop()
        if not page.is_closed():
            page.close()


@pytest.fixture(scope="module")
def browser():
    with headless_chromium() as b:
        yield b


def wait_for(url, predicate, what):
    return wait_for_state(url, predicate, what, DEADLINE)


def open_console(browser, url, init_script=None, fps=15):
    page = browser.new_page(viewport={"width": 900, "height": 650})
    page.set_default_timeout(DEADLINE * 1000)   # every call's, not Playwright's 30 s: a loaded host
    OPEN_PAGES.append(page)
    if init_script:
        page.add_init_script(init_script)
    page.goto(url + f"?fps={fps}")  # software rendering: leave the 2-core machine time for the rest
    page.wait_for_selector("#connection.good", timeout=DEADLINE * 1000)
    return page


def press_hold(page):
    box = page.locator("#hold").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()


def set_rcm(page, millimetres):
    field = page.locator("#rcm-distance")
    field.fill(str(millimetres))
    field.press("Enter")
    field.blur()   # a number field reports "change" on Enter or on leaving it


def test_the_page_shows_the_scene_the_rcm_drawings_and_the_read_outs(sim, browser):
    _, url = sim
    page = open_console(browser, url)
    paths = [["drake", "visualizer", "panda"], ["drake", "visualizer", "laryngoscope"],
             ["drake", "visualizer", "vocal_fold_phantom"], ["drake", "console", "rcm"],
             ["drake", "console", "shaft"], ["drake", "console", "rcm_error"]]
    page.wait_for_function("""paths => paths.every(p => {
        const node = window.consoleViewer.scene_tree.find(p);
        return node.object.children.length > 0 || Object.keys(node.children).length > 0; })""",
                           arg=paths, timeout=DEADLINE * 1000)
    page.wait_for_selector("text=translation α_t = 0.20", timeout=DEADLINE * 1000)
    assert "RCM from tip (mm)" in page.locator("#rcm-control").inner_text()
    for view in ("Exoscope view", "Room view"):
        assert view in page.locator("#views").inner_text()
    assert "idle" in page.locator("#gate").inner_text()
    camera = "() => window.consoleViewer.camera.getWorldPosition(new window.consoleViewer.camera.position.constructor())" \
             ".toArray()"
    exoscope = page.evaluate(camera)
    page.locator("#views button", has_text="Room view").click()
    page.wait_for_function(f"e => ({camera})().some((x, i) => Math.abs(x - e[i]) > 0.1)", arg=exoscope,
                           timeout=DEADLINE * 1000)
    page.close()


def test_hold_the_pedals_press_right_the_tip_goes_right_and_stops_on_release(sim, browser):
    _, url = sim
    page = open_console(browser, url)
    # The paper's RViz step: place the RCM along the shaft before the first engage.
    set_rcm(page, 125)
    wait_for(url, lambda s: s["rcm_distance_mm"] == pytest.approx(125), "the RCM control at 125 mm")
    before = wait_for(url, lambda s: s["gate"] == "idle", "an idle gate")

    press_hold(page)
    wait_for(url, lambda s: s["gate"] == "engaged" and s["pedal"], "the pedals to engage")
    page.wait_for_selector("#gate.engaged", timeout=DEADLINE * 1000)
    page.keyboard.down("ArrowRight")
    moved = wait_for(url, lambda s: np.dot(np.subtract(s["p_WF"], before["p_WF"]), RIGHT_W) > 0.002,
                     "the tip to move 2 mm right on the monitor")
    # Let go of the pedals with the key still down, at once: the arm stops and stays. (Held
    # on through the checks below, the tip went on toward the lumen wall on a loaded host,
    # and the next tests started beside it.)
    page.mouse.up()
    d = np.subtract(moved["p_WF"], before["p_WF"])
    assert abs(np.dot(d, UP_W)) < 0.3 * np.dot(d, RIGHT_W), d
    assert moved["rcm_latched"] and moved["rcm_distance_mm"] == pytest.approx(125, abs=1.0)
    assert moved["rcm_error_mm"] < 0.5
    released = wait_for(url, lambda s: s["gate"] == "idle" and not s["pedal"], "the gate to go idle")
    settled = wait_for(url, lambda s: s["t"] >= released["t"] + 0.1, "0.1 s after the release")
    later = wait_for(url, lambda s: s["t"] >= settled["t"] + 0.5, "0.5 s more")
    assert np.linalg.norm(np.subtract(later["p_WF"], settled["p_WF"])) < 5e-5
    assert "ArrowRight" in later["keys"]
    page.keyboard.up("ArrowRight")
    page.close()


def test_jaw_keys_open_and_close_the_forceps(sim, browser):
    _, url = sim
    page = open_console(browser, url)
    page.keyboard.down("Period")
    wait_for(url, lambda s: s["gripper_opening"] == 1.0 and s["jaw_opening"] > 0.9, "the jaw to open")
    page.keyboard.up("Period")
    page.keyboard.down("Comma")
    wait_for(url, lambda s: s["gripper_opening"] == 0.0 and s["jaw_opening"] < 0.1, "the jaw to close")
    page.keyboard.up("Comma")
    page.close()


# A gamepad as the browser presents one (the Gamepad API), set from the test.
FAKE_GAMEPAD = """
window.testPad = { index: 0, connected: true, id: "test pad", mapping: "standard",
                   axes: [0, 0, 0, 0], buttons: Array.from({length: 17}, () => ({value: 0, pressed: false})) };
navigator.getGamepads = () => [window.testPad];
"""


def test_a_gamepad_both_shoulder_buttons_and_the_left_stick_move_the_tip_up(sim, browser):
    _, url = sim
    page = open_console(browser, url, FAKE_GAMEPAD)
    before = wait_for(url, lambda s: s["gate"] == "idle" and s["input_age_s"] is not None, "an idle gate")
    page.evaluate("for (const i of [4, 5]) window.testPad.buttons[i] = {value: 1, pressed: true}")
    wait_for(url, lambda s: s["gate"] == "engaged", "LB + RB to engage")
    # The left stick pushed 40 % up: a slower tip, so that a state read late on a loaded host
    # finds it still short of the lumen wall (at full speed it had gone 6.7 mm and slid along
    # the wall: 4.1 mm sideways against 5.3 mm up).
    page.evaluate("window.testPad.axes[1] = -0.4")
    moved = wait_for(url, lambda s: np.dot(np.subtract(s["p_WF"], before["p_WF"]), UP_W) > 0.0015,
                     "the tip to move up on the monitor")
    page.evaluate("window.testPad.buttons[5] = {value: 0, pressed: false}")  # one shoulder let go, at once
    d = np.subtract(moved["p_WF"], before["p_WF"])
    assert abs(np.dot(d, RIGHT_W)) < 0.3 * np.dot(d, UP_W), d
    wait_for(url, lambda s: s["gate"] == "idle", "one released pedal to stop the motion")
    page.evaluate("window.testPad.axes[1] = 0")
    page.close()


RUMBLING_GAMEPAD = FAKE_GAMEPAD + """
window.rumbles = [];
window.testPad.vibrationActuator = { playEffect: (type, effect) => {
    window.rumbles.push([type, effect.strongMagnitude]); return Promise.resolve("complete"); } };
"""


def test_the_feedback_shows_as_an_arrow_a_bar_and_a_gamepad_rumble_at_the_wall(sim, browser):
    _, url = sim
    page = open_console(browser, url, RUMBLING_GAMEPAD)
    wait_for(url, lambda s: s["gate"] == "idle" and s["input_age_s"] is not None, "an idle gate")
    assert page.locator("#feedback-row").is_visible()                  # the scenario has feedback on
    page.evaluate("for (const i of [4, 5]) window.testPad.buttons[i] = {value: 1, pressed: true}")
    wait_for(url, lambda s: s["gate"] == "engaged", "LB + RB to engage")
    page.evaluate("window.testPad.axes[1] = 1")                       # tip down, into the lumen wall
    pushed = wait_for(url, lambda s: s["feedback_N"] > 0.3, "the wall to push back")
    assert pushed["feedback_N"] <= pushed["feedback_max_N"] == 3.0
    # Back away from the wall: along the tip's way back toward the laryngoscope's axis. (Where
    # the tip meets the wall depends on how far the earlier tests moved it right and up, so
    # the wall's normal there is not simply "up".)
    offset = np.subtract(pushed["p_WF"], X_WL.translation())
    axis = X_WL.rotation().matrix()[:, 0]
    inward = -(offset - np.dot(offset, axis) * axis)
    assert np.dot(pushed["feedback_W"], inward / np.linalg.norm(inward)) > 0.5
    assert np.dot(pushed["feedback_W"], UP_W) > 0.0                  # against the push down
    page.wait_for_function("window.rumbles.some(r => r[0] === 'dual-rumble' && r[1] > 0.05)",
                           timeout=DEADLINE * 1000)
    assert float(page.locator("#feedback-bar").evaluate("e => parseFloat(e.style.width)")) > 5
    assert page.evaluate("window.consoleViewer.scene_tree.find(['drake', 'console', 'feedback'])"
                         ".object.children.length") > 0
    page.evaluate("window.testPad.axes[1] = -1")                      # back up, off the wall
    wait_for(url, lambda s: s["feedback_N"] == 0.0, "the force to go when the hand comes away")
    page.evaluate("window.testPad.axes[1] = 0; window.testPad.buttons[5] = {value: 0, pressed: false}")
    wait_for(url, lambda s: s["gate"] == "idle", "the pedals released")
    page.close()


def test_a_page_closed_while_holding_stops_the_arm(sim, browser):
    """Closed with the keys down, the page says "nothing held" as it goes (a beacon, which the
    browser may drop); if it does not arrive, the silence watchdog releases within 0.75 s."""
    _, url = sim
    page = open_console(browser, url)
    wait_for(url, lambda s: s["gate"] == "idle", "an idle gate")
    page.keyboard.down("KeyZ")
    page.keyboard.down("KeyX")
    engaged = wait_for(url, lambda s: s["gate"] == "engaged", "Z + X to engage")
    page.keyboard.down("KeyU")
    page.close()  # the keys are never let go
    closed = read_state(url)   # (a loaded host's browser may take a second or more to close it)
    stopped = wait_for(url, lambda s: s["gate"] != "engaged" and not s["pedal"], "the closed page to read as released")
    assert stopped["t"] - closed["t"] < 0.75 + 0.25    # simulated time runs no faster than the wall clock
    assert stopped["t"] > engaged["t"]
    later = wait_for(url, lambda s: s["t"] >= stopped["t"] + 0.1, "0.1 s later")
    after = wait_for(url, lambda s: s["t"] >= later["t"] + 0.5, "0.5 s more")
    assert np.linalg.norm(np.subtract(after["p_WF"], later["p_WF"])) < 5e-5


def test_leaving_the_page_says_nothing_held_with_the_keys_still_down(sim, browser):
    """The page's own part of leaving: on pagehide it lets go of everything, whatever the
    keyboard still holds, so its last word (and every later heartbeat) is "nothing held"."""
    _, url = sim
    page = open_console(browser, url)
    wait_for(url, lambda s: s["gate"] == "idle", "an idle gate")
    page.keyboard.down("KeyZ")
    page.keyboard.down("KeyX")
    wait_for(url, lambda s: s["gate"] == "engaged", "Z + X to engage")
    page.keyboard.down("KeyU")
    page.evaluate("window.dispatchEvent(new PageTransitionEvent('pagehide', {persisted: false}))")
    released = wait_for(url, lambda s: s["gate"] == "idle" and not s["pedal"], "the gate to go idle")
    # By the page's word, not by silence: a silent page's last input still holds U, X and Z
    # (the server reports the last input's keys). Not by the input's age, which a loaded
    # host can stretch past the 0.75 s timeout between the page's word and this read.
    assert released["keys"] == []
    later = wait_for(url, lambda s: s["t"] >= released["t"] + 0.5, "0.5 s later")
    assert later["gate"] == "idle" and later["keys"] == []
    for key in ("KeyU", "KeyX", "KeyZ"):
        page.keyboard.up(key)
    page.close()


def test_a_page_that_loses_its_connection_while_holding_stops_the_arm(sim, browser):
    _, url = sim
    page = open_console(browser, url)
    wait_for(url, lambda s: s["gate"] == "idle" and s["input_age_s"] < 0.5, "an idle gate")
    press_hold(page)
    wait_for(url, lambda s: s["gate"] == "engaged", "the pedals to engage")
    page.keyboard.down("KeyI")
    page.context.set_offline(True)  # the page keeps holding, but nothing reaches the simulation
    stopped = wait_for(url, lambda s: s["gate"] != "engaged" and not s["pedal"], "the silence to read as released")
    assert stopped["input_age_s"] >= 0.75
    later = wait_for(url, lambda s: s["t"] >= stopped["t"] + 0.1, "0.1 s later")
    after = wait_for(url, lambda s: s["t"] >= later["t"] + 0.5, "0.5 s more")
    assert np.linalg.norm(np.subtract(after["p_WF"], later["p_WF"])) < 5e-5
    page.context.set_offline(False)
    page.mouse.up()
    page.close()


def test_a_second_page_waits_until_the_first_is_closed(sim, browser):
    _, url = sim
    # The first page renders at 1 frame a second: the browser's one GPU process renders every
    # page's software WebGL, and behind the first page's 15 frames a second the second page took
    # 30-50 s to set its scene up (its main thread blocked, "connecting..." all that while).
    first = open_console(browser, url, fps=1)
    second = browser.new_page(viewport={"width": 900, "height": 650})
    OPEN_PAGES.append(second)
    second.goto(url + "?fps=15")
    second.wait_for_selector("#connection.bad >> text=another console page", timeout=DEADLINE * 1000)
    first.close()
    second.wait_for_selector("#connection.good", timeout=DEADLINE * 1000)
    second.close()


def _answers(url):
    try:
        with urllib.request.urlopen(url, timeout=10) as response:
            return response.status == 200
    except OSError:
        return False


def _ports(url):
    """(the console's port, Meshcat's port, the console's path: /TOKEN/)."""
    with urllib.request.urlopen(url + "config", timeout=10) as response:
        parts = urllib.parse.urlsplit(url)
        return parts.port, json.load(response)["meshcat_port"], parts.path


def test_by_default_only_this_machine_can_open_the_console(sim):
    """127.0.0.2 is the loopback too, but not the address localhost binds: a server bound to
    localhost refuses it, one bound to every interface answers it (as another machine's
    request would be)."""
    _, url = sim
    console, meshcat, path = _ports(url)
    assert _answers(f"http://127.0.0.1:{console}{path}") and _answers(f"http://127.0.0.1:{meshcat}/")
    assert not _answers(f"http://127.0.0.2:{console}{path}")
    assert not _answers(f"http://127.0.0.2:{meshcat}/")


def test_ctrl_c_stops_the_simulation_and_its_server(sim):
    process, url = sim
    process.send_signal(signal.SIGINT)
    out, _ = process.communicate(timeout=DEADLINE)
    assert process.returncode == 130, out   # 128 + SIGINT (uadt_drake/stopping.py)
    assert "stopped at" in out
    with pytest.raises(OSError):
        read_state(url)


def test_host_0000_serves_the_console_to_another_address(browser):
    """(Last, after the module's simulation has stopped: two simulations and a software-rendered
    page on a 2-core host held a page's script back past Playwright's 30 s in a CI run.)"""
    with interactive_simulation("--host", "0.0.0.0", "--duration", "600") as (process, url):
        console, meshcat, path = _ports(url)
        elsewhere = f"http://127.0.0.2:{console}{path}"
        assert _answers(f"http://127.0.0.2:{meshcat}/")
        page = open_console(browser, elsewhere)   # its Meshcat socket goes to the same address
        press_hold(page)
        wait_for(elsewhere, lambda s: s["gate"] == "engaged", "the pedals to engage from 127.0.0.2")
        page.mouse.up()
        wait_for(elsewhere, lambda s: s["gate"] == "idle", "the gate to go idle")
        page.close()
        process.send_signal(signal.SIGINT)
        out, _ = process.communicate(timeout=DEADLINE)
    assert process.returncode == 130, out   # 128 + SIGINT (uadt_drake/stopping.py)
    assert "Listening on every interface" in process.banner, process.banner
