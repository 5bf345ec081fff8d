"""examples/raw_client.py against a real ``hbox-target`` on loopback.

The target runs as its own process on a free port (multicast scouting off:
the defaults); the example runs as a subprocess, with only zenoh and msgpack.
Every wait is bounded: the daemon's ready line, the example's exit, a status.
"""

from __future__ import annotations

import ast
import re
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from hapticbox.common.messages import CommandKind, Status
from hapticbox.common.netconfig import host_config
from hapticbox.host.client import HostClient
from hapticbox.target.loop.telemetry import CHANNELS
from hbox_protocol_doc import code, tables
from hbox_test_io import read_line_with

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "raw_client.py"
DEVICE = "rawdoc"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_example_imports_only_zenoh_msgpack_and_the_standard_library() -> None:
    tree = ast.parse(EXAMPLE.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    assert names - set(sys.stdlib_module_names) == {"zenoh", "msgpack"}


@pytest.fixture(scope="module")
def target() -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    exe = Path(sys.executable).parent / "hbox-target"
    proc = subprocess.Popen(
        [str(exe), "--id", DEVICE, "--listen", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    try:
        read_line_with(proc.stdout, "ready", 60.0)
        yield endpoint
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            out, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out


def _line(out: str, prefix: str) -> str:
    found = [line for line in out.splitlines() if line.startswith(prefix)]
    assert found, f"no line starting {prefix!r} in:\n{out}"
    return found[0]


_QOS = re.compile(r"\(priority (\w+), congestion (\w+), express (on|off)\)$")


def _qos(line: str) -> tuple[str, str, str]:
    m = _QOS.search(line)
    assert m is not None, line
    return m.group(1), m.group(2), m.group(3)


def test_raw_client_against_a_real_target(target: str) -> None:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), "--connect", target, "--seconds", "2"],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    out = proc.stdout
    assert proc.returncode == 0, out + proc.stderr
    assert out.rstrip().endswith("done")

    assert _line(out, "targets:") == f"targets: {DEVICE}"

    status = _line(out, "status:")
    assert re.match(
        rf"status: {DEVICE} state=idle revision=1 hash=[0-9a-f]{{12}} faults=\[\] ticks=\d+", status
    )

    params = _line(out, "params:")
    assert re.match(r"params: revision=1 hash=[0-9a-f]{12} toml=\d+ characters", params)
    assert status.split("hash=")[1][:12] == params.split("hash=")[1][:12]

    assert "unsupported schema version 3 (expected 2)" in _line(out, "refused:")

    telemetry = _line(out, "telemetry:")
    m = re.match(r"telemetry: (\d+) samples in (\d+) batches, seq (\d+)\.\.(\d+), (\d+) channels", telemetry)
    assert m is not None, telemetry
    samples, batches, first, last, n_channels = map(int, m.groups())
    assert samples >= 1000  # 2 s at 1 kHz, with room for a loaded machine
    assert batches >= 10
    assert last - first + 1 == samples  # continuous: every seq once
    assert n_channels == len(CHANNELS)
    assert _line(out, "telemetry channels:").split()[2:] == list(CHANNELS)
    assert _line(out, "telemetry gaps:").startswith("telemetry gaps: none")

    assert _line(out, "start:").startswith("start: ok=True")
    assert _line(out, "running:").startswith("running: state=running")
    assert _line(out, "estop:").startswith("estop: ok=True")
    assert _line(out, "status after estop:") == "status after estop: state=estop faults=['estop_command']"
    events = [line for line in out.splitlines() if line.startswith("event:")]
    assert any("kind=start detail='from raw-client'" in e for e in events), events
    assert any("kind=estop detail='estop_command'" in e for e in events), events

    # the QoS the samples arrived with is the QoS docs/protocol.md states
    doc_qos = {
        code(r["key"]).split("/")[-1]: (r["priority"], r["congestion control"], r["express"])
        for r in tables()["qos"]
    }
    assert _qos(status) == doc_qos["status"]
    assert _qos(telemetry) == doc_qos["telemetry"]
    assert {_qos(e) for e in events} == {doc_qos["events"]}

    # the e-stop took effect: the target's own status, read independently, says so
    got = threading.Event()
    seen: list[Status] = []

    def on_status(s: Status) -> None:
        seen.append(s)
        got.set()

    with HostClient(host_config(connect=target), host_id="raw-client-test") as client:
        client.subscribe_status(DEVICE, on_status)
        assert got.wait(30.0), "no status within 30 s"
        assert seen[0].state == "estop"
        assert "estop_command" in seen[0].faults
        client.command(DEVICE, CommandKind.RESET)  # leave the target usable
