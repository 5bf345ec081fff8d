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
from typing import IO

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
