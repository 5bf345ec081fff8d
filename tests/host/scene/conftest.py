"""Helpers for the scene tests: sockets a process listens on, a bounded line reader."""

from __future__ import annotations

import os
import socket
import struct
import time

import pytest
from hbox_test_io import read_line_with


def _decode(hexaddr: str) -> tuple[str, int]:
    host, port = hexaddr.split(":")
    raw = bytes.fromhex(host)
    if len(raw) == 4:
        addr = socket.inet_ntop(socket.AF_INET, raw[::-1])
    else:  # /proc/net/tcp6: four little-endian 32-bit words
        addr = socket.inet_ntop(
            socket.AF_INET6, b"".join(struct.pack("<I", w) for w in struct.unpack(">4I", raw))
        )
    return addr, int(port, 16)


def listening(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket ``pid`` listens on (from /proc, like ``ss -ltnp``)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            next(f)
            for line in f:
                parts = line.split()
                if parts[3] == "0A" and parts[9] in inodes:  # 0A: LISTEN
                    out.append(_decode(parts[1]))
    return out


def wait_gone(pid: int, timeout: float) -> bool:
    """True once ``pid`` no longer runs (a zombie counts as gone), within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.05)
    return False


class Procs:
    """The helpers above, as a fixture (test modules cannot import conftest under importlib mode)."""

    listening = staticmethod(listening)
    read_line_with = staticmethod(read_line_with)
    wait_gone = staticmethod(wait_gone)


@pytest.fixture
def procs() -> Procs:
    return Procs()
