"""Reading a child process's output in tests: always with a deadline, never a bare readline."""

from __future__ import annotations

import selectors
import time
from typing import IO

import pytest


def read_line_with(stream: IO[str], marker: str, timeout: float) -> str:
    """The first line of ``stream`` containing ``marker``, within ``timeout`` s (else fail)."""
    deadline = time.monotonic() + timeout
    seen: list[str] = []
    with selectors.DefaultSelector() as sel:
        sel.register(stream, selectors.EVENT_READ)
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not sel.select(timeout=left):
                pytest.fail(f"no line with {marker!r} within {timeout:g} s; got: {''.join(seen)!r}")
            line = stream.readline()
            if not line:
                pytest.fail(f"stream ended before a line with {marker!r}; got: {''.join(seen)!r}")
            if marker in line:
                return line
            seen.append(line)
