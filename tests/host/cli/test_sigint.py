"""Ctrl-C (SIGINT) ends the long-running commands with 130 wherever their main thread is.

A KeyboardInterrupt raised at a random point of the main thread is lost when it lands in a
garbage-collector or weakref callback (Python prints "Exception ignored" and goes on: ``hbox
record`` once never ended), and a handler that sets a ``threading.Event`` deadlocks when it
runs while the main thread holds that event's lock inside ``Event.wait``. Both windows are
short, so each test widens one on purpose: the command runs under a small wrapper
(:data:`STALL`) that, once armed, holds the main thread at the point in question, says
``stalled`` on stderr and goes on holding it until the SIGINT has been handled there (at most
:data:`STALL_BOUND` s; a loaded machine cannot make the signal miss the window); the test then
sends SIGINT to the real command process and waits, with a bound, for it to exit 130. On the
code before the fix the scope and the teleop supervisor never ended (the interrupt was lost in
the gc callback) and the emulator and the router deadlocked in their own handlers; the tests
then fail at the bound. Every process a test starts is killed on the way out if it is still
running.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

import pytest
import zenoh
from hapticbox.common.netconfig import router_config
from hbox_test_io import boot_target, read_line_with

#: how long a command may take to exit after the SIGINT, s (a loaded 2-core machine)
EXIT_BOUND = 60.0
#: the most the wrapper holds the main thread waiting for the SIGINT, s
STALL_BOUND = 2 * EXIT_BOUND
#: every target here boots with room for a loaded 2-core machine (not a timing test)
ROOMY = ("--set", "loop.overrun_storm=10000", "--set", "safety.heartbeat_timeout=2.0")

#: ``python -c STALL hbox ARGS...``: runs ``hbox ARGS`` with one stall of the main thread, which
#: lasts until a SIGINT has been handled in it (or :data:`STALL_BOUND` s). The SIGINT goes
#: through the wrapper's ``relay``, which notes it and runs the handler the command set (Python's
#: own, raising KeyboardInterrupt, when the command set none), in the stall.
#: HBOX_TEST_STALL=gc: armed by SIGUSR1; the main thread's next garbage collection runs a gc
#: callback that stalls (a KeyboardInterrupt raised in there is ignored by Python).
#: HBOX_TEST_STALL=lock: armed when the function HBOX_TEST_STALL_AFTER (``module:name``)
#: returns; the main thread's next call of ``_thread.allocate_lock`` or ``time.sleep`` stalls
#: first (Condition.wait allocates its waiter while it holds the condition's lock: Event.wait's,
#: when the main thread waits on one).
STALL = f"""
import _thread, gc, importlib, os, signal, sys, threading, time
STALL_BOUND = {STALL_BOUND!r}
armed, done, arrived = [], [], []
handler = [signal.getsignal(signal.SIGINT)]
real_signal = signal.signal

def relay(signum, frame):
    arrived.append(signum)
    h = handler[0]
    if h == signal.SIG_DFL:
        real_signal(signum, h)
        os.kill(os.getpid(), signum)
    elif callable(h):
        h(signum, frame)

def set_signal(signum, h):
    if signum != signal.SIGINT:
        return real_signal(signum, h)
    old, handler[0] = handler[0], h
    return old

real_signal(signal.SIGINT, relay)
signal.signal = set_signal

def stall():
    done.append(1)
    sys.stderr.write("stalled\\n")
    sys.stderr.flush()
    end = time.monotonic() + STALL_BOUND
    while not arrived and (left := end - time.monotonic()) > 0:
        time.sleep(min(0.01, left))  # the SIGINT's handler runs in here

if os.environ["HBOX_TEST_STALL"] == "gc":
    def on_gc(phase, info):
        if armed and not done and phase == "start" and threading.current_thread() is threading.main_thread():
            gc.set_threshold(*thresholds)
            stall()
    gc.callbacks.append(on_gc)
    thresholds = gc.get_threshold()

    def arm(signum, frame):
        armed.append(1)
        gc.set_threshold(1, 10**6, 10**6)  # a young collection at each allocation, no full ones
    real_signal(signal.SIGUSR1, arm)
else:
    blocking = (_thread.allocate_lock, time.sleep)

    def profile(frame, event, arg):
        if event == "c_call" and not done and any(arg is b for b in blocking):
            sys.setprofile(None)
            stall()

    module, name = os.environ["HBOX_TEST_STALL_AFTER"].split(":")
    owner = importlib.import_module(module)
    *path, name = name.split(".")
    for part in path:
        owner = getattr(owner, part)
    real = getattr(owner, name)

    def after(*args, **kwargs):
        result = real(*args, **kwargs)
        sys.setprofile(profile)
        return result

    setattr(owner, name, after)

from hapticbox.host.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _hbox_stalled(mode: str, *args: str, after: str = "") -> subprocess.Popen[str]:
    env = dict(os.environ, HBOX_TEST_STALL=mode, HBOX_TEST_STALL_AFTER=after, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-c", STALL, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _collect(stream: IO[str]) -> Callable[[], str]:
    """The rest of a child's output, read on a thread (so the child never blocks on a full pipe);
    the function returned waits (bounded) for the end of the stream and gives what was read."""
    lines: list[str] = []

    def read() -> None:
        try:
            for line in stream:
                lines.append(line)
        except (OSError, ValueError):  # closed under us
            pass

    reader = threading.Thread(target=read, daemon=True)
    reader.start()

    def rest() -> str:
        reader.join(timeout=30)
        return "".join(lines)

    return rest


def _end(proc: subprocess.Popen[str], sig: int | None = None) -> None:
    """``sig`` (if any) and a bounded wait; a process still running then is killed."""
    try:
        if sig is not None and proc.poll() is None:
            proc.send_signal(sig)
            proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        pass
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


def _exit_code_after(proc: subprocess.Popen[str]) -> int:
    """SIGINT, then the exit code within :data:`EXIT_BOUND` s (else the test fails)."""
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=EXIT_BOUND)
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running {EXIT_BOUND:g} s after SIGINT (the interrupt was lost or deadlocked)")


def _streams(proc: subprocess.Popen[str]) -> tuple[IO[str], IO[str]]:
    assert proc.stdout is not None
    assert proc.stderr is not None
    return proc.stdout, proc.stderr


@pytest.fixture(scope="module")
def target() -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    exe = Path(sys.executable).parent / "hbox-target"
    proc = boot_target([str(exe), "--id", "sigint", "--listen", endpoint, *ROOMY])
    try:
        yield endpoint
    finally:
        _end(proc, signal.SIGTERM)


def test_scope_ends_on_ctrl_c_that_lands_in_a_gc_callback(target: str) -> None:
    proc = _hbox_stalled("gc", "scope", "--connect", target, "--channels", "t", "--rate", "5")
    try:
        out, err = _streams(proc)
        read_line_with(out, "samples]", 60.0)
        _collect(out)
        proc.send_signal(signal.SIGUSR1)  # arm: the next collection on the main thread stalls
        read_line_with(err, "stalled", 60.0)
        code = _exit_code_after(proc)
        errors = err.read()
    finally:
        _end(proc)
    assert code == 130, errors
    assert "Traceback" not in errors, errors


def test_start_stops_the_motor_on_ctrl_c_that_lands_in_a_gc_callback(target: str) -> None:
    """`hbox start` commands torque: its Ctrl-C must stop the target and end 130 even when the
    signal lands in a gc callback (a KeyboardInterrupt raised there is lost)."""
    proc = _hbox_stalled("gc", "start", "--connect", target)
    try:
        out, err = _streams(proc)
        read_line_with(out, "Ctrl-C to stop", 60.0)
        rest = _collect(out)
        proc.send_signal(signal.SIGUSR1)  # arm: the next collection on the main thread stalls
        read_line_with(err, "stalled", 60.0)
        code = _exit_code_after(proc)
        printed = rest()
        errors = err.read()
    finally:
        _end(proc)
    assert code == 130, errors
    assert "Traceback" not in errors, errors
    assert "stopped (" in printed, printed  # the STOP went out before the exit


def test_emulate_ends_on_ctrl_c_while_its_main_thread_waits(tmp_path: Path) -> None:
    link = tmp_path / "dev"
    proc = _hbox_stalled(
        "lock", "emulate", "--link", str(link), after="hapticbox.target.device.emulator:Emulator.start"
    )
    try:
        out, err = _streams(proc)
        read_line_with(out, "->", 60.0)
        read_line_with(err, "stalled", 60.0)  # armed by the emulator's start
        code = _exit_code_after(proc)
        printed, errors = out.read(), err.read()
    finally:
        _end(proc)
    assert code == 130, errors
    assert "removed" in printed  # the clean-up ran: emulator closed, counters printed
    assert not os.path.lexists(link)
    assert "Traceback" not in errors, errors


def test_router_ends_on_ctrl_c_while_its_main_thread_waits() -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    # armed once the router has its endpoints, just before it waits for the signal
    proc = _hbox_stalled(
        "lock", "router", "--listen", endpoint, after="hapticbox.common.netconfig:endpoints_of"
    )
    try:
        out, err = _streams(proc)
        read_line_with(err, "stalled", 60.0)
        code = _exit_code_after(proc)
        printed, errors = out.read(), err.read()
    finally:
        _end(proc)
    assert code == 130, errors
    assert "listening on" in printed
    assert "Traceback" not in errors, errors


# --- hbox teleop: two targets behind a router on loopback (multicast scouting off) -----------
LEAD, FOLL = "sigint-lead", "sigint-foll"


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    session = zenoh.open(router_config([endpoint]))
    conf = tmp_path_factory.mktemp("zenoh") / "client.json5"
    conf.write_text(
        f'{{mode: "client", connect: {{endpoints: ["{endpoint}"]}}, listen: {{endpoints: []}},'
        " scouting: {multicast: {enabled: false}}}"
    )
    exe = Path(sys.executable).parent / "hbox-target"
    procs: list[subprocess.Popen[str]] = []
    try:
        for device_id in (LEAD, FOLL):
            procs.append(boot_target([str(exe), "--id", device_id, "--zenoh", str(conf), *ROOMY]))
        yield endpoint
    finally:
        for proc in procs:
            _end(proc, signal.SIGTERM)
        session.close()  # type: ignore[no-untyped-call]


def test_teleop_stops_both_on_ctrl_c_that_lands_in_a_gc_callback(pair: str) -> None:
    proc = _hbox_stalled("gc", "teleop", LEAD, FOLL, "--connect", pair)
    try:
        out, err = _streams(proc)
        seen = [read_line_with(out, "started", 60.0), read_line_with(out, f"{LEAD}: running", 60.0)]
        rest = _collect(out)
        proc.send_signal(signal.SIGUSR1)  # arm: the next collection on the main thread stalls
        read_line_with(err, "stalled", 60.0)
        code = _exit_code_after(proc)
        errors = err.read()
        printed = "".join(seen) + rest()
    finally:
        _end(proc)
    assert code == 130, printed + errors
    assert f"{LEAD}: stopped" in printed, printed  # the clean-up ran: both stopped and released
    assert f"{FOLL}: stopped" in printed, printed
    assert "Traceback" not in errors, errors
