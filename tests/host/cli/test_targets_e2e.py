"""End to end: ``hbox-target`` as its own process, driven by the ``hbox`` CLI over real Zenoh.

Loopback only (a free port per test module), multicast scouting off (the
defaults), every wait bounded and on an event (a line from the daemon, a
reply, a status).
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
from hapticbox.host.recording import load
from hbox_test_io import read_line_with

REPO = Path(__file__).resolve().parents[3]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def target() -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    exe = Path(sys.executable).parent / "hbox-target"
    proc = subprocess.Popen(
        [
            str(exe),
            "--id",
            "e2e",
            "--listen",
            endpoint,
            "--set",
            str(REPO / "deploy" / "params" / "thesis-disk-impedance.toml"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    read_line_with(proc.stdout, "ready", 60.0)  # fails with what the daemon printed instead
    yield endpoint
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out
    assert "stopped" in out


def hbox(capsys: pytest.CaptureFixture[str], endpoint: str, *args: str) -> tuple[int, str, str]:
    code = main([*args, "--connect", endpoint])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_list_status_params(target: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = hbox(capsys, target, "list")
    assert code == 0
    assert out.split() == ["e2e"]
    code, out, _ = hbox(capsys, target, "status")  # the only target: id omitted
    assert code == 0
    assert "e2e: idle, revision 1" in out
    assert "ticks" in out
    code, out, _ = hbox(capsys, target, "params", "e2e")
    assert code == 0
    assert 'name = "thesis-disk-impedance"' in out


def test_unknown_target_is_named(target: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = hbox(capsys, target, "status", "nosuch")
    assert code == 2
    assert "no target 'nosuch' (targets on the network: e2e)" in err


def test_deploy_set_and_refusals(target: str, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[environment]\nstiffness = -2.0\n")
    code, _, err = hbox(capsys, target, "deploy", str(bad))
    assert code == 2
    assert "environment.stiffness: -2.0 is out of range" in err
    code, out, _ = hbox(capsys, target, "set", "environment.stiffness=3.5", "environment.damping=0.1")
    assert code == 0
    assert "environment.stiffness=3.5" in out
    code, out, _ = hbox(capsys, target, "params")
    assert "stiffness = 3.5" in out
    code, _, err = hbox(capsys, target, "set", "estimator.name=nosuch")
    assert code == 2
    assert "estimator.name: 'nosuch' is not a known estimator" in err
    code, out, _ = hbox(capsys, target, "params")
    assert "stiffness = 3.5" in out  # the refused set changed nothing
    good = REPO / "deploy" / "params" / "thesis-disk-impedance.toml"
    code, out, _ = hbox(capsys, target, "deploy", str(good), "--target", "e2e")
    assert code == 0
    assert "deployed revision" in out


def test_record_while_started_then_estop_and_reset(
    target: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    run = tmp_path / "run.h5"
    code, out, err = hbox(capsys, target, "record", "--seconds", "1.5", "-o", str(run), "--start")
    assert code == 0, err
    rec = load(run)
    assert rec.n > 1000  # every tick at 1 kHz
    assert rec.lost == 0
    assert rec.attrs["device_id"] == "e2e"
    assert "thesis-disk-impedance" in rec.attrs["params_toml"]
    states = rec.channels["safety_state"]
    assert (states == 1).any()  # it ran
    code, out, _ = hbox(capsys, target, "estop")
    assert code == 0
    code, out, _ = hbox(capsys, target, "status")
    assert "estop" in out
    code, out, _ = hbox(capsys, target, "reset")
    assert code == 0
    code, out, _ = hbox(capsys, target, "scope", "--seconds", "0.5", "--channels", "t,safety_state")
    assert code == 0
    assert "safety_state=0" in out  # idle after the reset


def test_start_keeps_the_watchdog_fed(target: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = hbox(capsys, target, "start", "--seconds", "1.0")
    assert code == 0
    assert "started" in out
    assert "0 failed" in out


def test_no_target_exits_nonzero(capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"  # nothing listens here
    code, _, err = hbox(capsys, endpoint, "list")
    assert code == 2
    assert "cannot open the zenoh session" in err


def test_bad_zenoh_file_is_named(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    cfg = tmp_path / "z.json5"
    cfg.write_text("{ mode: 'client', nonsense_key: 1 }")
    code = main(["list", "--zenoh", str(cfg)])
    err = capsys.readouterr().err
    assert code == 2
    assert str(cfg) in err
