"""host/launch.py: a real ``hbox-target`` started on loopback and found ready; a target that
does not start is an error that quotes its output; the free port is free."""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import uuid
from pathlib import Path

import pytest
from hapticbox.common.errors import HapticBoxError, LoopBenchError
from hapticbox.common.netconfig import host_config
from hapticbox.common.params import ParameterSet
from hapticbox.host.client import HostClient
from hapticbox.host.launch import (
    TargetProcess,
    free_port,
    hbox_target_command,
    launch_target,
    module_command,
)


def test_free_port_can_be_bound_on_loopback() -> None:
    port = free_port()
    assert 1024 <= port <= 65535
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # raises if it were taken


def test_the_command_is_the_installed_script_or_the_module() -> None:
    script = Path(sys.executable).parent / "hbox-target"
    expected = [str(script)] if script.exists() else module_command()
    assert hbox_target_command() == expected
    assert module_command() == [sys.executable, "-m", "hapticbox.target.daemon"]


def test_a_real_target_is_ready_reachable_and_stops_cleanly() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    target = launch_target(["--id", "launched", "--listen", endpoint])
    try:
        assert target.proc.poll() is None
        assert any("launched: ready" in line and endpoint in line for line in target.lines)
        with HostClient(host_config(None, connect=[endpoint]), timeout=10.0) as c:
            assert c.resolve("launched", timeout=10.0) == "launched"
            params = c.get_params("launched")
        assert ParameterSet.from_toml(params.toml).hash == ParameterSet.default().hash
    finally:
        code = target.stop()
    assert code == 0  # SIGTERM: the daemon's clean shutdown
    assert any("launched: stopped" in line for line in target.lines)


def test_a_target_that_exits_at_once_is_an_error_with_its_stderr() -> None:
    # the child's exit is the answer, not the (hour-long) ready timeout: a helper that waited
    # for the timeout would not answer within the 300 s below
    raised: list[BaseException] = []
    done = threading.Event()

    def launch() -> None:
        try:
            launch_target(["--id", "bad", "--clock", "sundial"], timeout=3600.0)
        except BaseException as exc:  # handed to the test thread
            raised.append(exc)
        finally:
            done.set()

    threading.Thread(target=launch, daemon=True).start()
    assert done.wait(300.0), "launch_target did not notice that the target had exited"
    assert len(raised) == 1
    assert isinstance(raised[0], HapticBoxError)
    text = str(raised[0])
    assert text.startswith("hbox-target did not start:\n")
    assert "--clock" in text  # argparse's message, on stderr
    assert "invalid choice: 'sundial'" in text


def test_the_daemons_own_error_is_quoted_and_the_callers_error_class_raised(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-set.toml"
    target = TargetProcess(
        ["--id", "bad", "--listen", f"tcp/127.0.0.1:{free_port()}", "--params", str(missing)],
        command=module_command(),
        name="the bench target",
        error=LoopBenchError,
    )
    try:
        with pytest.raises(LoopBenchError) as e:
            target.wait_ready()
    finally:
        code = target.stop()
    assert code == 2
    text = str(e.value)
    assert text.startswith("the bench target did not start:\n")
    assert "hbox-target: error:" in text  # the daemon's message, on stderr
    assert "no-such-set.toml" in text


def _children_with(marker: str) -> list[int]:
    """Pids of this process's children whose command line contains ``marker``."""
    out = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().decode(errors="replace")
            ppid = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == os.getpid() and marker in cmdline:
            out.append(int(proc.name))
    return out


def test_a_child_that_never_says_ready_times_out_and_is_stopped() -> None:
    marker = f"launch-test-{uuid.uuid4().hex}"
    never = [
        sys.executable,
        "-c",
        f"import time; print('warming up', flush=True); time.sleep(600)  # {marker}",
    ]
    with pytest.raises(HapticBoxError, match="^silent did not start:"):
        launch_target([], command=never, name="silent", timeout=0.5)
    assert _children_with(marker) == []  # launch_target stopped it, and reaped it
    target = TargetProcess([], command=never, name="silent")
    assert _children_with(marker) == [target.proc.pid]
    assert target.wait_for(lambda line: line == "warming up", 60.0)
    assert not target.wait_for(lambda line: "ready" in line, 0.2)
    assert target.stop() == -signal.SIGTERM  # SIGTERM ended it
    assert _children_with(marker) == []
