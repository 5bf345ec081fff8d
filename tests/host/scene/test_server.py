"""The meshcat server: loopback only by default, --listen honoured, and it dies with its parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import urllib.request
from pathlib import Path
from typing import Any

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
