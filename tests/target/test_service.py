"""The target daemon's service: a stuck loop process is noticed and killed; an e-stop never waits."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hapticbox.common.messages import Command, CommandKind, Event, Status, TelemetryBatch
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import INDEX, SafetyState
from hapticbox.host.cli.targets import format_status
from hapticbox.target.loop.process import LoopProcess
from hapticbox.target.loop.telemetry import ESTOP_AT, ESTOPS
from hapticbox.target.service import TargetDaemon


def test_a_loop_process_that_stops_ticking_is_killed_and_reported() -> None:
    daemon = TargetDaemon(
        "stall",
        ParameterSet.default().with_values({"safety.watchdog": False}),
        realtime=False,
        stall_timeout=0.5,
    )
    events: list[Event] = []
    seen = threading.Event()

    def on_event(e: Event) -> None:
        events.append(e)
        if e.detail == "loop process stalled":
            seen.set()

    daemon.publish_event = on_event
    daemon.start()
    try:
        assert isinstance(daemon.loop, LoopProcess)
        pid = daemon.loop._proc.pid
        assert pid is not None
        assert daemon.loop.alive()
        assert "loop process stalled" not in daemon.status().faults
        os.kill(pid, signal.SIGSTOP)  # a tick that never ends (SIGTERM would not help either)
        assert seen.wait(10.0), f"no stall event: {events}"
        assert daemon.stalled
        assert not daemon.loop.alive()  # killed, not left stopped with its output latched
        faults = daemon.status().faults
        assert "loop process stalled" in faults
        assert "loop process not running" in faults
    finally:
        daemon.close()


def _in_thread(fn: Any, *args: Any) -> tuple[threading.Thread, list[Any]]:
    out: list[Any] = []
    t = threading.Thread(target=lambda: out.append(fn(*args)), daemon=True)
    t.start()
    return t, out


def test_an_estop_is_taken_while_a_deploy_is_still_being_compiled() -> None:
    """Issue 14: an e-stop waited 9.5 s behind a slow deploy (one daemon lock for both)."""
    daemon = TargetDaemon("estop", ParameterSet.default(), realtime=False)
    daemon.start()
    try:
        inside, release = threading.Event(), threading.Event()
        real_deploy = daemon.loop.deploy

        def slow_deploy(pset: ParameterSet, revision: int, timeout: float = 10.0) -> None:
            inside.set()  # the deploy is in the loop's compile, and stays there until released
            release.wait(60.0)
            real_deploy(pset, revision, timeout)

        daemon.loop.deploy = slow_deploy  # type: ignore[method-assign]
        toml = ParameterSet.default().with_values({"environment.stiffness": 50.0}).to_toml()
        deployer, deployed = _in_thread(daemon.deploy, toml)
        assert inside.wait(30.0)
        header = daemon.loop.ring.header
        before = header[ESTOPS]
        t_sent = time.perf_counter()
        sender, replies = _in_thread(daemon.command, Command(CommandKind.ESTOP, "test", 1))
        sender.join(30.0)  # a command that waits for the deploy fails here, not by hanging
        assert not sender.is_alive()
        assert replies[0].ok, replies
        # the loop takes it (zero torque written) while the deploy is still held
        for _ in range(30_000):
            if header[ESTOPS] > before or release.is_set():
                break
            time.sleep(0.001)
        assert header[ESTOPS] == before + 1
        assert not release.is_set()
        assert header[ESTOP_AT] > t_sent
        # status and params answer too, from the set still in force
        params = daemon.params()
        assert params is not None
        assert params.revision == 1
        assert daemon.status().revision == 1
        release.set()
        deployer.join(30.0)
        assert deployed[0].ok, deployed
        assert deployed[0].revision == 2
        assert daemon.status().revision == 2
    finally:
        release.set()
        daemon.close()


def test_a_deployed_set_names_files_only_inside_the_data_dir(tmp_path: Path) -> None:
    """Issue 13: a set's operator CSV was a path the target opened, anywhere."""
    data = tmp_path / "data"
    data.mkdir()
    (data / "hand.csv").write_text("t,theta\n0,0\n1,0.2\n")
    (tmp_path / "secret.csv").write_text("t,theta\nprivate line\n")
    daemon = TargetDaemon("files", ParameterSet.default(), realtime=False, data_dir=data)
    daemon.start()
    try:

        def csv_set(name: str) -> str:
            return '[sim.operator]\nscript = "csv"\ncsv = "' + name + '"\n'

        for outside in (str(tmp_path / "secret.csv"), "../secret.csv", "/etc/passwd", "/dev/zero"):
            reply = daemon.deploy(csv_set(outside))
            assert not reply.ok, outside
            assert [f for f, _ in reply.errors] == ["sim.operator.csv"], reply.errors
            assert "private line" not in repr(reply)
        assert daemon.status().revision == 1  # every refusal changed nothing
        reply = daemon.deploy(csv_set("hand.csv"))
        assert reply.ok, reply
        params = daemon.params()
        assert params is not None
        assert "hand.csv" not in params.toml  # the loop got the rows, not a path
    finally:
        daemon.close()


def test_without_a_data_dir_a_deployed_set_names_no_file(tmp_path: Path) -> None:
    (tmp_path / "hand.csv").write_text("t,theta\n0,0\n1,0.2\n")
    daemon = TargetDaemon("nofiles", ParameterSet.default(), realtime=False)
    daemon.start()
    try:
        reply = daemon.deploy(f'[sim.operator]\nscript = "csv"\ncsv = "{tmp_path / "hand.csv"}"\n')
        assert not reply.ok
        assert "--data-dir" in reply.errors[0][1]
    finally:
        daemon.close()


def _cmd(kind: str, host: str, force: bool = False) -> Command:
    return Command(CommandKind(kind), host, 1, force)


def test_one_host_holds_the_control_lease_and_anyone_may_estop() -> None:
    """Issue 13: any client could deploy, command and feed the watchdog while another ran the motor."""
    daemon = TargetDaemon("lease", ParameterSet.default(), realtime=False)
    events: list[Event] = []
    daemon.publish_event = events.append
    daemon.start()
    try:
        assert daemon.owner() == ""
        assert daemon.command(_cmd("start", "alice")).ok
        assert daemon.owner() == "alice"
        assert daemon.status().owner == "alice"
        refused = daemon.command(_cmd("stop", "bob"))
        assert not refused.ok
        assert "alice holds the control lease" in refused.message
        assert "--force" in refused.message
        assert not daemon.command(_cmd("heartbeat", "bob")).ok  # bob's beats feed no watchdog
        toml = ParameterSet.default().with_values({"safety.watchdog": False}).to_toml()
        deploy = daemon.deploy(toml, "bob")
        assert not deploy.ok
        assert "alice holds the control lease" in deploy.message
        assert daemon.status().revision == 1
        assert daemon.command(_cmd("heartbeat", "alice")).ok
        # an e-stop is taken from anyone, lease or not
        before = daemon.loop.ring.header[ESTOPS]
        assert daemon.command(_cmd("estop", "bob")).ok
        for _ in range(30_000):
            if daemon.loop.ring.header[ESTOPS] > before:
                break
            time.sleep(0.001)
        assert daemon.loop.ring.header[ESTOPS] == before + 1
        assert daemon.owner() == "alice"
        # --force takes it over, and says so
        assert daemon.command(_cmd("reset", "bob", force=True)).ok
        assert daemon.owner() == "bob"
        assert any(
            e.kind == "lease" and e.detail == "bob took the control lease from alice (forced)" for e in events
        )
        assert not daemon.command(_cmd("start", "alice")).ok
        # its holder gives it up
        assert daemon.command(_cmd("release", "alice")).ok  # not alice's to release: no change
        assert daemon.owner() == "bob"
        assert daemon.command(_cmd("release", "bob")).ok
        assert daemon.owner() == ""
        assert daemon.deploy(toml, "carol").ok
        assert daemon.owner() == "carol"
        kinds = [(e.kind, e.detail) for e in events if e.kind == "lease"]
        assert kinds == [
            ("lease", "alice took the control lease"),
            ("lease", "bob took the control lease from alice (forced)"),
            ("lease", "bob released the control lease"),
            ("lease", "carol took the control lease"),
        ]
    finally:
        daemon.close()


def test_a_silent_holder_loses_the_lease(monkeypatch: pytest.MonkeyPatch) -> None:
    from hapticbox.target import service

    monkeypatch.setattr(service, "LEASE_TERM", 0.05)
    pset = ParameterSet.default().with_values({"safety.heartbeat_timeout": 0.05})
    daemon = TargetDaemon("lapse", pset, realtime=False)
    daemon.start()
    try:
        assert daemon.command(_cmd("start", "alice")).ok
        for _ in range(10_000):  # alice says nothing more
            if daemon.owner() == "":
                break
            time.sleep(0.001)
        assert daemon.owner() == ""
        assert daemon.command(_cmd("stop", "bob")).ok
        assert daemon.owner() == "bob"
    finally:
        daemon.close()


def test_a_start_on_an_estopped_target_is_refused_but_not_right_after_a_reset() -> None:
    daemon = TargetDaemon("refuse", ParameterSet.default(), realtime=False)
    daemon.start()
    try:
        assert daemon.command(_cmd("estop", "alice")).ok
        for _ in range(30_000):
            if daemon.status().state == "estop":
                break
            time.sleep(0.001)
        for _ in range(10_000):  # refused once the pump's view is surely newer than any reset
            refused = daemon.command(_cmd("start", "alice"))
            if not refused.ok:
                break
            time.sleep(0.001)
        assert not refused.ok
        assert "start refused: the target is in estop (estop_command); reset it first" in refused.message
        assert daemon.command(_cmd("reset", "alice")).ok
        assert daemon.command(_cmd("start", "alice")).ok  # the pump has not seen the reset yet
    finally:
        daemon.close()


def test_a_refused_deploy_takes_no_lease_even_forced() -> None:
    daemon = TargetDaemon("refused", ParameterSet.default(), realtime=False)
    daemon.start()
    try:
        assert daemon.command(_cmd("start", "alice")).ok
        bad = daemon.deploy("[environment]\nstiffness = -1.0\n", "bob", force=True)
        assert not bad.ok
        assert bad.errors[0][0] == "environment.stiffness"
        assert daemon.owner() == "alice"  # alice still drives: her heartbeats still count
        assert daemon.command(_cmd("heartbeat", "alice")).ok
    finally:
        daemon.close()


def test_a_watchdog_stop_is_an_event_naming_the_silent_holder() -> None:
    pset = ParameterSet.default().with_values({"safety.heartbeat_timeout": 0.05})
    daemon = TargetDaemon("wd", pset, realtime=False)
    seen = threading.Event()
    events: list[Event] = []

    def on_event(e: Event) -> None:
        events.append(e)
        if e.kind == "watchdog":
            seen.set()

    daemon.publish_event = on_event
    daemon.start()
    try:
        assert daemon.command(_cmd("start", "alice")).ok  # and then silence
        assert seen.wait(30.0), [(e.kind, e.detail) for e in events]
        detail = next(e.detail for e in events if e.kind == "watchdog")
        assert detail == "no heartbeat for 0.05 s while running (alice held control): stopping"
    finally:
        daemon.close()


def test_the_lease_goes_at_once_when_its_holders_last_session_is_gone() -> None:
    """Issue 13: a dead holder kept the lease for 2 s of silence. host_gone (called by the node
    when a host's last liveliness token goes) releases it now, with an event; the watchdog is not
    involved (it still stops a running loop on its own timeout)."""
    daemon = TargetDaemon("gone", ParameterSet.default(), realtime=False, in_process=True)
    events: list[Event] = []
    daemon.publish_event = events.append
    daemon.start()
    try:
        assert daemon.command(_cmd("heartbeat", "alice")).ok
        daemon.host_gone("dave")  # not the holder: nothing (but dave is refused from now on)
        daemon.host_gone("")
        assert daemon.owner() == "alice"
        daemon.host_gone("alice")
        assert daemon.owner() == ""
        assert daemon.status().owner == ""
        assert daemon.command(_cmd("heartbeat", "bob")).ok  # taken without --force
        daemon.host_gone("alice")  # alice holds nothing any more: no second event
        leases = [e.detail for e in events if e.kind == "lease"]
        assert leases == [
            "alice took the control lease",
            "alice lost the control lease: its session is gone",
            "bob took the control lease",
        ]
    finally:
        daemon.close()


def _wait_loop_state(daemon: TargetDaemon, state: SafetyState, bound: float = 30.0) -> None:
    """Until the loop's own newest telemetry row is in ``state`` (bounded; not the pump's view)."""
    deadline = time.monotonic() + bound
    while time.monotonic() < deadline:
        ring = daemon.loop.ring
        if ring.seq and ring.latest(1)[0, INDEX["safety_state"]] == state:
            return
        time.sleep(0.001)
    raise AssertionError(f"the loop never showed {state.name} within {bound} s")


def test_a_start_is_judged_on_the_loops_own_state_not_on_the_pumps_lagging_view() -> None:
    """Review (issue 14): START's refusal was judged from the pump's view of the loop, which
    lags (a batch, more under load): right after a RESET a START was refused. Here the pump
    drains once an hour, so its view is as stale as it gets, both ways.

    The START after the RESET must find the reset in flight (sent, no tick has taken it yet:
    the loop's newest row still says estop). The loop process is held (SIGSTOP) from before
    the reset until after the start, so no tick can take the reset in between however the
    machine schedules; without the in-flight branch of ``_start_refusal`` the start is refused.
    """
    pset = ParameterSet.default().with_values({"safety.watchdog": False})
    daemon = TargetDaemon("lag", pset, realtime=False, batch_period=3600.0, stall_timeout=600.0)
    daemon.start()
    try:
        assert daemon.command(_cmd("estop", "alice")).ok
        _wait_loop_state(daemon, SafetyState.ESTOP)
        assert daemon.status().state == "idle"  # the pump's view has not seen the e-stop
        refused = daemon.command(_cmd("start", "alice"))
        assert not refused.ok, refused  # the loop would drop it: said so, not "start sent"
        assert "start refused: the target is in estop (estop_command); reset it first" in refused.message
        # a stale view the other way: the pump last saw an e-stop, from before the reset
        daemon._state = SafetyState.ESTOP
        pid = daemon.loop.pid
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)  # no tick from here until SIGCONT: the reset stays in flight
        try:
            assert daemon.command(_cmd("reset", "alice")).ok
            # not taken yet (no local name for the ring: a view of its shared memory kept alive
            # past daemon.close() makes the segment's close fail in its __del__)
            assert daemon.loop.ring.latest(1)[0, INDEX["safety_state"]] == SafetyState.ESTOP
            started = daemon.command(_cmd("start", "alice"))
        finally:
            os.kill(pid, signal.SIGCONT)
        assert started.ok, started
        _wait_loop_state(daemon, SafetyState.RUNNING)  # and the loop took both, in order
    finally:
        daemon.close()


def test_a_deploy_that_timed_out_is_shown_then_settled_from_the_loop() -> None:
    """Review (issue 14): after a deploy timed out the loop might still apply it, and the daemon
    never re-read the revision (status kept the old one, said nothing). The loop process is
    stopped (SIGSTOP) so the deploy cannot be answered; a timeout of 0 s makes it time out."""
    daemon = TargetDaemon(
        "unknown", ParameterSet.default(), realtime=False, stall_timeout=600.0, deploy_timeout=0.0
    )
    events: list[Event] = []
    daemon.publish_event = events.append
    daemon.start()
    try:
        pid = daemon.loop.pid
        assert pid is not None
        new = ParameterSet.default().with_values({"environment.stiffness": 50.0})
        os.kill(pid, signal.SIGSTOP)
        try:
            reply = daemon.deploy(new.to_toml(), "alice")
            assert not reply.ok
            assert reply.revision == 1
            assert "the loop may still apply it as revision 2" in reply.message, reply.message
            status = daemon.status()
            assert status.revision == 1
            assert (
                "deploy unknown: revision 2 timed out; not yet known whether the loop applied it"
                in status.faults
            ), status.faults
            assert status.state == "idle"
            assert "faults: deploy unknown: revision 2 timed out" in format_status(status)  # hbox status
        finally:
            os.kill(pid, signal.SIGCONT)
        deadline = time.monotonic() + 30.0
        while daemon.status().revision != 2 and time.monotonic() < deadline:
            time.sleep(0.001)
        status = daemon.status()
        assert (status.revision, status.param_hash) == (2, new.hash)  # re-read from the loop
        assert not [f for f in status.faults if f.startswith("deploy unknown")], status.faults
        params = daemon.params()
        assert params is not None
        assert params.revision == 2
        assert isinstance(daemon.loop, LoopProcess)
        assert not daemon.loop.deploy_unknown
        settled = [e.detail for e in events if e.kind == "deploy"]
        assert settled == [
            f"revision 2 {new.name} {new.hash[:12]} applied by the loop after its deploy timed out"
        ], settled
        daemon.deploy_timeout = 10.0
        again = daemon.deploy(ParameterSet.default().to_toml(), "alice")
        assert again.ok, again
        assert again.revision == 3
    finally:
        daemon.close()


def test_a_device_fault_shows_at_once_while_the_device_is_slow_to_say_why() -> None:
    """Review (issue 14): the pump asked the loop for the device's reason on its own thread,
    through the pipe a deploy may hold for seconds: status and telemetry went stale for up to
    2 s. Here the answer is held back until the test lets it go: the fault must show, and
    telemetry go on, meanwhile."""
    toml = '[safety]\nwatchdog = false\n[[sim.faults]]\nkind = "amp-fault"\nat = 0.5\n'
    daemon = TargetDaemon("reason", ParameterSet.from_toml(toml), realtime=False)
    asked, answer = threading.Event(), threading.Event()
    real_reason = daemon.loop.device_fault_reason

    def slow_reason(timeout: float = 2.0) -> str:
        asked.set()
        answer.wait(60.0)  # a deploy holding the pipe, or a slow device
        return real_reason(timeout)

    daemon.loop.device_fault_reason = slow_reason  # type: ignore[method-assign]
    batches: list[TelemetryBatch] = []
    events: list[Event] = []
    daemon.publish_telemetry = batches.append
    daemon.publish_event = events.append
    daemon.start()
    try:
        assert asked.wait(30.0)  # the fault happened and its reason is being asked
        deadline = time.monotonic() + 30.0
        while daemon.status().state != "fault" and time.monotonic() < deadline:
            time.sleep(0.001)
        status = daemon.status()
        assert status.state == "fault", status
        assert status.faults == ("device",)
        n = len(batches)
        while len(batches) < n + 5 and time.monotonic() < deadline:
            time.sleep(0.001)
        assert len(batches) >= n + 5  # the pump drains on while the reason is asked
        assert not answer.is_set()
        assert not [e for e in events if e.kind == "fault"]  # its event waits for the reason
        answer.set()
        while not [e for e in events if e.kind == "fault"] and time.monotonic() < deadline:
            time.sleep(0.001)
        fault = [e for e in events if e.kind == "fault"]
        assert len(fault) == 1, events
        assert fault[0].detail.startswith("device"), fault
        refused = daemon.command(_cmd("start", "alice"))
        assert not refused.ok
        assert "the target is in fault (device" in refused.message, refused.message
    finally:
        answer.set()
        daemon.close()


def _wait_status(daemon: TargetDaemon, pred: Callable[[Status], bool], bound: float = 30.0) -> Status:
    """The daemon's status once ``pred`` holds (bounded: the pump reads the loop's rows)."""
    deadline = time.monotonic() + bound
    while time.monotonic() < deadline:
        s = daemon.status()
        if pred(s):
            return s
        time.sleep(0.002)
    s = daemon.status()
    assert pred(s), s
    return s


def test_status_says_why_and_when_the_target_last_stopped() -> None:
    """Issue 16: ``hbox status`` shows why the target last stopped (a stop and who sent it, an
    e-stop, the heartbeat watchdog) and when, on the device clock. The loop runs flat out
    (``realtime=False``), so the watchdog is off until its own part."""
    pset = ParameterSet.default().with_values({"safety.watchdog": False})
    daemon = TargetDaemon("why", pset, realtime=False)
    daemon.start()
    try:
        assert daemon.status().stopped == ""  # it has not run
        assert daemon.command(_cmd("start", "alice")).ok
        _wait_status(daemon, lambda s: s.state == "running")
        assert daemon.command(_cmd("stop", "alice")).ok
        s = _wait_status(daemon, lambda s: s.stopped != "")
        assert s.stopped.startswith("stop (from alice) at t = "), s.stopped
        t_stop = float(s.stopped.split("at t = ")[1].removesuffix(" s"))
        assert 0.0 < t_stop <= s.t
        assert f"  last stop: {s.stopped}\n" in format_status(s)  # hbox status
        _wait_status(daemon, lambda s: s.state == "idle")
        # an e-stop, from anyone
        assert daemon.command(_cmd("start", "alice")).ok
        _wait_status(daemon, lambda s: s.state == "running")
        assert daemon.command(_cmd("estop", "bob")).ok
        s = _wait_status(daemon, lambda s: s.stopped.startswith("e-stop"))
        assert s.state == "estop"
        assert float(s.stopped.split("at t = ")[1].removesuffix(" s")) > t_stop
        assert daemon.command(_cmd("reset", "alice")).ok
        _wait_status(daemon, lambda s: s.state == "idle")
        # the watchdog: started, then no heartbeat for 0.3 s
        watched = pset.with_values({"safety.watchdog": True, "safety.heartbeat_timeout": 0.3})
        assert daemon.deploy(watched.to_toml(), "alice").ok
        assert daemon.command(_cmd("start", "alice")).ok
        s = _wait_status(daemon, lambda s: s.stopped.startswith("watchdog"))
        want = "watchdog: no heartbeat for 0.3 s (alice held control) at t = "
        assert s.stopped.startswith(want), s.stopped
    finally:
        daemon.close()
