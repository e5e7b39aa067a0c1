"""A small Chrome DevTools Protocol client over ``--remote-debugging-pipe``, for the browser tests.

Headless Chromium reads CDP commands from its fd 3 and writes answers and events to its
fd 4, each message a JSON text ended by a NUL byte; no websocket, no port, no extra
package. :class:`Browser` opens one page, records every console error, uncaught
exception, log error and every request the page makes, evaluates JavaScript and takes
screenshots.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
INSTALL_HINT = "apt-get update && apt-get install -y chromium (.ci/run does this)"
PROFILE_CLEANUP_TRIES = 25
PROFILE_CLEANUP_WAIT_S = 0.2
"""Removing the profile is retried this often, this far apart (5 s in all)."""


class BrowserUnavailable(RuntimeError):
    """No Chromium can be started here; the message says why and how to get one."""


def find_chromium() -> str:
    """The Chromium executable: ``$BENCHCTL_CHROMIUM`` or the first of :data:`CANDIDATES` on PATH."""
    explicit = os.environ.get("BENCHCTL_CHROMIUM")
    if explicit:
        if shutil.which(explicit) is None:
            raise BrowserUnavailable(f"BENCHCTL_CHROMIUM={explicit} is not an executable")
        return explicit
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    raise BrowserUnavailable(f"no Chromium on PATH (looked for {', '.join(CANDIDATES)}): "
                             f"{INSTALL_HINT}")


@dataclass
class PageLog:
    """What the page reported while it was open."""

    console_errors: list[str] = field(default_factory=list)
    exceptions: list[str] = field(default_factory=list)
    log_errors: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)

    @property
    def errors(self) -> list[str]:
        """Every console error, uncaught exception and log error, in one list."""
        return self.console_errors + self.exceptions + self.log_errors


class Browser:
    """Headless Chromium driven through CDP on a pipe.

    Parameters
    ----------
    width, height : int
        The window's size in CSS pixels.
    timeout_s : float
        Longest wait for any one answer.
    """

    def __init__(self, width: int = 1400, height: int = 1000, timeout_s: float = 60.0) -> None:
        self.timeout_s = timeout_s
        self.log = PageLog()
        self._next_id = 0
        self._buffer = b""
        self._events: list[dict[str, Any]] = []
        self._profile = tempfile.TemporaryDirectory(prefix="benchctl-chromium-")
        to_chrome_r, self._to_chrome = os.pipe()
        self._from_chrome, from_chrome_w = os.pipe()
        executable = find_chromium()

        def wire_fds() -> None:  # in the child: its fd 3 reads commands, fd 4 writes answers
            # Copy both ends above 10 first: a pipe end may itself be fd 3 or 4, and
            # dup2(fd, fd) would leave it close-on-exec; dup2 onto another number clears it.
            read_end = fcntl.fcntl(to_chrome_r, fcntl.F_DUPFD, 10)
            write_end = fcntl.fcntl(from_chrome_w, fcntl.F_DUPFD, 10)
            os.dup2(read_end, 3)
            os.dup2(write_end, 4)

        args = [executable, "--headless", "--remote-debugging-pipe", "--no-sandbox",
                "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
                "--no-default-browser-check", "--disable-extensions", "--mute-audio",
                "--hide-scrollbars", f"--window-size={width},{height}",
                f"--user-data-dir={self._profile.name}", "about:blank"]
        self._stderr_path = Path(self._profile.name) / "stderr.log"
        self._stderr = open(self._stderr_path, "wb")  # a pipe could fill and stall Chromium
        try:
            self._process = subprocess.Popen(args, stdin=subprocess.DEVNULL,
                                             stdout=subprocess.DEVNULL, stderr=self._stderr,
                                             close_fds=False, preexec_fn=wire_fds)
        except OSError as exc:
            raise BrowserUnavailable(f"{executable} does not start: {exc}") from exc
        finally:
            os.close(to_chrome_r)
            os.close(from_chrome_w)
        try:
            target = self.call("Target.createTarget", url="about:blank")["targetId"]
            self._session = self.call("Target.attachToTarget", targetId=target,
                                      flatten=True)["sessionId"]
        except (BrowserUnavailable, TimeoutError) as exc:
            self.close()
            raise BrowserUnavailable(f"{executable} started but does not answer CDP: {exc}") \
                from exc
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.call(f"{domain}.enable", session=True)

    # ------------------------------------------------------------------ protocol

    def call(self, method: str, *, session: bool = False, **params: Any) -> dict[str, Any]:
        """Send one command and return its ``result``; a CDP error raises RuntimeError."""
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params}
        if session:
            message["sessionId"] = self._session
        try:
            os.write(self._to_chrome, json.dumps(message).encode() + b"\0")
        except BrokenPipeError as exc:
            stderr = self._stderr_path.read_bytes().decode(errors="replace")
            raise BrowserUnavailable(f"Chromium exited: {stderr.strip()[-400:]}") from exc
        deadline = time.monotonic() + self.timeout_s
        while True:
            answer = self._receive(deadline)
            if answer.get("id") == self._next_id:
                if "error" in answer:
                    raise RuntimeError(f"{method}: {answer['error']}")
                return answer.get("result", {})
            self._note(answer)

    def _receive(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError("no answer from Chromium in time")
            ready, _, _ = select.select([self._from_chrome], [], [], remaining)
            if ready:
                chunk = os.read(self._from_chrome, 1 << 20)
                if not chunk:
                    stderr = self._stderr_path.read_bytes().decode(errors="replace")
                    raise BrowserUnavailable(f"Chromium exited: {stderr.strip()[-400:]}")
                self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def _note(self, event: dict[str, Any]) -> None:
        """Keep every event; file the ones the tests judge by."""
        self._events.append(event)
        method, params = event.get("method"), event.get("params", {})
        if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            texts = [str(a.get("value", a.get("description", ""))) for a in params.get("args", [])]
            self.log.console_errors.append(" ".join(texts))
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            description = details.get("exception", {}).get("description") or details.get("text")
            self.log.exceptions.append(str(description))
        elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            entry = params["entry"]
            self.log.log_errors.append(f"{entry.get('source')}: {entry.get('text')} "
                                       f"{entry.get('url', '')}".strip())
        elif method == "Network.requestWillBeSent":
            self.log.requests.append(params.get("request", {}).get("url", ""))

    def _wait_event(self, method: str) -> dict[str, Any]:
        for event in self._events:
            if event.get("method") == method:
                self._events.remove(event)
                return event
        deadline = time.monotonic() + self.timeout_s
        while True:
            event = self._receive(deadline)
            self._note(event)
            if event.get("method") == method:
                self._events.remove(event)
                return event

    # ------------------------------------------------------------------ page

    def open(self, url: str) -> None:
        """Navigate and wait for the load event."""
        self._events.clear()
        self.call("Page.navigate", session=True, url=url)
        self._wait_event("Page.loadEventFired")

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression (promises awaited); a thrown error raises."""
        result = self.call("Runtime.evaluate", session=True, expression=expression,
                           returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression[:60]}...: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float = 30.0) -> Any:
        """Poll ``expression`` until it is truthy; return it (TimeoutError otherwise)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.1)
        raise TimeoutError(f"never true: {expression}")

    def screenshot(self, path: Path, clip: dict[str, float] | None = None,
                   full_page: bool = False) -> Path:
        """Save a PNG of the viewport, of ``clip`` (CSS px, page coordinates) or the whole page."""
        params: dict[str, Any] = {"format": "png", "captureBeyondViewport": full_page or bool(clip)}
        if clip:
            params["clip"] = {**clip, "scale": 1}
        elif full_page:
            size = self.evaluate("[document.documentElement.scrollWidth,"
                                 " document.documentElement.scrollHeight]")
            params["clip"] = {"x": 0, "y": 0, "width": size[0], "height": size[1], "scale": 1}
        data = self.call("Page.captureScreenshot", session=True, **params)["data"]
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        """End Chromium (this process only) and remove its profile."""
        try:
            os.close(self._to_chrome)
        except OSError:
            pass
        if self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        self._stderr.close()
        os.close(self._from_chrome)
        # Chromium's helper processes may still write to the profile for a moment after the
        # browser itself exited ("Directory not empty: 'Default'" in one CI run): retry
        for _ in range(PROFILE_CLEANUP_TRIES - 1):
            try:
                self._profile.cleanup()
                return
            except OSError:
                time.sleep(PROFILE_CLEANUP_WAIT_S)
        self._profile.cleanup()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
