"""Reading a child process's output in tests: always with a deadline, never a bare readline."""

from __future__ import annotations

import threading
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
