"""Headless Chromium driven over the DevTools protocol, for the scene tests.

One browser per test, started with ``--remote-debugging-pipe`` (commands on its
fd 3, replies on its fd 4, NUL-separated JSON: no port, no websocket library),
one page, and screenshots taken on demand from the same page. The tests wait
on what the page shows (a condition checked on each screenshot, with a
generous bound), never on a fixed time: ``--virtual-time-budget`` is not used,
because with the live scene's websocket streaming updates Chromium's virtual
clock never reaches its budget and the browser hangs (seen on this VM: 30–60 s
hangs, then killed).

Chromium (Debian package ``chromium``) is required: without it the tests fail,
they do not skip.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import selectors
import shutil
import signal
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import pytest

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=800,600",
)

T = TypeVar("T")


def chromium_path() -> str:
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    pytest.fail("headless Chromium is required for the scene tests: apt-get install -y chromium")


class BrowserError(RuntimeError):
    """The browser did not answer, or answered with an error."""


class Browser:
    """A headless Chromium with one page, driven over ``--remote-debugging-pipe``."""

    def __init__(self, executable: str | None = None, *, reply_timeout: float = 60.0) -> None:
        self.executable = executable or chromium_path()
        self.reply_timeout = reply_timeout
        self._profile = tempfile.mkdtemp(prefix="hbox-chromium-")
        cmd_r, self._cmd_w = os.pipe()  # we write commands, chromium reads them on its fd 3
        self._res_r, res_w = os.pipe()  # chromium writes replies on its fd 4, we read them
        argv = [self.executable, *FLAGS, f"--user-data-dir={self._profile}", "--remote-debugging-pipe"]
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 - chromium's stderr, for failure messages
        devnull = os.open(os.devnull, os.O_RDWR)
        try:
            self.pid = os.posix_spawn(
                self.executable,
                argv,
                dict(os.environ),
                file_actions=[
                    (os.POSIX_SPAWN_DUP2, devnull, 0),
                    (os.POSIX_SPAWN_DUP2, devnull, 1),
                    (os.POSIX_SPAWN_DUP2, self._log.fileno(), 2),
                    (os.POSIX_SPAWN_DUP2, cmd_r, 3),
                    (os.POSIX_SPAWN_DUP2, res_w, 4),
                ],
                setsid=True,  # its helper processes go with it in close()
            )
        finally:
            for fd in (devnull, cmd_r, res_w):
                os.close(fd)
        self.returncode: int | None = None
        self._buf = b""
        self._id = 0
        self._session = ""
        self._events: list[str] = []
        try:
            target = self.call("Target.createTarget", url="about:blank")["targetId"]
            self._session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
            self.call("Page.enable")
        except BaseException:
            self.close()
            raise

    # --- the protocol ----------------------------------------------------------------
    def call(self, method: str, **params: Any) -> dict[str, Any]:
        """Send one command (to the page once attached) and return its result; events that
        arrive meanwhile are kept for :meth:`wait_event`."""
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params}
        if self._session:
            msg["sessionId"] = self._session
        os.write(self._cmd_w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + self.reply_timeout
        while True:
            reply = self._next(deadline, method)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise BrowserError(f"{method}: {reply['error']}")
                result: dict[str, Any] = reply.get("result", {})
                return result
            if "method" in reply:
                self._events.append(reply["method"])

    def wait_event(self, method: str, timeout: float) -> None:
        """Wait until the event ``method`` (e.g. ``Page.loadEventFired``) has arrived."""
        deadline = time.monotonic() + timeout
        while method not in self._events:
            self._events.append(self._next(deadline, method).get("method", ""))
        self._events.remove(method)

    def _next(self, deadline: float, what: str) -> dict[str, Any]:
        with selectors.DefaultSelector() as sel:
            sel.register(self._res_r, selectors.EVENT_READ)
            while b"\0" not in self._buf:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(timeout=left):
                    raise BrowserError(f"{what}: no reply within {self.reply_timeout:g} s{self.stderr()}")
                chunk = os.read(self._res_r, 1 << 20)
                if not chunk:
                    raise BrowserError(f"{what}: chromium exited ({self.poll()}){self.stderr()}")
                self._buf += chunk
        line, self._buf = self._buf.split(b"\0", 1)
        parsed: dict[str, Any] = json.loads(line)
        return parsed

    def poll(self) -> int | None:
        """The exit status once chromium has exited (reaped here), else None."""
        if self.returncode is None:
            with contextlib.suppress(ChildProcessError):
                pid, status = os.waitpid(self.pid, os.WNOHANG)
                if pid == self.pid:
                    self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def stderr(self) -> str:
        with contextlib.suppress(OSError, ValueError):
            self._log.seek(0)
            lines = [
                ln
                for ln in self._log.read().decode("utf-8", "replace").splitlines()
                if "dbus" not in ln and "DBus" not in ln
            ]
            if lines:
                return ":\n" + "\n".join(lines[-10:])
        return ""

    # --- what the tests use ------------------------------------------------------------
    def navigate(self, url: str, timeout: float = 90.0) -> None:
        """Open ``url`` and wait for its load event (within ``timeout`` s)."""
        self._events.clear()
        result = self.call("Page.navigate", url=url)
        if result.get("errorText"):
            raise BrowserError(f"navigate {url}: {result['errorText']}")
        self.wait_event("Page.loadEventFired", timeout)

    def screenshot(self, out: Path) -> Path:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        out.write_bytes(base64.b64decode(data))
        return out

    def wait_for(
        self,
        out: Callable[[int], Path],
        check: Callable[[Path], T | None],
        *,
        timeout: float,
        interval: float = 0.25,
        what: str,
    ) -> T:
        """Screenshots into ``out(i)`` until ``check`` returns a value (not None), within ``timeout`` s."""
        deadline = time.monotonic() + timeout
        i = 0
        last: Any = None
        while True:
            path = self.screenshot(out(i))
            got = check(path)
            if got is not None:
                return got
            last = path
            i += 1
            if time.monotonic() > deadline:
                raise BrowserError(f"{what}: not seen within {timeout:g} s ({i} screenshots, last {last})")
            time.sleep(interval)  # pacing between shots; the condition decides, not the time

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self._cmd_w)
        with contextlib.suppress(OSError):
            os.close(self._res_r)
        if self.poll() is None:
            with contextlib.suppress(OSError):
                os.killpg(self.pid, signal.SIGKILL)
            deadline = time.monotonic() + 10.0
            while self.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
        with contextlib.suppress(OSError):
            self._log.close()
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
