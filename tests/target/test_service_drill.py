"""The daemon's device-watchdog drill (``drill``: refused unless the loop runs a small table on a
device with a watchdog) and a device fault's reason reaching its event at once, from the
device's event ring, while the loop process's pipe is held (review finding 8).

Real parts only: the daemon with its loop process; on the serial side ``hbox emulate`` (the
firmware's core in software-in-the-loop) behind a real pty. Nothing here is hardware.
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hapticbox.common.messages import Command, CommandKind, Event
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import INDEX, SafetyState
from hapticbox.target.loop.process import LoopProcess
from hapticbox.target.service import TargetDaemon
from hbox_test_io import EmulateProcess

WATCHDOG_MS = 200.0  # ≥ 200 ms: a loaded 2-core machine must not trip it before the test does
_seq = iter(range(1, 1 << 30))


def _cmd(kind: str, host: str = "alice") -> Command:
    return Command(CommandKind(kind), host, next(_seq))


def _shared(pset: ParameterSet) -> ParameterSet:
    """Room for a loaded 2-core machine: no overrun storm, heartbeats 2 s apart."""
    return pset.with_values({"loop.overrun_storm": 10000, "safety.heartbeat_timeout": 2.0})


def _table(peak: float) -> dict[str, object]:
    return {
        "controller.mode": "excitation",
        "controller.excitation.t": [0.0, 0.5, 1.0],
        "controller.excitation.torque": [0.0, peak, 0.0],
        "sim.operator.script": "release",
    }


def _wait(pred: Callable[[], bool], bound: float, what: str) -> None:
    deadline = time.monotonic() + bound
    while not pred():
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {bound:g} s")
        time.sleep(0.002)


def _state(daemon: TargetDaemon) -> SafetyState:
    ring = daemon.loop.ring
    assert ring is not None
    return SafetyState(int(ring.latest(1)[0][INDEX["safety_state"]]))


def _running(daemon: TargetDaemon, host: str = "alice") -> None:
    """START and wait for RUNNING; a device watchdog that a loaded machine tripped before it
    (a tick 200 ms late while the target idled) is reset first, as an operator would."""
    for _ in range(3):
        if _state(daemon) is SafetyState.FAULT:
            assert daemon.command(_cmd("reset", host)).ok
            _wait(lambda: _state(daemon) is not SafetyState.FAULT, 10.0, "the reset")
        reply = daemon.command(_cmd("start", host))
        if reply.ok:
            break
    assert reply.ok, reply
    _wait(lambda: _state(daemon) is SafetyState.RUNNING, 30.0, f"RUNNING (status: {daemon.status()})")


def test_a_drill_is_refused_unless_a_small_table_runs_on_a_device_with_a_watchdog() -> None:
    pset = _shared(ParameterSet.default())
    limit = pset.safety.torque_limit
    daemon = TargetDaemon("drill", pset, realtime=False)
    events: list[Event] = []
    daemon.publish_event = events.append
    daemon.start()
    try:
        _wait(lambda: daemon.loop.ring is not None and daemon.loop.ring.seq > 0, 30.0, "telemetry")
        idle = daemon.command(_cmd("drill"))
        assert not idle.ok
        assert "drill refused: the target is idle" in idle.message, idle.message
        # running the impedance set: not a small table
        _running(daemon)
        rendering = daemon.command(_cmd("drill"))
        assert not rendering.ok
        assert "the set in force must play a table of at most 10% of safety.torque_limit" in rendering.message
        assert "controller.mode 'impedance'" in rendering.message, rendering.message
        # a table above 10 % of the limit
        big = daemon.deploy(pset.with_values(_table(0.5 * limit)).to_toml(), "alice")
        assert big.ok, big
        _wait(lambda: daemon.status().revision == big.revision, 10.0, "the big table in force")
        refused = daemon.command(_cmd("drill"))
        assert not refused.ok
        assert f"table peak {0.5 * limit:g} N·m" in refused.message, refused.message
        # the check's small table, but the simulator has no device watchdog
        small = daemon.deploy(pset.with_values(_table(0.0)).to_toml(), "alice")
        assert small.ok, small
        sim = daemon.command(_cmd("drill"))
        assert not sim.ok
        assert sim.message == "not applicable (no device watchdog): the sim backend has none", sim.message
        # and without the lease, refused for that first
        lease = daemon.command(_cmd("drill", "bob"))
        assert not lease.ok
        assert "drill refused: alice holds the control lease" in lease.message, lease.message
        # a deploy under way: no set may land between the drill's check and its start
        with daemon._deploy_lock:
            busy = daemon.command(_cmd("drill"))
        assert (busy.ok, busy.message) == (False, "drill refused: a deploy is under way"), busy
        # the small table with the current-lag lead on: the lead writes more than the table
        led = daemon.deploy(
            pset.with_values({**_table(0.0), "controller.lag_compensation": 0.0003}).to_toml(), "alice"
        )
        assert led.ok, led
        _wait(lambda: daemon.status().revision == led.revision, 10.0, "the led table in force")
        lead = daemon.command(_cmd("drill"))
        assert not lead.ok
        assert "drill refused: controller.lag_compensation is on" in lead.message, lead.message
        assert not [e for e in events if e.kind == "drill"]  # nothing was drilled
        assert _state(daemon) is SafetyState.RUNNING  # and the run went on
    finally:
        daemon.close()


@pytest.fixture
def emulate(tmp_path: Path) -> Iterator[EmulateProcess]:
    emu = EmulateProcess(tmp_path / "link", "--set", "sim.operator.script=release")
    yield emu
    emu.close()


def _serial(tmp_path: Path) -> ParameterSet:
    return _shared(ParameterSet.default()).with_values(
        {
            "device.name": "serial",
            "device.arg": str(tmp_path / "link"),
            "device.settings.watchdog_ms": WATCHDOG_MS,
            "device.settings.stall_periods": 200,
            "safety.watchdog": False,  # the drill, not the host watchdog: no heartbeats needed
        }
    )


_ZEROED = re.compile(r"outputs zeroed in the device ([0-9.]+) ms after the last valid command \(device clock")


def test_the_drill_trips_the_serial_devices_watchdog_and_a_reset_re_arms_it(
    emulate: EmulateProcess, tmp_path: Path
) -> None:
    pset = _serial(tmp_path)
    # a loaded machine may hold the loop process off for over 1.5 s: not a stall to kill here
    daemon = TargetDaemon("drill", pset, realtime=False, stall_timeout=600.0)
    events: list[Event] = []
    faulted = threading.Event()

    def on_event(e: Event) -> None:
        events.append(e)
        if e.kind == "fault":
            faulted.set()

    daemon.publish_event = on_event
    daemon.start()
    try:
        emulate.wait_for(r"streaming: first sample")
        table = daemon.deploy(pset.with_values(_table(0.0)).to_toml(), "alice")
        assert table.ok, table
        _wait(lambda: daemon.status().revision == table.revision, 10.0, "the drill's table in force")
        _running(daemon)
        reply = daemon.command(_cmd("drill"))
        assert reply.ok, reply
        assert reply.message == "drill sent: commands withheld for 205 periods"  # ⌈200 ms / 1 ms⌉ + 5
        again = daemon.command(_cmd("drill"))  # one at a time (or the trip has come already)
        assert not again.ok
        assert again.message.startswith("drill refused: "), again.message
        assert faulted.wait(30.0), events
        m = emulate.wait_for(r"watchdog tripped: outputs zeroed ([0-9.]+) ms", 5.0)
        fault = next(e for e in events if e.kind == "fault")
        got = _ZEROED.search(fault.detail)
        assert got, fault.detail
        assert float(got.group(1)) == pytest.approx(float(m.group(1)), abs=1e-3)  # the device clock's
        assert WATCHDOG_MS <= float(got.group(1)) <= WATCHDOG_MS + 1.0
        assert any(
            e.kind == "drill" and e.detail == "from alice: commands withheld for 205 periods" for e in events
        )
        # a reset re-arms the device, and the target runs again
        _wait(lambda: _state(daemon) is SafetyState.FAULT, 10.0, "FAULT")
        n = len(events)
        assert daemon.command(_cmd("reset")).ok
        _wait(lambda: any(e.kind == "device-rearmed" for e in events[n:]), 10.0, "the device re-armed")
        _running(daemon)
        assert isinstance(daemon.loop, LoopProcess)
        assert daemon.loop.stats()[1] == "RUNNING"
    finally:
        daemon.close()


def test_a_device_faults_reason_reaches_its_event_at_once_while_a_deploy_holds_the_pipe(
    emulate: EmulateProcess, tmp_path: Path
) -> None:
    """Review finding 8: the fault's event waited up to 12 s for its reason, asked through the
    loop process's pipe, while a deploy held it. The pipe is held here (its lock, as a deploy
    being validated holds it) across a device watchdog trip (the loop process stopped past the
    device's watchdog): the event must come with the device's figure while it is held."""
    daemon = TargetDaemon("reason", _serial(tmp_path), realtime=False, stall_timeout=600.0)
    events: list[Event] = []
    faulted = threading.Event()

    def on_event(e: Event) -> None:
        events.append(e)
        if e.kind == "fault":
            faulted.set()

    daemon.publish_event = on_event
    daemon.start()
    loop = daemon.loop
    assert isinstance(loop, LoopProcess)
    try:
        emulate.wait_for(r"streaming: first sample")
        pid = loop.pid
        assert pid is not None
        assert loop._lock.acquire(timeout=10.0)  # the pipe, held as a deploy holds it
        try:
            os.kill(pid, signal.SIGSTOP)
            try:
                emulate.wait_for(r"watchdog tripped: outputs zeroed ([0-9.]+) ms", 30.0)
            finally:
                os.kill(pid, signal.SIGCONT)
            t0 = time.monotonic()
            assert faulted.wait(30.0), events
            waited = time.monotonic() - t0
            held = loop._lock.locked()
        finally:
            loop._lock.release()
        fault = next(e for e in events if e.kind == "fault")
        assert _ZEROED.search(fault.detail), fault.detail  # the reason, with its device-clock figure
        assert held
        # the bound: the old path waited ≥ 12 s (ASK_BOUND) for the pipe before it gave up
        assert waited < 10.0, waited
        # the status gets the same words (the ring's, then the device's own from the loop)
        _wait(lambda: bool(daemon.status().faults), 10.0, "the fault in the status")
        assert _ZEROED.search(daemon.status().faults[0]), daemon.status().faults
    finally:
        daemon.close()
