"""The meshcat server: loopback only by default, --listen honoured, and it dies with its parent."""

from __future__ import annotations

import base64
import os
import signal
import socket
import struct
import subprocess
import sys
import textwrap
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hapticbox.common.errors import SceneError
from hapticbox.host.cli.main import main as hbox
from hapticbox.host.scene.server import MeshcatServer


def test_server_listens_on_loopback_only_and_serves_the_viewer(procs: Any) -> None:
    with MeshcatServer() as server:
        assert server.pid is not None
        socks = procs.listening(server.pid)
        assert len(socks) == 2  # ZMQ commands + web
        assert {addr for addr, _ in socks} == {"127.0.0.1"}, socks
        assert server.web_url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(server.web_url, timeout=5) as resp:
            assert resp.status == 200
            assert b"<html" in resp.read().lower()
        vis = server.visualizer()
        vis["probe"].set_property("visible", True)  # a command round trip
        pid = server.pid
    assert procs.wait_gone(pid, 5.0)


def test_listen_host_is_honoured(procs: Any) -> None:
    with MeshcatServer(listen="::1") as server:
        assert server.pid is not None
        addrs = {a for a, _ in procs.listening(server.pid)}
        assert addrs == {"::1", "127.0.0.1"}  # web on ::1, ZMQ still loopback v4
        assert server.web_url.startswith("http://[::1]:")


def test_a_listen_host_that_is_not_ours_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SceneError, match="not an address of this host"):
        MeshcatServer(listen="203.0.113.7")
    # TEST-NET-3 addresses: refused without a DNS query
    assert hbox(["view", "--local", "--seconds", "1", "--listen", "203.0.113.8"]) == 2
    assert "not an address of this host" in capsys.readouterr().err


_STARTER = textwrap.dedent(
    """
    import sys, threading, time
    from hapticbox.host.scene.server import MeshcatServer
    box = []
    def start():
        box.append(MeshcatServer().start())
    if sys.argv[1] == "thread":   # no PDEATHSIG from a worker thread: only the stdin pipe remains
        t = threading.Thread(target=start); t.start(); t.join()
    else:
        start()
    print("server", box[0].pid, flush=True)
    time.sleep(3600)
    """
)


@pytest.mark.parametrize("where", ["main", "thread"])
def test_server_dies_when_its_parent_is_killed(tmp_path: Path, where: str, procs: Any) -> None:
    script = tmp_path / "starter.py"
    script.write_text(_STARTER)
    parent = subprocess.Popen([sys.executable, str(script), where], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        pid = int(procs.read_line_with(parent.stdout, "server", 20.0).split()[1])
        assert procs.listening(pid)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=5)
        assert procs.wait_gone(pid, 5.0), f"meshcat server {pid} outlived its SIGKILLed parent"
    finally:
        parent.kill()
        parent.wait()


def _websocket(port: int) -> socket.socket:
    """A raw websocket client (RFC 6455 upgrade) that never reads what the server sends."""
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = s.recv(1)
        if not chunk:
            pytest.fail(f"the server closed the websocket upgrade: {head!r}")
        head += chunk
    assert head.startswith(b"HTTP/1.1 101"), head
    return s


def test_a_browser_that_vanishes_does_not_stall_the_commands() -> None:
    """A browser tab killed mid-stream (a TCP reset on its websocket) must not stop the server
    answering commands: meshcat's own bridge raised WebSocketClosedError out of its command
    handler, left the command unanswered, and `hbox view` died on the next timeout. Four
    clients send at once, so that commands queue at the server while a reset is handled."""
    with MeshcatServer() as server:
        clients = [server.visualizer(timeout=5.0) for _ in range(4)]
        port = int(server.web_url.rsplit(":", 1)[1].split("/", 1)[0])
        stop = threading.Event()
        failures: list[str] = []
        sent = [0] * len(clients)

        def hammer(j: int) -> None:
            i = 0
            while not stop.is_set() and not failures:
                try:
                    clients[j][f"probe{j}"].set_transform(np.diag([1.0 + 1e-3 * (i % 100), 1.0, 1.0, 1.0]))
                except Exception as e:
                    failures.append(f"client {j}, command {i}: {e!r}")
                    return
                i += 1
                sent[j] = i

        threads = [threading.Thread(target=hammer, args=(j,), daemon=True) for j in range(len(clients))]
        for t in threads:
            t.start()
        try:
            for _ in range(40):
                ws = _websocket(port)
                before = sum(sent)
                deadline = time.monotonic() + 10.0
                while sum(sent) < before + 40 and time.monotonic() < deadline and not failures:
                    time.sleep(0.005)  # the server writes to a client that does not read
                ws.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                ws.close()  # reset, as a killed browser's kernel sends
                if failures:
                    break
            before = sum(sent)
            deadline = time.monotonic() + 10.0
            while sum(sent) < before + 100 and time.monotonic() < deadline and not failures:
                time.sleep(0.01)  # every client still gets answers after the last reset
        finally:
            stop.set()
            for t in threads:
                t.join(10.0)
        assert not failures, failures
        assert sum(sent) >= before + 100, f"commands stopped being answered: {sent}"
        assert server.alive()
