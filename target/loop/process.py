"""The loop in its own process, so no other Python thread can hold its GIL.

CPython's GIL switch interval is 5 ms: in one process, a Zenoh callback or a
publisher thread running bytecode can delay the loop by that much. So the
daemon runs :class:`~hapticbox.target.loop.loop.Loop` in a child process
(started with ``spawn``: a fresh interpreter with no Zenoh threads), and the
two share one memory segment::

    [ LoopControl: CONTROL_SLOTS float64 ] [ TelemetryRing: header + rows ] [ TeleopPort ]
    [ DeviceEvents ]

(the teleoperation port: this side's state and the peer's, two seqlock slots; see
:mod:`hapticbox.target.teleop.slot`; the device's events, a fixed ring of codes and numbers
that a backend with a ``device_events`` ring writes on the tick, see
:mod:`hapticbox.target.device.events`: :meth:`LoopProcess.device_events` reads it here, off
the tick, and :attr:`LoopProcess.device_info` adds the last device watchdog trip's figures).

Commands (start, stop, reset, e-stop, heartbeat, exit) are counters the
parent bumps and the loop reads at each tick; telemetry rows are written by
the loop and drained by the parent. A deploy goes through a pipe, to a
thread in the child that validates and compiles the set off the tick and
hands it to the loop's single-slot mailbox; so do the questions asked off the
tick (statistics, why the device faulted) and the device-watchdog drill (that
thread stores a count the device's commit reads: :func:`drill_watchdog`).

In the child, before the loop starts: the GIL switch interval drops from
CPython's 5 ms to :data:`SWITCH_INTERVAL` (100 µs), so a deploy being
compiled on the second thread delays a tick by about that much at most
instead of up to 5 ms; and the process's memory is locked (``mlockall``
current and future), so no tick waits on a page brought back from disk.
Both are reported with the clock's settings.

If the parent dies, the child gets SIGTERM (``PR_SET_PDEATHSIG``) and ends
its loop with the outputs safe; if the child dies, the parent sees it
(:meth:`LoopProcess.alive`).

The segment is named ``hbox-<parent pid>-<random>`` (``/dev/shm`` on Linux).
The parent unlinks it on close; a process group killed with SIGKILL cannot, so
each new :class:`LoopProcess` first removes the segments of this user whose
parent is gone (:func:`remove_stale_segments`).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import multiprocessing
import multiprocessing.connection
import os
import secrets
import signal
import sys
import threading
import time
from multiprocessing import shared_memory
from pathlib import Path
from typing import Any, Final, cast

from hapticbox.common.errors import (
    DeviceStateError,
    FieldError,
    LoopProcessDiedError,
    LoopProcessError,
    ParameterError,
)
from hapticbox.common.params import ParameterSet
from hapticbox.target.device import registry
from hapticbox.target.device.base import Device, DeviceInfo
from hapticbox.target.device.events import EVENT_BYTES, WATCHDOG, DeviceEvent, DeviceEvents
from hapticbox.target.loop.loop import CONTROL_SLOTS, Loop, LoopControl
from hapticbox.target.loop.telemetry import TelemetryRing, ring_bytes
from hapticbox.target.teleop.slot import PORT_BYTES, TeleopPort

_CONTROL_BYTES = 8 * CONTROL_SLOTS
#: the loop process's GIL switch interval, s (CPython's default is 5 ms)
SWITCH_INTERVAL = 100e-6
_MCL_CURRENT, _MCL_FUTURE = 1, 2


#: where POSIX shared memory lives on Linux, and the prefix of this module's segments
SHM_DIR = Path("/dev/shm")
SEGMENT_PREFIX = "hbox-"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale_segments(directory: Path = SHM_DIR) -> list[str]:
    """Unlink this user's loop segments whose creating process is gone; their names.

    A segment is ``hbox-<pid>-<hex>``; one is stale when no process ``pid`` exists (a pid
    reused by another process keeps its segment: never remove one that may be in use).
    """
    removed: list[str] = []
    uid = os.getuid()
    try:
        entries = list(directory.iterdir())
    except OSError:
        return removed
    for path in entries:
        parts = path.name.split("-")
        if len(parts) != 3 or path.name[: len(SEGMENT_PREFIX)] != SEGMENT_PREFIX or not parts[1].isdigit():
            continue
        try:
            if path.lstat().st_uid != uid or _pid_alive(int(parts[1])):
                continue
            path.unlink()
        except OSError:
            continue
        removed.append(path.name)
    return removed


def device_fault_detail(device: Device) -> str:
    """Why ``device`` is in fault, in its own words and figures when the backend gives them
    (``fault_detail()``, e.g. the serial device watchdog's zeroing time), else its
    ``fault_reason``; "" when it is not in fault. Off the tick."""
    detail = getattr(device, "fault_detail", None)
    return str(detail()) if callable(detail) else device.fault_reason


def drill_watchdog(device: Device) -> tuple[int, str]:
    """Start the device-watchdog drill on ``device`` (:meth:`Device.withhold_commands`):
    ``(periods withheld, "")``, or ``(0, why not)``. Off the tick: it only stores a count the
    device's commit reads."""
    try:
        return device.withhold_commands(), ""
    except DeviceStateError as e:
        return 0, str(e)


def with_watchdog_figures(info: DeviceInfo, events: DeviceEvents | None) -> DeviceInfo:
    """``info`` with the last device watchdog trip still in ``events`` added to its ``extra``
    (``last_watchdog_zeroed_ms``: t_zero − t_last_cmd on the device clock, ms;
    ``last_watchdog_sample``; ``device_events``: records written). Off the tick."""
    if events is None or events.count == 0:
        return info
    extra = (*info.extra, ("device_events", str(events.count)))
    wd = events.last(WATCHDOG)
    if wd is not None:
        extra += (("last_watchdog_zeroed_ms", f"{wd.a:.3f}"), ("last_watchdog_sample", str(int(wd.b))))
    return dataclasses.replace(info, extra=extra)


def _device_ring(device: Device) -> DeviceEvents | None:
    ring = getattr(device, "device_events", None)
    return ring if isinstance(ring, DeviceEvents) else None


def _set_pdeathsig() -> None:
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG


def _lock_memory() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE); what happened, for the clock's report."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            return "memory: locked (mlockall current and future)"
        return f"memory: not locked ({os.strerror(ctypes.get_errno())})"
    except (OSError, AttributeError) as e:
        return f"memory: not locked ({e})"


def _realtime_process_settings() -> list[str]:
    """Settings of the whole loop process (the clock sets those of the loop thread)."""
    sys.setswitchinterval(SWITCH_INTERVAL)
    return [f"switch interval: {sys.getswitchinterval() * 1e6:.0f} µs", _lock_memory()]


def _child(
    shm_name: str,
    capacity: int,
    toml: str,
    revision: int,
    realtime: bool,
    conn: multiprocessing.connection.Connection,
    cpu: int | None = None,
) -> None:
    _set_pdeathsig()
    shm = shared_memory.SharedMemory(name=shm_name)  # the parent owns and unlinks it
    buf = cast(memoryview, shm.buf)
    control = LoopControl(buf[:_CONTROL_BYTES], attach=True)
    ring = TelemetryRing(capacity, buf[_CONTROL_BYTES:], attach=True)
    teleop = TeleopPort(buf[_CONTROL_BYTES + ring_bytes(capacity) :], attach=True)
    pset = ParameterSet.from_toml(toml)
    try:  # the device is built and opened here, in the process that drives it
        device = registry.create(pset)
        events = _device_ring(device)
        if events is not None:  # its events go to the segment, where the daemon reads them
            events.move_to(buf[_events_offset(capacity) :])
        device.open()
        loop = Loop(
            device,
            pset,
            realtime=realtime,
            revision=revision,
            ring=ring,
            control=control,
            cpu=cpu,
            teleop=teleop,
        )
    except Exception as e:
        # field errors stay (field, message) pairs across the pipe; anything else is the device's
        errors = e.errors if isinstance(e, FieldError) else [("device", f"{type(e).__name__}: {e}")]
        with contextlib.suppress(Exception):
            conn.send(("failed", errors))
        if "device" in locals():
            with contextlib.suppress(Exception):
                device.close()
        os._exit(1)
    signal.signal(signal.SIGTERM, lambda *_: control.exit())
    signal.signal(signal.SIGINT, lambda *_: control.exit())

    def serve() -> None:  # deploys: validated and compiled here, off the tick
        while True:
            try:
                token, msg = conn.recv()  # every answer carries its request's token back
            except (EOFError, OSError):
                control.exit()
                return
            if msg[0] == "deploy":
                _, text, rev = msg
                try:
                    loop.deploy(ParameterSet.from_toml(text), rev)
                    conn.send((token, ("ok", rev, [])))
                except FieldError as e:
                    conn.send((token, ("error", rev, e.errors)))
                except Exception as e:  # anything else refuses the set too, and keeps this thread alive
                    conn.send((token, ("error", rev, [("", f"{type(e).__name__}: {e}")])))
            elif msg[0] == "device":  # why the device is in fault (e.g. its watchdog), off the tick
                conn.send((token, ("device", device_fault_detail(device))))
            elif msg[0] == "drill":  # the device-watchdog drill: a count its commit reads
                conn.send((token, ("drill", *drill_watchdog(device))))
            elif msg[0] == "stats":
                conn.send((token, ("stats", loop.stats(), loop.safety.state.name, loop.safety.fault.name)))

    extra = _realtime_process_settings() if realtime else []
    threading.Thread(target=serve, name="hbox-loop-deploy", daemon=True).start()
    try:
        loop.run(on_started=lambda: conn.send(("ready", [*loop.clock.report, *extra], device.info())))
    finally:
        loop.shutdown()
        with contextlib.suppress(Exception):
            device.close()
        with contextlib.suppress(Exception):
            conn.send(("exited", loop.stats()))
        # the loop's views over the segment are still exported: skip the finalizers
        # (nothing is left to flush; the outputs are safe and the parent unlinks)
        os._exit(0)


def _events_offset(capacity: int) -> int:
    return _CONTROL_BYTES + ring_bytes(capacity) + PORT_BYTES


#: the environment variable OpenBLAS reads its thread count from (set to 1 for the loop process)
BLAS_THREADS: Final = "OPENBLAS_NUM_THREADS"


class LoopProcess:
    """Start the loop in a child process (the set's ``[device]`` built there) and talk to it."""

    def __init__(
        self,
        pset: ParameterSet,
        *,
        revision: int = 1,
        realtime: bool = True,
        capacity: int = 1 << 15,
        cpu: int | None = None,
    ) -> None:
        self.capacity = capacity
        #: stale segments of dead targets removed before this one was made
        self.removed_segments = remove_stale_segments()
        self._shm = shared_memory.SharedMemory(
            name=f"{SEGMENT_PREFIX}{os.getpid()}-{secrets.token_hex(6)}",
            create=True,
            size=_events_offset(capacity) + EVENT_BYTES,
        )
        buf = cast(memoryview, self._shm.buf)
        self.control = LoopControl(buf[:_CONTROL_BYTES])
        self.ring = TelemetryRing(capacity, buf[_CONTROL_BYTES:])
        #: the loop's teleoperation port (the daemon's side of it)
        self.teleop: TeleopPort | None = TeleopPort(buf[_CONTROL_BYTES + ring_bytes(capacity) :])
        #: the device's events (written by the loop process's device, if it has a ring)
        self.events: DeviceEvents | None = DeviceEvents(buf[_events_offset(capacity) :])
        ctx = multiprocessing.get_context("spawn")
        self._conn, child_conn = ctx.Pipe()
        self._lock = threading.Lock()  # one request at a time on the pipe (never the loop's)
        self._token = 0  # each request's number, echoed by its answer
        #: a deploy timed out: the loop may have applied it later (the revision in force is
        #: then the loop's, see the telemetry's `revision` channel)
        self.deploy_unknown = False
        self.report: list[str] = []
        self._device_info: DeviceInfo | None = None  # what the device said of itself at start
        self._closed = False
        self.pset = pset
        self.revision = revision
        self._proc = ctx.Process(
            target=_child,
            args=(self._shm.name, capacity, pset.to_toml(), revision, realtime, child_conn, cpu),
            name="hbox-loop",
            daemon=True,
        )

    def start(self, timeout: float = 120.0) -> None:
        # one BLAS thread in the loop process unless the user chose otherwise: OpenBLAS workers
        # spin beside the real-time thread, and waking them made a steady-state Kalman filter's
        # construction (scipy's DARE) take 15 ms instead of 0.8 ms under load
        blas = os.environ.get(BLAS_THREADS)
        os.environ[BLAS_THREADS] = blas or "1"  # read by the spawned interpreter at its start
        try:
            self._proc.start()
        except BaseException:  # e.g. from a daemonic process: the segment is not left behind
            self.close()
            raise
        finally:
            if blas is None:
                os.environ.pop(BLAS_THREADS, None)
        # wait for its first word while it lives: a child that died (a crash at import, a
        # kill) is reported at once with its exit code, a slow one (a loaded machine: a 2-core
        # CI run under load 16 took 48 s to spawn and import) is given the whole bound
        deadline = time.monotonic() + timeout
        while not self._conn.poll(min(0.5, max(0.0, deadline - time.monotonic()))):
            code = self._proc.exitcode
            if code is not None:
                self.close()
                raise LoopProcessDiedError(f"loop process exited with code {code} before it was ready", code)
            if time.monotonic() >= deadline:
                self.close()
                raise LoopProcessError(f"loop process did not start within {timeout:g} s")
        try:
            msg = self._conn.recv()
        except EOFError:  # the child closed its end without a word: it died
            self._proc.join(1.0)
            code = self._proc.exitcode
            self.close()
            why = f"loop process exited with code {code} before it was ready"
            raise LoopProcessDiedError(why, code) from None
        if msg[0] == "failed":  # the set's device could not be built or opened
            self.close()
            raise ParameterError([(str(f), str(m)) for f, m in msg[1]])
        if msg[0] != "ready":
            self.close()
            raise LoopProcessError(f"loop process failed to start: {msg!r}")
        self.report = list(msg[1])
        self._device_info = msg[2]

    @property
    def device_info(self) -> DeviceInfo | None:
        """What the device says of itself (None before the loop started), with the last device
        watchdog trip's figures once there was one (:func:`with_watchdog_figures`)."""
        info = self._device_info
        return None if info is None else with_watchdog_figures(info, self.events)

    def device_events(self, since: int = 0) -> tuple[list[DeviceEvent], int, int]:
        """The device's events from sequence number ``since``: ``(events, next, lost)``
        (:meth:`~hapticbox.target.device.events.DeviceEvents.since`; nothing once closed)."""
        if self.events is None:
            return [], since, 0
        return self.events.since(since)

    def alive(self) -> bool:
        return self._proc.is_alive()

    @property
    def segment(self) -> str:
        """The shared-memory segment's name (a file in :data:`SHM_DIR` on Linux)."""
        return str(self._shm.name).lstrip("/")

    @property
    def pid(self) -> int | None:
        """The loop process's pid (None before it is started)."""
        return self._proc.pid

    def kill(self) -> None:
        """SIGKILL the loop process (it stopped ticking: it cannot be asked to stop)."""
        if self._proc.pid is not None and self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)

    def _request(self, msg: tuple[Any, ...], timeout: float) -> tuple[Any, ...]:
        # one request at a time, but never waiting forever behind another (a slow deploy)
        if not self._lock.acquire(timeout=timeout):
            raise LoopProcessError(f"the loop process is busy: {msg[0]!r} waited {timeout:g} s for the pipe")
        try:
            return self._request_locked(msg, timeout)
        finally:
            self._lock.release()

    def _request_locked(self, msg: tuple[Any, ...], timeout: float) -> tuple[Any, ...]:
        if not self.alive():
            raise LoopProcessError("the loop process is not running")
        self._token += 1
        token = self._token
        self._conn.send((token, msg))
        deadline = time.monotonic() + timeout
        while True:  # answers to earlier requests that timed out arrive late: not ours, dropped
            left = deadline - time.monotonic()
            if left <= 0 or not self._conn.poll(left):
                if msg[0] == "deploy":  # it may still be applied: the view here is now unknown
                    self.deploy_unknown = True
                raise LoopProcessError(f"the loop process did not answer {msg[0]!r} within {timeout:g} s")
            answer = self._conn.recv()
            if isinstance(answer, tuple) and len(answer) == 2 and answer[0] == token:
                reply: tuple[Any, ...] = answer[1]
                return reply

    def deploy(self, pset: ParameterSet, revision: int, timeout: float = 10.0) -> None:
        """Swap ``pset`` in at the loop's next tick; ParameterError if the loop refuses it."""
        kind, rev, errors = self._request(("deploy", pset.to_toml(), revision), timeout)
        if kind != "ok":
            raise ParameterError([(str(f), str(m)) for f, m in errors])
        self.pset = pset
        self.revision = rev

    def stats(self, timeout: float = 5.0) -> tuple[dict[str, float], str, str]:
        """The loop's statistics, safety state and fault name."""
        _, stats, state, fault = self._request(("stats",), timeout)
        return stats, state, fault

    def device_fault_reason(self, timeout: float = 2.0) -> str:
        """Why the device is in fault ("" when it is not), asked of the loop process."""
        _, reason = self._request(("device",), timeout)
        return str(reason)

    def drill_watchdog(self, timeout: float = 2.0) -> tuple[int, str]:
        """Start the device-watchdog drill in the loop process (:func:`drill_watchdog`):
        ``(periods withheld, "")`` or ``(0, why not)``."""
        _, periods, why = self._request(("drill",), timeout)
        return int(periods), str(why)

    def close(self, timeout: float = 5.0) -> None:
        """Ask the loop to exit (outputs safe), wait, then release the shared memory. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self.control.exit()
        if self._proc.pid is not None:
            self._proc.join(timeout)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout)
            if self._proc.is_alive():  # a stuck tick ignores SIGTERM: no process is left behind
                self._proc.kill()
                self._proc.join(timeout)
        with contextlib.suppress(Exception):
            self._conn.close()
        self.control = None  # type: ignore[assignment]
        self.ring = None  # type: ignore[assignment]
        self.teleop = None
        self.events = None
        import gc

        gc.collect()  # drop the numpy views over the segment before closing it
        with contextlib.suppress(BufferError, OSError):
            self._shm.close()
        with contextlib.suppress(FileNotFoundError):
            self._shm.unlink()
