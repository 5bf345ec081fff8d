"""``hbox emulate`` as a subprocess: the link line, a host session over the pty, a clean exit."""

from __future__ import annotations

import os
import select
import subprocess
import sys
import termios
import time
import tty
from pathlib import Path

import pytest
from hapticbox.host.cli.main import main
from hapticbox.target.device import wire
from hbox_test_io import read_line_with


def _hbox(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "hapticbox.host.cli.main", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _expect(fd: int, decoder: wire.FrameDecoder, cls: type[wire.Frame], timeout: float = 20.0) -> wire.Frame:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], 0.1)
        if r:
            for f in decoder.feed(os.read(fd, 65536)):
                if isinstance(f, cls):
                    return f
    pytest.fail(f"no {cls.__name__} from hbox emulate within {timeout:g} s")


def test_emulate_prints_the_link_serves_a_host_and_exits_cleanly(tmp_path: Path) -> None:
    link = tmp_path / "hbox-dev"
    truth = tmp_path / "truth.csv"
    proc = _hbox("emulate", "--link", str(link), "--seconds", "4", "--truth", str(truth))
    try:
        assert proc.stdout is not None
        line = read_line_with(proc.stdout, "->", 60.0)
        assert line.strip() == f"hbox emulate: {link} -> {os.readlink(link)}"
        assert os.readlink(link).startswith("/dev/pts/")
        fd = os.open(link, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd, termios.TCSANOW)
            dec = wire.FrameDecoder()
            os.write(fd, wire.Hello(tag=1).encode())
            info = _expect(fd, dec, wire.Info)
            assert isinstance(info, wire.Info)
            assert (info.counts_num, info.counts_den, info.timer_hz) == (128000, 9, 80_000_000)
            os.write(fd, wire.Config(tag=2, period_ticks=80_000).encode() + wire.Start(tag=3).encode())
            assert isinstance(_expect(fd, dec, wire.Sample), wire.Sample)
        finally:
            os.close(fd)
        read_line_with(proc.stdout, "host connected", 30.0)
        read_line_with(proc.stdout, "streaming", 30.0)
        read_line_with(proc.stdout, "watchdog tripped", 30.0)  # nobody answered the samples
        out, err = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=30.0)
    assert proc.returncode == 0, err
    assert "removed" in out
    assert not os.path.lexists(link)
    assert truth.read_text().startswith("# hapticbox trace v1\n")


def test_emulate_exits_0_on_sigterm(tmp_path: Path) -> None:
    link = tmp_path / "dev"
    proc = _hbox("emulate", "--link", str(link))
    try:
        assert proc.stdout is not None
        read_line_with(proc.stdout, "->", 60.0)
        proc.terminate()
        _, err = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=30.0)
    assert proc.returncode == 0, err
    assert not os.path.lexists(link)


def test_emulate_with_two_seconds_prints_the_link_line_and_exits_0(tmp_path: Path) -> None:
    link = tmp_path / "two"
    proc = _hbox("emulate", "--seconds", "2", "--link", str(link))
    try:
        out, err = proc.communicate(timeout=120.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=30.0)
    assert proc.returncode == 0, err
    assert out.splitlines()[0].startswith(f"hbox emulate: {link} -> /dev/pts/")


@pytest.mark.parametrize(
    "argv",
    [
        ["emulate"],  # --link is required
        ["emulate", "--link", "x", "--seconds", "nan"],
        ["emulate", "--link", "x", "--seconds", "-1"],
        ["emulate", "--link", "x", "--bogus"],
    ],
)
def test_bad_flags_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_bad_parameter_sets_and_links_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    link = str(tmp_path / "l")
    assert main(["emulate", "--link", link, "--set", "sim.plant.gear_ratio=-1"]) == 2
    assert "gear_ratio" in capsys.readouterr().err
    assert main(["emulate", "--link", link, "--set", "sim.plant.gear_ratio=3.14159265358979"]) == 2
    assert "ratio of integers" in capsys.readouterr().err
    assert main(["emulate", "--link", link, "--params", str(tmp_path / "missing.toml")]) == 2
    capsys.readouterr()
    plain = tmp_path / "file"
    plain.write_text("")
    assert main(["emulate", "--link", str(plain), "--seconds", "1"]) == 2
    err = capsys.readouterr().err
    assert "not a symlink" in err
    assert len(err.strip().splitlines()) == 1
