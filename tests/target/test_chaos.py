"""Chaos (issue 14, BENCHMARKS.md "Robustness"): real processes killed, stopped and restarted.

Every case runs ``hbox-target`` (and ``hbox`` or ``hbox router``) as its own process on a
loopback port, multicast scouting off, and waits on events (a line, a status, a telemetry
count, a liveliness DELETE) with generous bounds, never on a bare sleep. Process-group kills
run :data:`GROUP_RUNS` times (``HBOX_CHAOS_RUNS``, default 5; the documented full count is 50:
``HBOX_CHAOS_RUNS=50 pytest tests/target/test_chaos.py -k group``).
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.messages import Event, Status, TelemetryBatch
from hapticbox.common.netconfig import host_config
from hapticbox.common.params import ParameterSet
from hapticbox.host.client import HostClient
from hapticbox.host.recording import load
from hapticbox.target.loop.process import SHM_DIR
from hbox_test_io import read_line_with

BIN = Path(sys.executable).parent
TARGET_EXE = BIN / "hbox-target"
HBOX_EXE = BIN / "hbox"
ID = "chaos"
READY_BOUND = 60.0
EXIT_BOUND = 20.0
GROUP_RUNS = int(os.environ.get("HBOX_CHAOS_RUNS", "5"))
#: a spring pulling the held knob 0.5 rad away: while running the torque is well above zero
SET_VALUES = {"environment.stiffness": 5.0, "environment.rest_angle": 0.5}

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(predicate: Callable[[], bool], timeout: float, step: float = 0.02) -> bool:
    """Poll ``predicate`` on an Event's wait (bounded); its last value."""
    deadline = time.monotonic() + timeout
    tick = threading.Event()
    while not predicate():
        if time.monotonic() > deadline:
            return predicate()
        tick.wait(step)
    return True


def _segments(pid: int) -> list[str]:
    return sorted(p.name for p in SHM_DIR.glob(f"hbox-{pid}-*"))


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _is_loop(pid: int) -> bool:
    try:
        return b"resource_tracker" not in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in status


class Target:
    """``hbox-target --id chaos`` on a fresh loopback port (or as a client of a router)."""

    def __init__(
        self, tmp: Path, *, new_session: bool = False, zenoh: Path | None = None, values: bool = True
    ) -> None:
        self.endpoint = f"tcp/127.0.0.1:{_free_port()}"
        args = [str(TARGET_EXE), "--id", ID]
        if values:
            pset = ParameterSet.default().with_values(SET_VALUES)
            (tmp / "chaos.toml").write_text(pset.to_toml())
            args += ["--params", str(tmp / "chaos.toml")]
        args += ["--zenoh", str(zenoh)] if zenoh is not None else ["--listen", self.endpoint]
        self.proc = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=new_session
        )
        assert self.proc.stdout is not None
        self.stdout = self.proc.stdout
        read_line_with(self.stdout, "ready", READY_BOUND)
        self.pid = self.proc.pid
        loops = [c for c in _children(self.pid) if _is_loop(c)]
        assert loops, f"no loop process among {_children(self.pid)}"
        self.loop_pid = loops[0]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(EXIT_BOUND)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(EXIT_BOUND)
        with contextlib.suppress(OSError):
            os.kill(self.loop_pid, signal.SIGKILL)


@pytest.fixture
def target(tmp_path: Path) -> Iterator[Target]:
    t = Target(tmp_path)
    yield t
    t.close()


@pytest.fixture
def observer(target: Target) -> Iterator[HostClient]:
    with HostClient(host_config(connect=[target.endpoint]), host_id="chaos-observer") as c:
        yield c


class Watch:
    """Statuses and telemetry of the target, as they arrive (zenoh threads)."""

    def __init__(self, client: HostClient) -> None:
        self.lock = threading.Lock()
        self.statuses: list[tuple[float, Status]] = []
        self.batches: list[tuple[float, TelemetryBatch]] = []
        self.events: list[Event] = []
        client.subscribe_status(ID, self._on_status)
        client.subscribe_telemetry(ID, self._on_batch)
        client.subscribe_events(ID, self._on_event)

    def _on_status(self, s: Status) -> None:
        with self.lock:
            self.statuses.append((time.monotonic(), s))

    def _on_batch(self, b: TelemetryBatch) -> None:
        with self.lock:
            self.batches.append((time.monotonic(), b))

    def _on_event(self, e: Event) -> None:
        with self.lock:
            self.events.append(e)

    def state(self) -> str:
        with self.lock:
            return self.statuses[-1][1].state if self.statuses else ""

    def n_status(self) -> int:
        with self.lock:
            return len(self.statuses)

    def n_batches(self) -> int:
        with self.lock:
            return len(self.batches)

    def last_tau(self) -> float:
        with self.lock:
            if not self.batches:
                return float("nan")
            return float(np.abs(self.batches[-1][1].channels["tau_out"][-1]))

    def gaps(self, since: int = 0) -> list[tuple[int, int]]:
        """(expected seq, got seq) of every batch that did not start where the last ended."""
        with self.lock:
            batches = [b for _, b in self.batches[since:]]
        out = []
        for prev, b in itertools.pairwise(batches):
            if b.seq != prev.seq + prev.n:
                out.append((prev.seq + prev.n, b.seq))
        return out


def _hbox(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [str(HBOX_EXE), *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def test_kill9_of_the_host_holding_heartbeats_zeroes_the_torque(target: Target, observer: HostClient) -> None:
    """The watchdog (heartbeat_timeout 0.5 s, stop_ramp 0.1 s) stops a target whose host died."""
    watch = Watch(observer)
    host = _hbox("start", ID, "--connect", target.endpoint)
    try:
        assert host.stdout is not None
        read_line_with(host.stdout, "start sent", 30.0)
        assert _wait(lambda: watch.state() == "running" and watch.last_tau() > 0.1, 10.0), watch.statuses[-1:]
        host.kill()
        killed = time.monotonic()
        host.wait(EXIT_BOUND)
        # heartbeat timeout + ramp + a tick is 0.6 s; the bound adds status and telemetry latency
        assert _wait(lambda: watch.state() in ("stopping", "idle"), 0.6 + 2.0), watch.state()
        assert _wait(lambda: watch.last_tau() == 0.0, 0.6 + 2.0), watch.last_tau()
        took = time.monotonic() - killed
        assert _wait(lambda: watch.state() == "idle", 5.0)
        assert took < 2.6
    finally:
        if host.poll() is None:
            host.kill()
            host.wait(EXIT_BOUND)


def test_kill9_of_hbox_record_leaves_a_file_readable_to_its_last_flush(
    target: Target, observer: HostClient, tmp_path: Path
) -> None:
    watch = Watch(observer)
    out = tmp_path / "run.h5"
    rec = _hbox("record", ID, "--seconds", "60", "-o", str(out), "--connect", target.endpoint)
    try:
        assert rec.stdout is not None
        read_line_with(rec.stdout, "recording", 30.0)
        start = watch.n_batches()
        # 100 batches (about 1 s of telemetry) after it said it records: several 100 ms flushes
        assert _wait(lambda: watch.n_batches() >= start + 100, 20.0)
        rec.kill()
        rec.wait(EXIT_BOUND)
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait(EXIT_BOUND)
    r = load(out)
    seq = np.asarray(r.seq)
    assert len(seq) >= 100, len(seq)  # at least the flushes before the kill
    assert np.all(np.diff(seq) == 1), "the samples up to the last flush are contiguous"
    assert r.lost == 0


def test_kill9_of_the_loop_process_ends_the_daemon_and_hosts_see_no_target(target: Target) -> None:
    os.kill(target.loop_pid, signal.SIGKILL)
    out, _ = target.proc.communicate(timeout=EXIT_BOUND)
    assert target.proc.returncode == 1, out
    assert "error: the loop process died" in out
    t0 = time.monotonic()
    status = subprocess.run(
        [str(HBOX_EXE), "status", ID, "--connect", target.endpoint],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert status.returncode != 0, status.stdout
    assert time.monotonic() - t0 < 15.0
    text = (status.stdout + status.stderr).lower()
    assert any(w in text for w in ("no target", "not found", "gone", "cannot", "no status")), text
    assert _segments(target.pid) == []


def test_kill9_of_the_daemon_is_seen_by_a_host_within_2_s(target: Target, observer: HostClient) -> None:
    gone = threading.Event()
    sub = observer.watch_liveliness(ID, lambda _id: gone.set())
    assert _wait(lambda: sub.received >= 1, 10.0), "the target's liveliness token was never seen"
    target.proc.kill()
    t0 = time.monotonic()
    assert gone.wait(2.0), "no liveliness DELETE within 2 s of the kill"
    took = time.monotonic() - t0
    target.proc.wait(EXIT_BOUND)
    # the loop process dies with its parent (PR_SET_PDEATHSIG)
    assert _wait(lambda: not _alive(target.loop_pid), 5.0)
    assert took < 2.0


def test_sigstop_of_the_daemon_silences_status_and_sigcont_recovers(
    target: Target, observer: HostClient
) -> None:
    watch = Watch(observer)
    assert _wait(lambda: watch.n_status() >= 3, 10.0)
    os.kill(target.pid, signal.SIGSTOP)
    try:
        stopped_at = watch.n_status()
        # no status for 1 s while stopped (one in flight may still land)
        threading.Event().wait(1.0)
        assert watch.n_status() <= stopped_at + 1
    finally:
        os.kill(target.pid, signal.SIGCONT)
    resumed = watch.n_status()
    assert _wait(lambda: watch.n_status() >= resumed + 5, 10.0), "no status after SIGCONT"
    with watch.lock:
        last = watch.statuses[-1][1]
        events = list(watch.events)
    stalled = "loop process stalled" in last.faults or any(e.detail == "loop process stalled" for e in events)
    # either it recovered (the loop ticking, the daemon alive) or it reported a stall
    assert stalled or (target.proc.poll() is None and last.loop.ticks > 0), (last, events)


_ORDERS = ("group", "loop-then-daemon", "daemon-then-loop", "tracker-then-group")


def _kill_in_order(t: Target, order: str) -> list[int]:
    pids = [t.pid, *_children(t.pid)]
    if order == "group":
        os.killpg(t.pid, signal.SIGKILL)
    elif order == "loop-then-daemon":
        os.kill(t.loop_pid, signal.SIGKILL)
        os.kill(t.pid, signal.SIGKILL)
    elif order == "daemon-then-loop":
        os.kill(t.pid, signal.SIGKILL)
        with contextlib.suppress(ProcessLookupError):
            os.kill(t.loop_pid, signal.SIGKILL)
    else:
        for c in pids[1:]:
            if c != t.loop_pid:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(c, signal.SIGKILL)
        os.killpg(t.pid, signal.SIGKILL)
    return pids


def test_process_group_kills_in_several_orders_leave_nothing_behind(tmp_path: Path) -> None:
    killed: list[int] = []
    for run in range(GROUP_RUNS):
        order = _ORDERS[run % len(_ORDERS)]
        t = Target(tmp_path, new_session=True, values=False)
        try:
            # the stale segments of the previous runs' targets were removed at this start
            assert [p for p in killed if _segments(p)] == []
            pids = _kill_in_order(t, order)
            t.proc.wait(EXIT_BOUND)
            assert _wait(lambda p=pids: not any(_alive(x) for x in p), 10.0), (order, pids)  # type: ignore[misc]
            killed.append(t.pid)
        finally:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(t.pid, signal.SIGKILL)
            t.close()
    last = Target(tmp_path, values=False)  # removes whatever the last kill left
    try:
        assert [p for p in killed if _segments(p)] == []
    finally:
        last.close()
        assert last.proc.returncode == 0
        assert _segments(last.pid) == []


def test_a_router_killed_and_restarted_on_its_port_resumes_telemetry_with_one_gap(tmp_path: Path) -> None:
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    client_cfg = tmp_path / "client.json5"
    client_cfg.write_text(
        '{mode: "client", connect: {endpoints: ["' + endpoint + '"]}, listen: {endpoints: []},'
        " scouting: {multicast: {enabled: false}}, transport: {link: {tx: {lease: 2000}}}}"
    )

    def router() -> subprocess.Popen[str]:
        p = _hbox("router", "--listen", endpoint)
        assert p.stdout is not None
        read_line_with(p.stdout, "listening", 30.0)
        return p

    r = router()
    t: Target | None = None
    try:
        t = Target(tmp_path, zenoh=client_cfg, values=False)
        with HostClient(host_config(client_cfg), host_id="chaos-router") as c:
            watch = Watch(c)
            assert _wait(lambda: watch.n_batches() >= 50, 20.0), "no telemetry through the router"
            r.kill()
            r.wait(EXIT_BOUND)
            before = watch.n_batches()
            threading.Event().wait(0.5)  # the router stays down a moment: telemetry is lost
            r = router()
            assert _wait(lambda: watch.n_batches() >= before + 100, 30.0), "telemetry did not resume"
            gaps = watch.gaps()
            assert t.proc.poll() is None
            assert len(gaps) == 1, gaps
            assert gaps[0][1] > gaps[0][0]
    finally:
        if t is not None:
            t.close()
        r.kill()
        r.wait(EXIT_BOUND)
