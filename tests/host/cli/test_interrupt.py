"""Ctrl-C (SIGINT) ends every long-running hbox command with exit code 130, after its clean-up;
SIGTERM (a supervisor's stop) ends the servers with 0."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from hbox_test_io import read_line_with


def _hbox(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "hapticbox.host.cli.main", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stop(proc: subprocess.Popen[str], sig: int) -> tuple[str, str]:
    proc.send_signal(sig)
    try:
        return proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=30.0)


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 0)])
def test_router(sig: int, code: int) -> None:
    proc = _hbox("router", "--listen", f"tcp/127.0.0.1:{_free_port()}")
    assert proc.stdout is not None
    read_line_with(proc.stdout, "listening on", 60.0)
    _, err = _stop(proc, sig)
    assert proc.returncode == code, err


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 0)])
def test_emulate(sig: int, code: int, tmp_path: Path) -> None:
    link = tmp_path / "dev"
    proc = _hbox("emulate", "--link", str(link))
    assert proc.stdout is not None
    read_line_with(proc.stdout, "->", 60.0)
    out, err = _stop(proc, sig)
    assert proc.returncode == code, err
    assert "removed" in out  # the clean-up ran
    assert not os.path.lexists(link)
