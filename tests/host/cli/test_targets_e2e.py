"""End to end: ``hbox-target`` as its own process, driven by the ``hbox`` CLI over real Zenoh.

Loopback only (a free port per test module), multicast scouting off (the
defaults), every wait bounded and on an event (a line from the daemon, a
reply, a status).
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from hapticbox.common.netconfig import host_config
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main
from hapticbox.host.client import HostClient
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
            "--params",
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


def test_network_options_work_before_the_command(target: str, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["--connect", target, "--timeout", "3", "list"])  # as deploy/zenoh's comments write it
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert cap.out.split() == ["e2e"]
    # the command's own option wins over the one before it: here the first one is unreachable
    code = main(["--connect", "tcp/127.0.0.1:9", "status", "--connect", target])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert "e2e: idle" in cap.out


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


def test_list_status_params_as_json(target: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = hbox(capsys, target, "list", "--json")
    assert code == 0
    assert json.loads(out) == ["e2e"]
    code, out, _ = hbox(capsys, target, "status", "--json")
    assert code == 0
    status = json.loads(out)
    assert (status["device_id"], status["state"], status["revision"]) == ("e2e", "idle", 1)
    assert status["loop"]["ticks"] >= 0
    assert isinstance(status["faults"], list)
    code, out, _ = hbox(capsys, target, "params", "--json")
    assert code == 0
    params = json.loads(out)
    assert params["revision"] == 1
    assert params["params"]["name"] == "thesis-disk-impedance"
    assert ParameterSet.from_toml(params["toml"]).hash == params["hash"]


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
    # the device's own figures, from the target's `device` answer
    assert rec.attrs["device_backend"] == "sim"
    assert rec.attrs["device_counts_per_rev"] == pytest.approx(14222.2222)
    assert rec.attrs["device_timebase_hz"] == 80e6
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


def test_record_without_seconds_records_until_ctrl_c(target: str, tmp_path: Path) -> None:
    run = tmp_path / "run.h5"
    seen = threading.Event()
    count = [0]

    def on(batch: object) -> None:
        count[0] += getattr(batch, "n", 0)
        if count[0] >= 1000:
            seen.set()

    proc = subprocess.Popen(
        [sys.executable, "-m", "hapticbox.host.cli.main", "record", "-o", str(run), "--connect", target],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stderr is not None
        read_line_with(proc.stderr, "until Ctrl-C", 60.0)
        # the target publishes ~1000 samples a second: once this process has seen 1000 after
        # the recorder subscribed, the recorder has had them too
        with HostClient(host_config(connect=[target]), timeout=5.0) as c:
            sub = c.subscribe_telemetry("e2e", on)
            try:
                assert seen.wait(60.0), f"only {count[0]} samples in 60 s"
            finally:
                sub.close()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    assert proc.returncode == 130, err
    rec = load(run)
    assert rec.complete  # closed properly after Ctrl-C
    assert rec.n > 0
    assert rec.lost == 0
    assert f"{run}: {rec.n} samples" in out


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 0)])
def test_start_stops_the_motor_on_ctrl_c_and_exits_130(target: str, sig: int, code: int) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "hapticbox.host.cli.main", "start", "--connect", target],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        read_line_with(proc.stdout, "start sent", 60.0)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    assert proc.returncode == code, err
    assert "e2e: stopped" in out  # the stop was sent before it exited


def test_scope_exits_130_on_ctrl_c(target: str) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "hapticbox.host.cli.main", "scope", "--connect", target, "--channels", "t"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        read_line_with(proc.stdout, "samples]", 60.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    assert proc.returncode == 130, err


def test_start_keeps_the_watchdog_fed(target: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = hbox(capsys, target, "start", "--seconds", "1.0")
    assert code == 0, err
    assert "e2e: running" in out  # what the target did, from its status
    assert "0 failed" in out


def _wait_state(client: HostClient, state: str, bound: float = 30.0) -> None:
    seen = threading.Event()
    sub = client.subscribe_status("e2e", lambda s: seen.set() if s.state == state else None)
    try:
        assert seen.wait(bound), f"the target never became {state}"
    finally:
        sub.close()


def test_start_ends_nonzero_as_soon_as_another_host_estops(
    target: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 14: `hbox start` stayed silent and exited 0 when the motor was e-stopped."""
    result: list[tuple[int, str, str]] = []
    runner = threading.Thread(target=lambda: result.append(hbox(capsys, target, "start", "--seconds", "120")))
    with HostClient(host_config(connect=[target]), host_id="other") as other:
        runner.start()
        _wait_state(other, "running")
        other.command("e2e", "estop")
        runner.join(30.0)  # long before its 120 s
        assert not runner.is_alive()
        code, out, err = result[0]
        assert code == 1
        assert "event estop: from other" in out
        assert "e2e: estop (faults: estop_command)" in out
        assert "the target is in estop: estop_command; `hbox reset` clears it" in err
        # and a start on an e-stopped target says so at once
        code, out, err = hbox(capsys, target, "start", "--seconds", "60")
        assert code == 1
        assert "the target is in estop" in err
        other.command("e2e", "reset")
        other.command("e2e", "release")  # the next test's host need not wait for the lease
        _wait_state(other, "idle")


def test_start_ends_nonzero_when_the_target_dies(capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    exe = Path(sys.executable).parent / "hbox-target"
    proc = subprocess.Popen(
        [str(exe), "--id", "e2e", "--listen", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        read_line_with(proc.stdout, "ready", 60.0)
        result: list[tuple[int, str, str]] = []
        runner = threading.Thread(
            target=lambda: result.append(hbox(capsys, endpoint, "start", "--seconds", "120"))
        )
        with HostClient(host_config(connect=[endpoint]), host_id="watcher") as watcher:
            runner.start()
            _wait_state(watcher, "running")
        proc.kill()
        runner.join(30.0)
        assert not runner.is_alive()
        code, _, err = result[0]
        assert code == 1
        assert "the target is gone" in err
    finally:
        proc.kill()
        proc.wait(30.0)


def test_no_target_exits_nonzero(capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"  # nothing listens here
    code, _, err = hbox(capsys, endpoint, "list")
    assert code == 2
    assert "cannot open the zenoh session" in err
    assert ".rs:" not in err  # no Rust source location in a user's message
    assert "/.cargo/" not in err


def test_bad_zenoh_file_is_named(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    cfg = tmp_path / "z.json5"
    cfg.write_text("{ mode: 'client', nonsense_key: 1 }")
    code = main(["list", "--zenoh", str(cfg)])
    err = capsys.readouterr().err
    assert code == 2
    assert str(cfg) in err


def test_start_ends_nonzero_when_another_host_forces_the_lease(
    target: str, capsys: pytest.CaptureFixture[str]
) -> None:
    result: list[tuple[int, str, str]] = []
    runner = threading.Thread(target=lambda: result.append(hbox(capsys, target, "start", "--seconds", "120")))
    with HostClient(host_config(connect=[target]), host_id="thief") as thief:
        runner.start()
        _wait_state(thief, "running")
        thief.command("e2e", "heartbeat", force=True)  # takes the lease over while it runs
        runner.join(30.0)
        assert not runner.is_alive()
        code, out, err = result[0]
        assert code == 1
        assert "event lease: thief took the control lease from" in out
        assert "thief took the control lease over: this command no longer has it" in err
        thief.command("e2e", "stop")
        thief.command("e2e", "release")
        _wait_state(thief, "idle")
