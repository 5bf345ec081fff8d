"""Start ``hbox-target`` as a child process and wait until it is ready; pick a free loopback port.

``hbox demo`` (:mod:`hapticbox.host.demo`) and ``hbox bench loop``
(:mod:`hapticbox.host.bench.loop`) start a target this way, and they and the
in-process :class:`~hapticbox.host.rig.Rig` listen on a :func:`free_port`:

* the child runs ``COMMAND ARGS``: ``COMMAND`` is :func:`hbox_target_command`
  (the ``hbox-target`` script beside this interpreter, else
  :func:`module_command`, ``python -m hapticbox.target.daemon``) unless the
  caller gives one. Its stdout and stderr go into one pipe, which a thread
  reads to the end (the child never blocks on a full pipe), keeping every
  line in :attr:`TargetProcess.lines`;
* it is **ready** once a line contains :data:`READY_MARKER` (the daemon's
  ``hbox-target ID: ready at …``, said once its Zenoh node is declared)
  while it is still running, within :data:`READY_TIMEOUT` (60 s). A child
  that ends first, or says nothing of the kind in time, raises the caller's
  error, ``"NAME did not start:"`` followed by its last
  :data:`TAIL_LINES` (20) lines of output (the argument parser's or the
  daemon's message on stderr among them);
* :meth:`TargetProcess.stop` sends SIGTERM (the daemon's loop ends with zero
  torque, then its node), waits :data:`STOP_TIMEOUT` (20 s), then kills
  and waits :data:`KILL_TIMEOUT` (5 s).

Nothing here imports :mod:`hapticbox.target`: the target is another process.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Final

from hapticbox.common.errors import HapticBoxError

#: a line of the target's output that contains this says it is ready
READY_MARKER: Final = "ready"
#: s to wait for the target to say it is ready
READY_TIMEOUT: Final = 60.0
#: s to wait for the target to end after SIGTERM, then after SIGKILL
STOP_TIMEOUT: Final = 20.0
KILL_TIMEOUT: Final = 5.0
#: lines of the target's output an error quotes
TAIL_LINES: Final = 20


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def module_command() -> list[str]:
    """The target daemon as a module of this interpreter: ``python -m hapticbox.target.daemon``."""
    return [sys.executable, "-m", "hapticbox.target.daemon"]


def hbox_target_command() -> list[str]:
    """The installed ``hbox-target`` script beside this interpreter, else :func:`module_command`."""
    exe = Path(sys.executable).parent / "hbox-target"
    if exe.exists():
        return [str(exe)]
    return module_command()


class TargetProcess:
    """``hbox-target`` as a child: started at once, its output read on a thread, stopped by SIGTERM.

    ``args`` follow the command (``--id``, ``--listen``, ...); ``name`` is what
    errors call it; ``error`` is the :class:`HapticBoxError` subclass
    :meth:`wait_ready` raises.
    """

    def __init__(
        self,
        args: Sequence[str],
        *,
        command: Sequence[str] | None = None,
        name: str = "hbox-target",
        error: Callable[[str], HapticBoxError] = HapticBoxError,
    ) -> None:
        self.name = name
        self.error = error
        self.argv = [*(hbox_target_command() if command is None else command), *args]
        #: every line of the child's output so far (stdout and stderr), without its newline
        self.lines: list[str] = []
        self._changed = threading.Condition()
        self._ended = False
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self._reader = threading.Thread(target=self._read, name="hbox-target-out", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        stream = self.proc.stdout
        try:
            if stream is not None:  # always: PIPE was asked for
                for line in stream:
                    with self._changed:
                        self.lines.append(line.rstrip("\n"))
                        self._changed.notify_all()
        finally:
            with self._changed:
                self._ended = True
                self._changed.notify_all()

    def wait_for(self, predicate: Callable[[str], bool], timeout: float) -> bool:
        """``True`` once a line of output satisfies ``predicate``; ``False`` if the output ends
        (the child exited) or ``timeout`` s pass first."""
        deadline = time.monotonic() + timeout
        seen = 0
        with self._changed:
            while True:
                if any(predicate(line) for line in self.lines[seen:]):
                    return True
                seen = len(self.lines)
                left = deadline - time.monotonic()
                if self._ended or left <= 0:
                    return False
                self._changed.wait(left)

    def wait_ready(self, timeout: float = READY_TIMEOUT) -> None:
        """Return once the child said it is ready and still runs; else raise ``error`` with its output."""
        if not self.wait_for(lambda line: READY_MARKER in line, timeout) or self.proc.poll() is not None:
            with self._changed:
                tail = self.lines[-TAIL_LINES:]
            raise self.error(f"{self.name} did not start:\n" + "\n".join(tail))

    def stop(self, timeout: float = STOP_TIMEOUT) -> int:
        """SIGTERM (if still running), ``timeout`` s to end, then SIGKILL; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(KILL_TIMEOUT)
        self._reader.join(KILL_TIMEOUT)
        return int(self.proc.returncode)

    def __enter__(self) -> TargetProcess:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()


def launch_target(
    args: Sequence[str],
    *,
    command: Sequence[str] | None = None,
    name: str = "hbox-target",
    error: Callable[[str], HapticBoxError] = HapticBoxError,
    timeout: float = READY_TIMEOUT,
) -> TargetProcess:
    """Start a :class:`TargetProcess` and wait until it is ready; one that is not is stopped, and
    ``error`` raised with its output."""
    target = TargetProcess(args, command=command, name=name, error=error)
    try:
        target.wait_ready(timeout)
    except BaseException:
        target.stop()
        raise
    return target
