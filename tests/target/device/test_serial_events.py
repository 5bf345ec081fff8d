"""The serial device's events reach the host: the ring of codes and numbers the tick writes
(target/device/events.py), shared by the loop process, and worded off the tick.

End to end over a real pty (``hbox emulate``, the firmware core in software-in-the-loop): the
target's loop process is stopped (SIGSTOP) past the device watchdog, the device zeroes its
outputs by itself, and a host subscriber sees the fault event with the zeroing time on the
device clock; ``hbox/<id>/device`` then carries the same figure. Nothing is mocked; nothing
here is hardware.
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from hapticbox.common.messages import CommandKind, Event, Status
from hapticbox.common.params import ParameterSet
from hapticbox.host.rig import Rig
from hapticbox.target.device import events as ev
from hapticbox.target.device.events import CAPACITY, DeviceEvents
from hapticbox.target.device.serial_device import SerialDevice
from hapticbox.target.loop.process import LoopProcess
from hbox_bytecode import builds
from hbox_test_io import EmulateProcess

WATCHDOG_MS = 200.0  # ≥ 200 ms: a loaded 2-core machine must not trip it before the test does


def test_the_ring_keeps_order_and_counts_what_a_slow_reader_lost() -> None:
    ring = DeviceEvents()
    ring.push(ev.CONNECTED, 1000.0, 3.0, 3.0)
    ring.push(ev.WATCHDOG, 3.0125, 4711.0, 3.0)
    got, nxt, lost = ring.since(0)
    assert [(e.seq, e.code) for e in got] == [(0, ev.CONNECTED), (1, ev.WATCHDOG)]
    assert (nxt, lost) == (2, 0)
    assert "zeroed 3.013 ms after the last valid command (device clock; watchdog 3 ms), at sample 4711" in (
        got[1].text
    )
    assert ring.since(nxt) == ([], 2, 0)
    for k in range(CAPACITY + 10):  # a reader left at 2 loses 11: CAPACITY - 1 are readable
        ring.push(ev.DEVICE_ERROR, 5.0, float(k), 0.0)
    got, nxt, lost = ring.since(2)
    assert nxt == CAPACITY + 12
    assert lost == 11
    assert len(got) == CAPACITY - 1
    assert got[0].seq == 13
    assert got[-1].seq == CAPACITY + 11
    assert "LINES_ASSERTED" in got[0].text
    last = ring.last(ev.DEVICE_ERROR)
    assert last is not None
    assert last.b == CAPACITY + 9


def test_a_ring_moved_to_shared_memory_keeps_its_records_and_a_reader_sees_new_ones() -> None:
    """As the loop process does: the device's ring is moved onto the segment after connect."""
    ring = DeviceEvents()
    ring.push(ev.CONNECTED, 1000.0, 200.0, 200.0)
    shared = memoryview(bytearray(ev.EVENT_BYTES))
    ring.move_to(shared)
    reader = DeviceEvents(shared, attach=True)
    assert [e.code for e in reader.since(0)[0]] == [ev.CONNECTED]
    ring.push(ev.LINK_LOST, ev.LOST_STALL, 200.0)
    got, _, _ = reader.since(1)
    assert [e.text for e in got] == ["device stream lost: no sample for 200 periods"]


def test_writing_an_event_builds_nothing() -> None:
    """The tick writes events (DeviceEvents.push, from SerialDevice._other and _fill): no
    container, no function built (the words come off the tick)."""
    for fn in (DeviceEvents.push, SerialDevice._other, SerialDevice._lose_link):
        assert builds(fn.__code__) == [], fn.__qualname__


@pytest.fixture
def emulate(tmp_path: Path) -> Iterator[EmulateProcess]:
    emu = EmulateProcess(tmp_path / "link", "--set", "sim.operator.script=regions")
    yield emu
    emu.close()


def _wait(pred: object, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():  # type: ignore[operator]
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout:g} s")
        time.sleep(0.01)


def test_a_device_watchdog_trip_reaches_a_host_subscriber_with_its_device_clock_time(
    emulate: EmulateProcess, tmp_path: Path
) -> None:
    base = ParameterSet.load(Path(__file__).parents[3] / "deploy/params/thesis-disk-impedance.toml")
    pset = base.with_values(
        {
            "device.name": "serial",
            "device.arg": str(tmp_path / "link"),
            "device.settings.watchdog_ms": WATCHDOG_MS,
            "device.settings.stall_periods": 200,
            "loop.overrun_storm": 10000,
            "safety.heartbeat_timeout": 2.0,
        }
    )
    with Rig(pset, loop_in_process=False) as rig:
        c, dev = rig.client, rig.device_id
        events: list[Event] = []
        statuses: list[Status] = []
        got = threading.Event()
        rx = re.compile(r"([0-9.]+) ms after the last valid command \(device clock")

        def on_event(e: Event) -> None:
            events.append(e)
            if e.kind == "fault" and rx.search(e.detail):  # the fault, with the device's reason
                got.set()

        c.subscribe_events(dev, on_event)
        c.subscribe_status(dev, statuses.append)
        emulate.wait_for(r"streaming: first sample", 30)
        c.command(dev, CommandKind.START)
        c.start_heartbeat(dev)
        _wait(lambda: any(s.state == "running" for s in statuses), 30, "running")
        loop = rig.daemon.loop
        assert isinstance(loop, LoopProcess)
        assert loop.pid is not None
        info = c.get_device(dev)
        assert dict(info.extra)["watchdog_ms"] == f"{WATCHDOG_MS:g}"
        assert "last_watchdog_zeroed_ms" not in dict(info.extra)  # no trip yet
        os.kill(loop.pid, signal.SIGSTOP)  # the target stops commanding; the device goes on
        try:
            m = emulate.wait_for(r"watchdog tripped: outputs zeroed ([0-9.]+) ms", 1.2)
        finally:
            os.kill(loop.pid, signal.SIGCONT)  # before the daemon's 1.5 s stall check kills it
        if not got.wait(20):
            pytest.fail(f"no event with the device's zeroing time: {[(e.kind, e.detail) for e in events]}")
        c.stop_heartbeat()
        trip = next(e for e in events if e.kind == "fault" and rx.search(e.detail))
        zeroed = float(rx.search(trip.detail).group(1))  # type: ignore[union-attr]
        assert trip.detail.startswith("device: the device watchdog tripped")
        # on the device clock: between the watchdog and the watchdog + one period (docs §3.4),
        # and the figure the emulator printed for the same trip
        assert WATCHDOG_MS <= zeroed <= WATCHDOG_MS + 1.0 + 1e-6, zeroed
        assert zeroed == pytest.approx(float(m.group(1)), abs=1e-3)
        # the device queryable carries the last trip's figure; the ring has the trip itself
        extra = dict(c.get_device(dev).extra)
        assert float(extra["last_watchdog_zeroed_ms"]) == pytest.approx(zeroed, abs=1e-3)
        recs, _, lost = loop.device_events()
        assert lost == 0
        assert [e.code for e in recs][:1] == [ev.CONNECTED]
        wd = [e for e in recs if e.code == ev.WATCHDOG]
        assert len(wd) == 1
        assert wd[0].a == pytest.approx(zeroed, abs=1e-3)
        assert wd[0].c == WATCHDOG_MS
        # hbox reset re-arms the device: the ring says so
        c.command(dev, CommandKind.RESET)
        _wait(
            lambda: any(e.code == ev.REARMED for e in loop.device_events()[0]),
            20,
            f"the re-arm (events {[e.text for e in loop.device_events()[0]]})",
        )
        # and the host heard each of the ring's records as an event of its own, in order
        _wait(
            lambda: any(e.kind == "device-rearmed" for e in events),
            20,
            f"the re-arm as an event (events {[(e.kind, e.detail) for e in events]})",
        )
        kinds = [e.kind for e in events if e.kind.startswith("device-")]
        assert kinds.index("device-watchdog") < kinds.index("device-rearmed"), kinds
        heard = next(e for e in events if e.kind == "device-watchdog")
        assert float(rx.search(heard.detail).group(1)) == pytest.approx(zeroed, abs=1e-3)  # type: ignore[union-attr]
