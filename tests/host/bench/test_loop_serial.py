"""``hbox bench loop --device serial:LINK``: the loop bench over the serial software-in-the-loop
device (``hbox emulate`` in its own process behind a real pty), as a user would run it."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hapticbox.host.cli.main import main
from hbox_test_io import read_line_with


def test_the_loop_bench_runs_over_the_serial_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    link = tmp_path / "link"
    emu = subprocess.Popen(
        [sys.executable, "-m", "hapticbox.host.cli.main", "emulate", "--link", str(link)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert emu.stdout is not None
        read_line_with(emu.stdout, "->", 60.0)
        out = tmp_path / "bench"
        code = main(
            [
                "bench", "loop", "--device", f"serial:{link}", "--seconds", "2", "--baseline", "none",
                # a shared 2-core machine stalls for a few ms: a generous device watchdog and
                # stall bound (the default 3 periods would trip: see BENCHMARKS.md "Serial device")
                "--set", "device.settings.watchdog_ms=200", "--set", "device.settings.stall_periods=200",
                "--no-plots", "-o", str(out),
            ]
        )  # fmt: skip
        err = capsys.readouterr().err
        assert code == 0, err
        res = json.loads((out / "results.json").read_text())
        assert "--device serial:" in res["command"]
        assert "--set device.settings.watchdog_ms=200" in res["command"]
        target = {p["name"]: p for p in res["phases"]}["target"]
        assert 1500 <= target["lateness"]["ticks"] <= 2100  # about 2 s at 1 kHz, paced by the device
        assert target["recording"]["samples"] == target["lateness"]["ticks"]
        st = target["status"]
        # running, or an overrun storm on a loaded machine (the intended safety response); never a
        # device fault: the line and the device watchdog held
        assert st["state"] == "running" or (st["state"] == "fault" and list(st["faults"]) == ["overrun"]), st
        assert target["target_exit"] == 0
        params = (out / "params.toml").read_text()
        assert 'name = "serial"' in params
        assert "watchdog_ms = 200" in params
    finally:
        emu.send_signal(signal.SIGTERM)
        try:
            emu.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            emu.kill()
            emu.communicate(timeout=10)


def test_a_bad_set_is_refused_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["bench", "loop", "--set", "loop.rate=-5", "-o", str(tmp_path / "b")])
    assert code == 2
    assert "loop.rate" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()
