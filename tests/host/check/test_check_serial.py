"""``hbox check`` over the serial software-in-the-loop device: ``hbox emulate --link`` (the
firmware's core on the simulated plant, hand off the knob) behind a real pty, a target driving
it as ``serial:LINK`` (200 ms device watchdog, as tests/target/device/test_serial_device.py),
the check over Zenoh. The same check as on the simulator; counts/rev is judged against what the
device says of itself (``hbox/<id>/device``); the device watchdog row comes from the check's
drill: the target withholds its commands on purpose, the firmware's watchdog zeroes the outputs
(the emulator prints the zeroing time on the device clock), and the check resets, re-arms and
carries on."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from hapticbox.common.messages import DeviceMessage, Event
from hapticbox.common.params import ParameterSet
from hapticbox.host.check.session import Check, _device
from hapticbox.host.rig import Rig
from hapticbox.target.device import events as ev
from hapticbox.target.loop.process import LoopProcess
from hbox_test_io import EmulateProcess

from .conftest import MAX_MISSES, rows

WATCHDOG_MS = 200.0  # generous: a 2-core machine under load stalls a Python target for tens of ms, and a
# tripped device watchdog would then mask the fault a test waits for


Emulate = EmulateProcess


@pytest.fixture
def emulate(tmp_path: Path) -> Iterator[Emulate]:
    emu = Emulate(tmp_path / "link", "--set", "sim.operator.script=release")
    yield emu
    emu.close()


def test_check_over_the_serial_sil_device_drills_its_watchdog(emulate: Emulate, tmp_path: Path) -> None:
    pset = ParameterSet.default().with_values(
        {
            "device.name": "serial",
            "device.arg": str(tmp_path / "link"),
            "device.settings.watchdog_ms": WATCHDOG_MS,
            "device.settings.stall_periods": 200,
            "loop.overrun_storm": 10000,  # the check, not the loop's overload response, under load
            "safety.heartbeat_timeout": 2.0,
        }
    )
    with Rig(pset, loop_in_process=False) as rig:
        emulate.wait_for(r"streaming: first sample")
        events: list[Event] = []
        sub = rig.client.subscribe_events(rig.device_id, events.append)
        report = Check(rig.client, rig.device_id, interactive=False, max_miss_fraction=MAX_MISSES).run()
        after = rig.params()
        state = rig.state()
        loop = rig.daemon.loop
        assert isinstance(loop, LoopProcess)
        ring = [e.code for e in loop.device_events()[0]]
        # the emulator's own words for the trip (the device clock's figure)
        m = emulate.wait_for(r"watchdog tripped: outputs zeroed ([0-9.]+) ms", 5.0)
        deadline = time.monotonic() + 10.0
        while not any(e.kind == "drill" for e in events) and time.monotonic() < deadline:
            time.sleep(0.05)  # the drill's event may trail the check's last reply
        sub.close()
    got = rows(report)
    assert report.device == "serial"
    assert not report.failed, got
    assert got["direction"][0] == "PASS"
    assert got["counts/rev"][0] == "PASS"
    assert "14222.2 counts/rev" in got["counts/rev"][1]  # the board's INFO figure, as the loop uses it
    assert "the device's 14222.2 (hbox/<id>/device)" in got["counts/rev"][2]  # compared with it
    assert got["transducer"][0] == "SKIP"  # needs a hand on a real knob: not without --interactive
    assert got["loop timing"][0] == "PASS"
    # the drill: the device zeroed by itself within the watchdog + one period, on its own clock
    wd = got["device watchdog"]
    assert wd[0] == "PASS", wd
    drilled = re.search(
        r"outputs zeroed ([0-9.]+) ms after the last valid command \(device clock; drill: "
        r"([0-9]+) commands withheld\)",
        wd[1],
    )
    assert drilled, wd
    assert float(drilled.group(1)) == pytest.approx(float(m.group(1)), abs=1e-3)
    assert WATCHDOG_MS <= float(drilled.group(1)) <= WATCHDOG_MS + 1.0
    assert int(drilled.group(2)) == 200 + 5  # ⌈t_wd/T⌉ + DRILL_SLACK at 1 kHz
    assert "≤ the watchdog 200 ms + one period (201 ms)" in wd[2]
    # and carried on: re-armed, idle, the set back, the drill announced as an event
    assert ev.WATCHDOG in ring
    assert ev.REARMED in ring[ring.index(ev.WATCHDOG) :]
    assert state == "idle"
    assert after.hash == pset.hash
    assert any(e.kind == "drill" and "commands withheld for 205 periods" in e.detail for e in events)


def _described(**fields: object) -> DeviceMessage:
    base: dict[str, object] = {
        "backend": "serial",
        "description": "HB-SIL",
        "counts_per_rev": 14222.2222,
        "timebase_hz": 80e6,
        "torque_per_volt": -0.273789,
        "transducer_gain": 1.0,
        "reference_limit": 10.0,
        "paced": True,
        "extra": (("watchdog_ms", "20"), ("last_watchdog_zeroed_ms", "20.000")),
    }
    base.update(fields)
    return DeviceMessage(**base)  # type: ignore[arg-type]


def test_the_check_takes_the_devices_own_figures_and_the_sets_beside_them() -> None:
    serial = ParameterSet.default().with_values(
        {"device.name": "serial", "device.arg": "/dev/ttyACM0", "device.settings.counts_per_rev": 10000.0}
    )
    d = _device(serial, _described())
    assert (d.counts_per_rev, d.device_counts_per_rev) == (10000.0, 14222.2222)
    assert (d.torque_per_volt, d.timebase_hz) == (-0.273789, 80e6)
    assert (d.watchdog_ms, d.last_watchdog_ms) == (20.0, 20.0)
    bare = _device(serial, None)  # a target that did not answer: the set's figures only
    assert bare.device_counts_per_rev is None
    assert bare.watchdog_ms is None
    unknown = _device(serial, _described(counts_per_rev=0.0, extra=()))
    assert unknown.device_counts_per_rev is None
    assert unknown.last_watchdog_ms is None
