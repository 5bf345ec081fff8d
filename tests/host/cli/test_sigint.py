"""Ctrl-C (SIGINT) ends the long-running commands with 130 wherever their main thread is.

A KeyboardInterrupt raised at a random point of the main thread is lost when it lands in a
garbage-collector or weakref callback (Python prints "Exception ignored" and goes on: ``hbox
record`` once never ended), and a handler that sets a ``threading.Event`` deadlocks when it
runs while the main thread holds that event's lock inside ``Event.wait``. Both windows are
short, so each test widens one on purpose: the command runs under a small wrapper
(:data:`STALL`) that, once armed, holds the main thread for :data:`STALL_S` s at the point in
question and says ``stalled`` on stderr; the test then sends SIGINT to the real command
process and waits, with a bound, for it to exit 130. On the code before the fix the scope
never ended (the interrupt was lost in the gc callback) and the emulator deadlocked in its
own handler; both tests then fail at the bound.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from hbox_test_io import boot_target, read_line_with

#: how long the wrapper holds the main thread once armed, s
STALL_S = 3.0
#: how long a command may take to exit after the SIGINT, s (a loaded 2-core machine)
EXIT_BOUND = 60.0

#: ``python -c STALL hbox ARGS...``: runs ``hbox ARGS`` with one stall of the main thread.
#: HBOX_TEST_STALL=gc: armed by SIGUSR1; the main thread's next garbage collection runs a gc
#: callback that sleeps (a KeyboardInterrupt raised in there is ignored by Python).
#: HBOX_TEST_STALL=lock: armed when Emulator.start returns; the main thread's next call of
#: ``_thread.allocate_lock`` or ``time.sleep`` sleeps first (Condition.wait allocates its
#: waiter while it holds the condition's lock: Event.wait's, when the main thread waits on one).
STALL = f"""
import _thread, gc, os, sys, threading, time
STALL_S = {STALL_S!r}
armed, done = [], []

def stall():
    done.append(1)
    sys.stderr.write("stalled\\n")
    sys.stderr.flush()
    end = time.monotonic() + STALL_S
    while (left := end - time.monotonic()) > 0:
        time.sleep(left)

if os.environ["HBOX_TEST_STALL"] == "gc":
    def on_gc(phase, info):
        if armed and not done and phase == "start" and threading.current_thread() is threading.main_thread():
            stall()
            gc.set_threshold(700)
    gc.callbacks.append(on_gc)

    def arm(signum, frame):
        armed.append(1)
        gc.set_threshold(1)
    import signal
    signal.signal(signal.SIGUSR1, arm)
else:
    from hapticbox.target.device.emulator import Emulator
    blocking = (_thread.allocate_lock, time.sleep)

    def profile(frame, event, arg):
        if event == "c_call" and not done and any(arg is b for b in blocking):
            sys.setprofile(None)
            stall()

    real_start = Emulator.start

    def start(self):
        real_start(self)
        sys.setprofile(profile)

    Emulator.start = start

from hapticbox.host.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _hbox_stalled(mode: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", STALL, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, HBOX_TEST_STALL=mode, PYTHONUNBUFFERED="1"),
    )


def _drain(stream: object) -> None:
    """Read (and drop) the rest of a child's output on a thread, so it never blocks on a pipe."""

    def read() -> None:
        for _ in stream:  # type: ignore[attr-defined]
            pass

    threading.Thread(target=read, daemon=True).start()


def _exit_code_after(proc: subprocess.Popen[str]) -> int:
    """SIGINT, then the exit code within :data:`EXIT_BOUND` s (else the test fails)."""
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=EXIT_BOUND)
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running {EXIT_BOUND:g} s after SIGINT (the interrupt was lost or deadlocked)")


@pytest.fixture(scope="module")
def target() -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    exe = Path(sys.executable).parent / "hbox-target"
    shared = ["--set", "loop.overrun_storm=10000", "--set", "safety.heartbeat_timeout=2.0"]
    proc = boot_target([str(exe), "--id", "sigint", "--listen", endpoint, *shared])
    try:
        yield endpoint
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)


def test_scope_ends_on_ctrl_c_that_lands_in_a_gc_callback(target: str) -> None:
    proc = _hbox_stalled("gc", "scope", "--connect", target, "--channels", "t", "--rate", "5")
    try:
        assert proc.stdout is not None
        assert proc.stderr is not None
        read_line_with(proc.stdout, "samples]", 60.0)
        _drain(proc.stdout)
        proc.send_signal(signal.SIGUSR1)  # arm: the next collection on the main thread stalls
        read_line_with(proc.stderr, "stalled", 60.0)
        code = _exit_code_after(proc)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    assert code == 130, err
    assert "Traceback" not in err, err


def test_emulate_ends_on_ctrl_c_while_its_main_thread_waits(tmp_path: Path) -> None:
    link = tmp_path / "dev"
    proc = _hbox_stalled("lock", "emulate", "--link", str(link))
    try:
        assert proc.stdout is not None
        assert proc.stderr is not None
        read_line_with(proc.stdout, "->", 60.0)
        read_line_with(proc.stderr, "stalled", 60.0)  # armed by the emulator's start
        code = _exit_code_after(proc)
        out, err = proc.stdout.read(), proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    assert code == 130, err
    assert "removed" in out  # the clean-up ran: emulator closed, counters printed
    assert not os.path.lexists(link)
    assert "Traceback" not in err, err
