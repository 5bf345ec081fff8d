"""``hbox check`` over the serial software-in-the-loop device: ``hbox emulate --link`` (the
firmware's core on the simulated plant, hand off the knob) behind a real pty, a target driving
it as ``serial:LINK`` (200 ms device watchdog, as tests/target/device/test_serial_device.py),
the check over Zenoh. The same check as on the simulator; the device watchdog row says what
the host can and cannot see of it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from hapticbox.common.params import ParameterSet
from hapticbox.host.check.session import Check
from hapticbox.host.rig import Rig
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


def test_check_over_the_serial_sil_device(emulate: Emulate, tmp_path: Path) -> None:
    pset = ParameterSet.default().with_values(
        {
            "device.name": "serial",
            "device.arg": str(tmp_path / "link"),
            "device.settings.watchdog_ms": WATCHDOG_MS,
            "device.settings.stall_periods": 200,
            "loop.overrun_storm": 10000,  # the check, not the loop's overload response, under load
        }
    )
    with Rig(pset, loop_in_process=False) as rig:
        emulate.wait_for(r"streaming: first sample")
        report = Check(rig.client, rig.device_id, interactive=False, max_miss_fraction=MAX_MISSES).run()
        after = rig.params()
    got = rows(report)
    assert report.device == "serial"
    assert not report.failed, got
    assert got["direction"][0] == "PASS"
    assert got["counts/rev"][0] == "PASS"
    assert "14222.2 counts/rev" in got["counts/rev"][1]  # the board's INFO figure, as the loop uses it
    assert "not visible over the wire" in got["counts/rev"][2]
    assert got["transducer"][0] == "SKIP"  # needs a hand on a real knob: not without --interactive
    assert got["loop timing"][0] == "PASS"
    # the device watchdog: configured, not measured (see the report's reason)
    assert got["device watchdog"][0] == "SKIP"
    assert got["device watchdog"][1] == f"configured: {WATCHDOG_MS:g} ms"
    assert "no request to stop commanding" in got["device watchdog"][2]
    assert after.hash == pset.hash
