"""Driving the console from a real browser: the interactive simulation in a process of its
own and Chromium, headless, through Playwright (``pip install playwright``, with Debian's
``apt-get install chromium`` or Playwright's ``playwright install --with-deps chromium``).
Used by the console's benchmark and its end-to-end test."""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import time
import urllib.request

CHROMIUM = os.environ.get("UADT_CHROMIUM", "/usr/bin/chromium")
"""Debian's Chromium (``apt-get install chromium``), or the file ``$UADT_CHROMIUM`` names. Where
neither exists (Ubuntu, whose ``chromium`` is a snap), Playwright's own Chromium is used, as
installed by ``playwright install --with-deps chromium``."""
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--disable-quic"]
"""Software WebGL through ANGLE's SwiftShader. With --disable-gpu instead, every frame is read
back to the CPU and the page's main thread stays busy (measured: 2.9 s of tasks per 3 s),
so its posts go out late. The network flags keep Chromium off the closed internet."""


@contextlib.contextmanager
def interactive_simulation(*args: str):
    """Runs ``uadt-drake sim --interactive ARGS...`` in its own process; yields (process, URL).
    ``process.banner`` is what it printed up to and including the URL."""
    process = subprocess.Popen(
        [sys.executable, "-c", "import sys; from uadt_drake.cli import main; sys.exit(main())",
         "sim", "--interactive", *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        lines = []
        for line in process.stdout:
            lines.append(line)
            match = re.search(r"Console: (http://\S+)", line)
            if match:
                break
        else:
            raise RuntimeError("the interactive simulation did not start:\n" + "".join(lines))
        process.banner = "".join(lines)
        yield process, match.group(1)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


@contextlib.contextmanager
def headless_chromium():
    """A Playwright Browser on Debian's Chromium, else on Playwright's own (see CHROMIUM)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise RuntimeError("driving the console needs Playwright: python3 -m pip install playwright") from exc
    executable = CHROMIUM if os.path.exists(CHROMIUM) else None
    with sync_playwright() as p:
        try:
            browser = p.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
        except Exception as exc:  # noqa: BLE001 - Playwright's own Chromium not installed either
            if executable is not None:
                raise
            raise RuntimeError(f"driving the console needs Chromium: Debian's at {CHROMIUM} (apt-get install "
                               "chromium) or Playwright's (playwright install --with-deps chromium)") from exc
        try:
            yield browser
        finally:
            browser.close()


def read_state(url: str) -> dict:
    """The running simulation's read-outs (``GET /state``)."""
    with urllib.request.urlopen(url + "state", timeout=10) as response:
        return json.load(response)


def wait_for_state(url: str, predicate, what: str, deadline: float = 60.0) -> dict:
    """Polls the read-outs until ``predicate(read-outs)`` holds; returns them. Raises
    TimeoutError naming ``what`` after ``deadline`` s of wall clock."""
    end = time.monotonic() + deadline
    s = {}
    while time.monotonic() < end:
        s = read_state(url)
        if s.get("t") is not None and predicate(s):
            return s
        time.sleep(0.02)
    raise TimeoutError(f"timed out waiting for {what}; last read-outs: {s}")
