"""Load a local web page in headless Chromium and report what a reader would see.

Test code only (nothing in ``core`` imports it). Chromium is driven over the
DevTools protocol through ``--remote-debugging-pipe``: commands and events are
NUL-terminated JSON messages on two inherited file descriptors (the browser
reads fd 3 and writes fd 4), so no port, websocket library or browser driver
is needed, only the ``chromium`` binary (Debian's package of that name).

``load_page`` opens the page at 1280 px wide, waits for its load event, and
returns every ``<img>`` with its ``naturalWidth``, every console error,
uncaught exception and failed resource load, the page's full height, and a
screenshot of the whole page.
"""
from __future__ import annotations

import base64
import fcntl
import json
import math
import os
import select
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

#: Width of the window the page is laid out in [CSS px].
WIDTH = 1280
#: Height of the window before the page's full height is known [CSS px].
FIRST_HEIGHT = 800
#: Seconds any one protocol command, or the page's load, may take.
TIMEOUT = 60.0

#: Set (to anything) where the browser tests must run: CI sets it once Chromium is
#: installed, so that a missing browser or report fails there instead of skipping.
REQUIRE_BROWSER = "FINGER_REQUIRE_BROWSER"

#: The page's images, in document order, as the browser decoded them.
IMAGES_JS = """JSON.stringify(Array.from(document.images, img => ({
    src: img.getAttribute('src'), naturalWidth: img.naturalWidth, complete: img.complete})))"""


def find_chromium() -> str | None:
    """Path of a Chromium binary: $FINGER_CHROMIUM, else ``chromium`` on PATH."""
    for name in (os.environ.get("FINGER_CHROMIUM"), "chromium", "chromium-browser"):
        if name and (path := shutil.which(name)):
            return path
    return None


@dataclass
class PageView:
    """What the browser showed: images, errors, size, and the screenshot's path."""
    images: list[dict]
    errors: list[str]
    height: int
    screenshot: Path | None

    @property
    def broken_images(self) -> list[str]:
        return [i["src"] for i in self.images if not (i["complete"] and i["naturalWidth"] > 0)]


class BrowserError(RuntimeError):
    """Chromium did not start, answer, or load the page in time."""


class _DevTools:
    """One headless Chromium and its protocol pipe."""

    def __init__(self, binary: str, profile: Path):
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        # the child's fds 3 and 4 must be these pipe ends; copy them above any
        # low fd first so that the two dup2 calls cannot clobber each other
        high_r = fcntl.fcntl(to_browser_r, fcntl.F_DUPFD, 10)
        high_w = fcntl.fcntl(from_browser_w, fcntl.F_DUPFD, 10)

        def wire_pipes():
            os.dup2(high_r, 3)
            os.dup2(high_w, 4)

        args = [binary, "--headless", "--disable-gpu", "--no-sandbox", "--no-first-run",
                "--no-default-browser-check", "--disable-extensions", "--hide-scrollbars",
                "--remote-debugging-pipe", f"--user-data-dir={profile}",
                f"--window-size={WIDTH},{FIRST_HEIGHT}", "about:blank"]
        try:
            self.process = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                            stderr=subprocess.PIPE, preexec_fn=wire_pipes, close_fds=False)
        finally:
            for fd in (to_browser_r, from_browser_w, high_r, high_w):
                os.close(fd)
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict] = []

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        """Send one command and return its result; events that arrive meanwhile are kept."""
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        reply = self._receive(lambda m: m.get("id") == self._next_id, f"the reply to {method}")
        if "error" in reply:
            raise BrowserError(f"{method}: {reply['error']}")
        return reply["result"]

    def wait_for(self, method: str, session: str) -> dict:
        """Wait for the event ``method`` of ``session``; earlier events stay in ``events``."""
        for event in self.events:
            if event.get("method") == method and event.get("sessionId") == session:
                return event
        return self._receive(lambda m: m.get("method") == method and m.get("sessionId") == session, method)

    def _receive(self, wanted, what: str) -> dict:
        deadline = time.monotonic() + TIMEOUT
        while True:
            while b"\0" in self._buffer:
                raw, self._buffer = self._buffer.split(b"\0", 1)
                message = json.loads(raw)
                if "method" in message:
                    self.events.append(message)
                if wanted(message):
                    return message
            left = deadline - time.monotonic()
            if left <= 0 or self.process.poll() is not None:
                raise BrowserError(f"no {what} from Chromium within {TIMEOUT:g} s "
                                   f"(exit code {self.process.poll()}): {self._stderr()}")
            if select.select([self._from_browser], [], [], left)[0]:
                chunk = os.read(self._from_browser, 1 << 20)
                if not chunk:
                    raise BrowserError(f"Chromium closed its pipe before {what}: {self._stderr()}")
                self._buffer += chunk

    def _stderr(self) -> str:
        if self.process.poll() is None:
            return "(still running)"
        return self.process.stderr.read().decode(errors="replace")[-2000:]

    def close(self):
        try:
            if self.process.poll() is None:
                try:
                    self.send("Browser.close")
                except (BrowserError, OSError):
                    pass
                try:
                    self.process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait()
        finally:
            os.close(self._to_browser)
            os.close(self._from_browser)
            self.process.stderr.close()


def _errors(events: list[dict]) -> list[str]:
    """Console errors, uncaught exceptions and failed loads among the page's events."""
    out = []
    for event in events:
        method, params = event.get("method"), event.get("params", {})
        if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            out.append("console." + params["type"] + ": "
                       + " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", [])))
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            out.append("exception: " + details.get("exception", {}).get("description", details.get("text", "")))
        elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            entry = params["entry"]
            out.append(f"{entry.get('source', 'log')}: {entry.get('text', '')} {entry.get('url', '')}".rstrip())
    return out


def load_page(page: Path, screenshot: Path | None = None, binary: str | None = None) -> PageView:
    """Open ``page`` (a local HTML file) at ``WIDTH`` px and look at it as a reader's browser does.

    With ``screenshot``, a PNG of the whole page (``WIDTH`` px by the page's
    full height) is written there."""
    binary = binary or find_chromium()
    if binary is None:
        raise BrowserError("no Chromium binary found")
    with tempfile.TemporaryDirectory(prefix="finger-chromium-") as profile:
        browser = _DevTools(binary, Path(profile))
        try:
            target = browser.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            session = browser.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            for domain in ("Page", "Runtime", "Log"):
                browser.send(f"{domain}.enable", session=session)
            metrics = {"width": WIDTH, "height": FIRST_HEIGHT, "deviceScaleFactor": 1, "mobile": False}
            browser.send("Emulation.setDeviceMetricsOverride", metrics, session)
            browser.send("Page.navigate", {"url": page.resolve().as_uri()}, session)
            browser.wait_for("Page.loadEventFired", session)
            images = json.loads(browser.send("Runtime.evaluate", {"expression": IMAGES_JS, "returnByValue": True},
                                             session)["result"]["value"])
            layout = browser.send("Page.getLayoutMetrics", session=session)
            height = math.ceil((layout.get("cssContentSize") or layout["contentSize"])["height"])
            if screenshot is not None:
                browser.send("Emulation.setDeviceMetricsOverride", {**metrics, "height": height}, session)
                shot = browser.send("Page.captureScreenshot", {
                    "format": "png", "captureBeyondViewport": True,
                    "clip": {"x": 0, "y": 0, "width": WIDTH, "height": height, "scale": 1}}, session)
                screenshot.write_bytes(base64.b64decode(shot["data"]))
            errors = _errors([e for e in browser.events if e.get("sessionId") == session])
        finally:
            browser.close()
    return PageView(images, errors, height, screenshot)
