"""Reading a child process's output in tests: always with a deadline, never a bare readline;
and ``hbox emulate`` as a child process (the serial software-in-the-loop device)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

import pytest


def read_line_with(stream: IO[str], marker: str, timeout: float) -> str:
    """The first line of ``stream`` containing ``marker``, within ``timeout`` s (else fail).

    The lines are read by ``readline`` on a helper thread, so what the stream has buffered
    beyond the marker's line stays in the stream for the next call (a ``select`` on the file
    descriptor would not see it, and would wait for output that already came).
    """
    seen: list[str] = []
    found: list[str] = []
    done = threading.Event()

    def read() -> None:
        try:
            while True:
                line = stream.readline()
                if not line:
                    return
                if marker in line:
                    found.append(line)
                    return
                seen.append(line)
        except (OSError, ValueError):  # closed under us
            return
        finally:
            done.set()

    threading.Thread(target=read, name="read-line-with", daemon=True).start()
    if not done.wait(timeout):
        pytest.fail(f"no line with {marker!r} within {timeout:g} s; got: {''.join(seen)!r}")
    if not found:
        pytest.fail(f"stream ended before a line with {marker!r}; got: {''.join(seen)!r}")
    return found[0]


class EmulateProcess:
    """``hbox emulate`` as a child process; its output lines collected on a thread."""

    def __init__(self, link: Path, *extra: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hapticbox.host.cli.main", "emulate", "--link", str(link), *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
        assert self.proc.stdout is not None
        read_line_with(self.proc.stdout, "->", 60.0)
        self.lines: list[str] = []
        self._new = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._new:
                self.lines.append(line.rstrip("\n"))
                self._new.notify_all()

    def wait_for(self, pattern: str, timeout: float = 30.0) -> re.Match[str]:
        """The first output line matching ``pattern`` (regex), waiting up to ``timeout`` s."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._new:
            while True:
                for line in self.lines:
                    m = rx.search(line)
                    if m:
                        return m
                left = deadline - time.monotonic()
                if left <= 0:
                    pytest.fail(f"no emulator line matching {pattern!r}; got: {self.lines[-20:]}")
                self._new.wait(left)

    def close(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return "\n".join(self.lines)


#: how long a booting ``hbox-target`` may take to say ``ready`` (s): longer than the daemon's
#: own 120 s bound on its loop process's start, so that the daemon, not the test, gives up first
BOOT_WAIT = 150.0
#: a boot whose loop process did not start within the daemon's bound (a loaded 2-core machine)
#: is tried again, at most this many times in all
BOOT_TRIES = 3


def boot_target(argv: list[str], **popen: Any) -> subprocess.Popen[str]:
    """Start ``hbox-target`` (stdout and stderr piped, text) and wait for its ``ready`` line;
    a boot whose loop process did not start in time is tried again (:data:`BOOT_TRIES`),
    anything else fails the test. The output is read (and dropped) for the process's whole
    life, so a chatty target never blocks on a full pipe."""
    seen: list[str] = []
    for _ in range(BOOT_TRIES):
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **popen)
        assert proc.stdout is not None
        seen = []
        ready = threading.Event()

        def read(
            stream: IO[str] = proc.stdout, lines: list[str] = seen, done: threading.Event = ready
        ) -> None:
            for line in iter(stream.readline, ""):
                if not done.is_set():
                    lines.append(line)
                    if "ready" in line:
                        done.set()
            done.set()  # the stream ended (the process is gone)

        threading.Thread(target=read, daemon=True).start()
        if not ready.wait(BOOT_WAIT):
            proc.kill()
            proc.wait(timeout=10)
            pytest.fail(f"hbox-target not ready within {BOOT_WAIT:g} s: {''.join(seen)!r}")
        if seen and "ready" in seen[-1]:
            return proc
        proc.wait(timeout=30)
        if "loop process did not start" not in "".join(seen):
            pytest.fail(f"hbox-target did not start: {''.join(seen)!r}")
    pytest.fail(f"hbox-target did not start in {BOOT_TRIES} tries: {''.join(seen)!r}")
