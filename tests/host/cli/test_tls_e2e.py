"""End to end with mutual TLS: ``hbox certs``, ``hbox-target --tls``, ``hbox ... --tls --as``.

Real certificates made by the CLI, a real ``hbox-target`` process on a loopback TLS port, the
real ``hbox`` commands. Without ``--tls``, a target refuses to listen beyond loopback unless
told ``--insecure``.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from hapticbox.host.cli.main import main
from hbox_test_io import read_line_with

REPO = Path(__file__).resolve().parents[3]
EXE = Path(sys.executable).parent / "hbox-target"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, str]]:
    certs = tmp_path_factory.mktemp("certs")
    assert main(["certs", str(certs), "--target", "tbox", "--operator", "alice", "--viewer", "bob"]) == 0
    endpoint = f"tls/127.0.0.1:{_free_port()}"
    proc = subprocess.Popen(
        # the largest overrun-storm bound: this test is about TLS, and a loaded machine faulted the loop
        [
            str(EXE),
            "--id",
            "tbox",
            "--tls",
            str(certs),
            "--listen",
            endpoint,
            "--set",
            "loop.overrun_storm=10000",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    read_line_with(proc.stdout, "ready", 60.0)
    yield certs, endpoint
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out


def hbox(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_an_operator_deploys_and_commands(
    secured: tuple[Path, str], capsys: pytest.CaptureFixture[str]
) -> None:
    certs, endpoint = secured
    net = ["--tls", str(certs), "--as", "operator:alice", "--connect", endpoint]
    code, out, err = hbox(capsys, "set", "environment.stiffness=3.5", *net)
    assert code == 0, err
    code, out, err = hbox(capsys, "status", *net)
    assert code == 0, err
    assert "tbox: idle" in out
    code, out, err = hbox(capsys, "start", "--seconds", "0.5", *net)
    assert code == 0, err
    assert "tbox: running" in out
    # the lease is in the certificate's name (the key of every command names it, the ACL checks it)
    assert "alice took the control lease" in out + err


def test_a_viewer_reads_but_cannot_deploy_or_command(
    secured: tuple[Path, str], capsys: pytest.CaptureFixture[str]
) -> None:
    certs, endpoint = secured
    net = ["--tls", str(certs), "--as", "viewer:bob", "--connect", endpoint]
    code, out, err = hbox(capsys, "params", *net)
    assert code == 0, err
    code, before, _ = hbox(capsys, "status", *net)
    assert code == 0
    code, _, err = hbox(capsys, "set", "environment.stiffness=99", *net)
    assert code != 0
    assert "nothing answered hbox/tbox/deploy/bob: access control refused it" in err
    code, _, err = hbox(capsys, "start", "--detach", *net)
    assert code != 0
    assert "nothing answered hbox/tbox/command/bob: access control refused it" in err
    code, out, _ = hbox(capsys, "params", *net)
    assert "stiffness = 99" not in out  # nothing changed
    code, after, _ = hbox(capsys, "status", *net)
    assert after.split(",")[1] == before.split(",")[1]  # same revision


def test_no_certificate_no_target(secured: tuple[Path, str], capsys: pytest.CaptureFixture[str]) -> None:
    _, endpoint = secured
    code, _, _ = hbox(capsys, "list", "--connect", endpoint.replace("tls/", "tcp/"))
    assert code != 0


def test_an_unknown_identity_is_refused_before_connecting(
    secured: tuple[Path, str], capsys: pytest.CaptureFixture[str]
) -> None:
    certs, endpoint = secured
    code, _, err = hbox(capsys, "status", "--tls", str(certs), "--as", "admin:eve", "--connect", endpoint)
    assert code == 2
    assert "--as: 'admin:eve': must be operator:NAME or viewer:NAME" in err
    code, _, err = hbox(capsys, "status", "--tls", str(certs), "--as", "operator:eve", "--connect", endpoint)
    assert code == 2
    assert "eve" in err


def test_plain_listening_beyond_loopback_needs_insecure() -> None:
    port = _free_port()
    refused = subprocess.run(
        [str(EXE), "--id", "open", "--listen", f"tcp/0.0.0.0:{port}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert refused.returncode == 2
    assert "tcp/0.0.0.0" in refused.stderr
    assert "--insecure" in refused.stderr
    proc = subprocess.Popen(
        [str(EXE), "--id", "open", "--listen", f"tcp/0.0.0.0:{port}", "--insecure"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        read_line_with(proc.stdout, "WARNING: plain links on tcp/0.0.0.0", 60.0)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
