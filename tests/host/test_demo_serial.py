"""``hbox demo --device serial:LINK``: the demo over the serial software-in-the-loop device
(``hbox emulate`` in its own process behind a real pty: the firmware's core on the simulated
Haptic Box), as a user would run it. Nothing is mocked; nothing here is hardware.

Shared-machine settings through the demo's ``--set`` (they reach the target's boot set too: a
device setting is fixed at the target's start): a 1 s device watchdog and stall bound (the
largest the backend takes: with the machine at load 12 a run of this test saw the 200 ms one
trip before START), the largest overrun-storm bound and a 2 s heartbeat timeout, so that a
loaded 2-core machine does not end the run with a fault this test is not about. The emulator's
operator plays ``regions`` (its script runs on the device's clock from the emulator's start,
not from START: the demo's flick script could meet START mid-flick).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from hapticbox.host.cli.main import main
from hapticbox.host.recording import load
from hbox_test_io import EmulateProcess

SHARED = (
    "device.settings.watchdog_ms=1000",
    "device.settings.stall_periods=1000",
    "loop.overrun_storm=10000",
    "safety.heartbeat_timeout=2.0",
)


@pytest.fixture
def emulate(tmp_path: Path) -> Iterator[EmulateProcess]:
    emu = EmulateProcess(tmp_path / "link", "--set", "sim.operator.script=regions")
    yield emu
    emu.close()


def test_the_demo_runs_over_the_serial_line(
    emulate: EmulateProcess, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo"
    sets = [a for kv in SHARED for a in ("--set", kv)]
    argv = ["demo", "--device", f"serial:{tmp_path / 'link'}", "--seconds", "4", "--no-browser", *sets]
    code = main([*argv, "-o", str(out)])
    printed = capsys.readouterr()
    text = printed.out
    assert "demo: impedance on device serial" in text, text + printed.err
    emulate.wait_for(r"streaming: first sample", 5)  # the firmware's core served it
    # the recording: the device's clock, every tick, nothing lost
    rec = load(out / "demo.h5")
    assert rec.n >= 2000, rec.n  # about 4 s at 1 kHz, paced by the device
    assert rec.lost == 0
    m = re.search(r"recording: (\d+) samples, (\d+) lost", text)
    assert m is not None
    assert (int(m.group(1)), int(m.group(2))) == (rec.n, 0)
    # the demo's set, with the --set values, is what ran (the target booted with the same device)
    assert 'name = "serial"' in rec.attrs["params_toml"]
    assert "watchdog_ms = 1000" in rec.attrs["params_toml"]
    assert "overrun_storm = 10000" in rec.attrs["params_toml"]
    # the plots
    plots = re.search(r"^plots: (.+)$", text, re.M)
    assert plots is not None
    files = [Path(p) for p in plots.group(1).split(", ")]
    assert files
    assert all(p.is_file() and p.stat().st_size > 1000 and p.suffix == ".png" for p in files), files
    # the exit status as documented: 0 only with samples, no safety fault and every phase stable
    fine = "safety: no fault" in text and all(
        re.search(r": stable( \(|$)", line) is not None for line in text.splitlines() if "stability, " in line
    )
    assert code == (0 if fine else 1), text
    assert "stability, run:" in text  # one phase on a device without the simulator's script
    assert "device" not in text.split("safety:", 1)[1].split("\n", 1)[0], text  # no device fault


def test_a_bad_set_is_refused_before_the_demo_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["demo", "--set", "device.settings.watchdog_ms", "-o", str(tmp_path / "d"), "--no-browser"])
    assert code == 2
    assert "expected KEY=VALUE" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
