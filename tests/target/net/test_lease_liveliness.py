"""The control lease follows its holder's zenoh session: a killed holder loses it at once.

A real target (TargetDaemon with its loop on a thread, on a real TargetNode) on
loopback; the holder is a real host *process* (a HostClient) killed with SIGKILL.
Its liveliness token ``hbox/<id>/host/<host>/<zid>`` goes with its connection, the
target sees the DELETE and releases the lease with an event, and a second host takes
it without ``--force``. The lapse by silence (2 s) publishes no event at all, so the
event's text says which of the two released it.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import textwrap
import threading
from collections.abc import Iterator

import pytest
import zenoh
from hapticbox.common.messages import Command, CommandKind, Event
from hapticbox.common.netconfig import host_config, target_config
from hapticbox.common.params import ParameterSet
from hapticbox.host.client import HostClient
from hapticbox.target.loop.loop import STOP
from hapticbox.target.net import TargetNode
from hapticbox.target.service import LEASE_TERM, TargetDaemon
from hbox_test_io import read_line_with

from .conftest import endpoint, free_port, wait_until

BOUND = 10.0  # s, generous upper bound of every wait (each takes ms when the machine is idle)
#: s, bound of a holder process's first line: a Python start and hapticbox's imports, which took
#: over 10 s for two processes at once on a loaded 2-core machine (a run saw no line in 10 s)
START_BOUND = 30.0

RUNNER = textwrap.dedent(
    """
    import sys
    from hapticbox.common.netconfig import host_config
    from hapticbox.host.client import HostClient

    client = HostClient(host_config(connect=[sys.argv[1]]), host_id=sys.argv[2])
    client.command(sys.argv[3], "start")  # takes the lease and runs the loop
    client.start_heartbeat(sys.argv[3])
    print("running", flush=True)
    sys.stdin.read()  # until killed
    """
)

HOLDER = textwrap.dedent(
    """
    import sys
    from hapticbox.common.netconfig import host_config
    from hapticbox.host.client import HostClient

    client = HostClient(host_config(connect=[sys.argv[1]]), host_id=sys.argv[2])
    reply = client.command(sys.argv[3], "heartbeat")  # takes the lease
    print("held", reply.ok, client._session.zid(), flush=True)
    sys.stdin.read()  # until killed
    """
)


class Box:
    """A real target daemon (loop on a thread) served by a real TargetNode on its own port."""

    def __init__(self, device_id: str = "lease1", pset: ParameterSet | None = None) -> None:
        self.port = free_port()
        self.daemon = TargetDaemon(device_id, pset or ParameterSet.default(), realtime=False, in_process=True)
        self.events: queue.SimpleQueue[Event] = queue.SimpleQueue()
        self.seen: list[Event] = []
        self.session = zenoh.open(target_config(listen=endpoint(self.port)))
        self.node = TargetNode(self.session, device_id, self.daemon)
        self.daemon.publish_event = self._event
        self.daemon.start()

    def _event(self, event: Event) -> None:
        self.seen.append(event)
        self.events.put(event)

    def wait_event(self, kind: str, text: str, timeout: float = BOUND) -> Event:
        deadline = threading.Event()
        timer = threading.Timer(timeout, deadline.set)
        timer.start()
        try:
            while not deadline.is_set():
                try:
                    e = self.events.get(timeout=0.05)
                except queue.Empty:
                    continue
                if e.kind == kind and text in e.detail:
                    return e
        finally:
            timer.cancel()
        raise AssertionError(f"no {kind} event with {text!r} within {timeout} s: {self.seen}")

    def close(self) -> None:
        self.node.close()
        self.session.close()  # type: ignore[no-untyped-call]
        self.daemon.close()


@pytest.fixture
def box() -> Iterator[Box]:
    b = Box()
    yield b
    b.close()


def _holder(box: Box, host_id: str, script: str = HOLDER) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-c", script, endpoint(box.port), host_id, box.daemon.device_id],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    return proc


def test_a_killed_holder_process_loses_the_lease_at_once(box: Box) -> None:
    proc = _holder(box, "alice")
    try:
        line = read_line_with(proc.stdout, "held", START_BOUND)  # type: ignore[arg-type]
        assert line.split()[1] == "True", line
        zid = line.split()[2]
        assert box.daemon.owner() == "alice"
        # the target knows the holder's session by its token
        assert wait_until(lambda: box.node._host_sessions.get("alice") == {zid}, BOUND)
        # a second host is refused while alice holds it
        with HostClient(host_config(connect=[endpoint(box.port)]), host_id="bob") as bob:
            refused = bob.command(box.daemon.device_id, CommandKind.HEARTBEAT, check=False)
            assert not refused.ok
            assert "alice holds the control lease" in refused.message
            proc.send_signal(signal.SIGKILL)
            proc.wait(BOUND)
            gone = box.wait_event("lease", "alice lost the control lease: its session is gone")
            assert box.daemon.owner() == ""
            assert box.node.stats.hosts_gone == 1
            # bob takes it without --force, long before it could have lapsed by silence
            taken = bob.command(box.daemon.device_id, CommandKind.HEARTBEAT)
            assert taken.ok
            assert box.daemon.owner() == "bob"
            box.wait_event("lease", "bob took the control lease")
            assert gone.kind == "lease"
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(BOUND)


def test_one_of_two_sessions_of_a_host_going_keeps_the_lease(box: Box) -> None:
    """`hbox set` in a second terminal is the same host id: its exit must not end the lease that
    `hbox start` holds. The lease goes with the host's *last* session."""
    first = _holder(box, "carol")
    second = _holder(box, "carol")
    try:
        zids = {read_line_with(p.stdout, "held", START_BOUND).split()[2] for p in (first, second)}  # type: ignore[arg-type]
        assert wait_until(lambda: box.node._host_sessions.get("carol") == zids, BOUND)
        second.send_signal(signal.SIGKILL)
        second.wait(BOUND)
        assert wait_until(lambda: len(box.node._host_sessions.get("carol", ())) == 1, BOUND)
        assert box.daemon.owner() == "carol"
        assert box.node.stats.hosts_gone == 0
        first.send_signal(signal.SIGKILL)
        first.wait(BOUND)
        box.wait_event("lease", "carol lost the control lease: its session is gone")
        assert box.daemon.owner() == ""
    finally:
        for p in (first, second):
            if p.poll() is None:
                p.kill()
            p.wait(BOUND)


def test_a_host_without_a_token_still_loses_the_lease_by_silence_only(box: Box) -> None:
    """A raw client that declares no token (schema-2 hosts): nothing releases early; the lease
    lapses LEASE_TERM after its last word, and another host's going changes nothing."""
    with HostClient(host_config(connect=[endpoint(box.port)]), host_id="dave") as other:
        other.command(box.daemon.device_id, CommandKind.HEARTBEAT)  # dave's token, then the lease
        box.daemon.command(Command(CommandKind.HEARTBEAT, "erin", 1, force=True))  # erin: no token
        assert box.daemon.owner() == "erin"
    # dave's session is gone: its token goes, and the lease, erin's, stays
    assert wait_until(lambda: box.node.stats.hosts_gone == 1, BOUND)
    assert box.daemon.owner() == "erin"
    assert not [e for e in box.seen if "lost the control lease" in e.detail]
    assert LEASE_TERM >= 2.0


@pytest.mark.parametrize("watchdog", [True, False])
def test_a_killed_holder_of_a_running_loop_stops_it_unless_stand_alone(watchdog: bool) -> None:
    """A freed lease must not hand a running motor to the next host: with the watchdog on, the
    loop is stopped with the release (the watchdog would stop it anyway: its timeout here is
    30 s, so the stop below is the release's). With the watchdog off (hbox start --detach) the
    run goes on."""
    pset = ParameterSet.default().with_values(
        {"safety.heartbeat_timeout": 30.0} if watchdog else {"safety.watchdog": False}
    )
    box = Box("lease2", pset)
    proc = _holder(box, "alice", RUNNER)
    try:
        read_line_with(proc.stdout, "running", START_BOUND)  # type: ignore[arg-type]
        assert wait_until(lambda: box.daemon.status().state == "running", BOUND)
        control = box.daemon.loop.control
        assert control is not None
        stops = control.slots[STOP]
        proc.send_signal(signal.SIGKILL)
        proc.wait(BOUND)
        gone = box.wait_event("lease", "alice lost the control lease: its session is gone")
        assert box.daemon.owner() == ""
        if watchdog:
            assert gone.detail.endswith("stopping the loop (nobody feeds its watchdog)")
            assert control.slots[STOP] == stops + 1
            assert wait_until(lambda: box.daemon.status().state == "idle", BOUND)
            assert not [e for e in box.seen if e.kind == "watchdog"]
        else:
            assert gone.detail.endswith("its session is gone")
            assert control.slots[STOP] == stops
            assert box.daemon.status().state == "running"
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(BOUND)
        box.close()
