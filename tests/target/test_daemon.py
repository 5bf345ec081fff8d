"""``hbox-target`` as a process: every stop signal ends it, whatever its output is attached to,
within a bounded time; no shared memory is left behind, even after a group SIGKILL."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from hapticbox.common.netconfig import host_config
from hapticbox.host.client import HostClient
from hapticbox.target.loop.process import SHM_DIR, remove_stale_segments
from hbox_test_io import read_line_with

EXE = Path(sys.executable).parent / "hbox-target"
#: the daemon's own deadline is 1.8 s; this bound only keeps a broken daemon from hanging the suite
EXIT_BOUND = 20.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _segments(pid: int) -> list[str]:
    return sorted(p.name for p in SHM_DIR.glob(f"hbox-{pid}-*"))


def _loop_pid(daemon_pid: int) -> int:
    """The daemon's loop process (its spawned child that is not multiprocessing's resource tracker)."""
    children = Path(f"/proc/{daemon_pid}/task/{daemon_pid}/children").read_text().split()
    for child in children:
        cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        if b"resource_tracker" not in cmdline:
            return int(child)
    raise AssertionError(f"no loop process among {children}")


class Target:
    def __init__(self, *, new_session: bool = False) -> None:
        self.endpoint = f"tcp/127.0.0.1:{_free_port()}"
        self.proc = subprocess.Popen(
            [str(EXE), "--id", "sig", "--listen", self.endpoint],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=new_session,
        )
        assert self.proc.stdout is not None
        self.stdout = self.proc.stdout
        read_line_with(self.stdout, "ready", 60.0)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(EXIT_BOUND)


@pytest.fixture
def target() -> Iterator[Target]:
    t = Target()
    yield t
    t.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_every_stop_signal_ends_the_daemon_safely(target: Target, sig: signal.Signals) -> None:
    pid = target.proc.pid
    assert _segments(pid)
    target.proc.send_signal(sig)
    out, _ = target.proc.communicate(timeout=EXIT_BOUND)
    assert target.proc.returncode == 0, out
    assert "sig: stopped" in out
    assert _segments(pid) == []


def test_a_reader_gone_from_stdout_does_not_keep_a_running_daemon_alive(target: Target) -> None:
    """Issue 14: with stdout on a pipe whose reader had gone, SIGTERM left the daemon hanging."""
    with HostClient(host_config(connect=[target.endpoint]), host_id="sig-test") as client:
        client.start_heartbeat("sig")
        client.command("sig", "start")
        target.stdout.close()  # the reader goes away: every later print hits a broken pipe
        pid = target.proc.pid
        target.proc.send_signal(signal.SIGTERM)
        assert target.proc.wait(EXIT_BOUND) == 0
        client.stop_heartbeat()
    assert _segments(pid) == []


def test_a_shutdown_that_cannot_finish_is_forced_within_its_deadline(target: Target) -> None:
    """A loop process that no longer runs (SIGSTOP) cannot be asked to stop: past the deadline
    the daemon kills it, removes its segment and exits."""
    pid = target.proc.pid
    loop = _loop_pid(pid)
    os.kill(loop, signal.SIGSTOP)
    target.proc.send_signal(signal.SIGTERM)
    out, _ = target.proc.communicate(timeout=EXIT_BOUND)
    assert target.proc.returncode == 3, out
    assert "shutdown took over 1.8 s: loop process ended, exiting now" in out
    assert not Path(f"/proc/{loop}").exists() or "zombie" in Path(f"/proc/{loop}/status").read_text()
    assert _segments(pid) == []


def test_segments_of_a_group_killed_target_are_removed_by_the_next() -> None:
    first = Target(new_session=True)
    pid = first.proc.pid
    try:
        assert _segments(pid)
        os.killpg(pid, signal.SIGKILL)  # daemon, loop process and resource tracker at once
        first.proc.wait(EXIT_BOUND)
        left = _segments(pid)
        assert left, "the kill left nothing behind: this test no longer tests anything"
    finally:
        first.close()
    second = Target()
    try:
        assert _segments(pid) == []  # removed before the new target said it was ready
        second.proc.send_signal(signal.SIGTERM)
        assert second.proc.wait(EXIT_BOUND) == 0
        assert "shared-memory segment(s) of dead targets" in second.stdout.read()  # buffered lines too
    finally:
        second.close()


def test_only_segments_of_dead_processes_of_this_user_are_removed(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True
    )
    dead = int(done.stdout)
    for name in (f"hbox-{dead}-00aa", f"hbox-{os.getpid()}-00bb", "hbox-x-00cc", "psm_00dd", f"hbox-{dead}"):
        (tmp_path / name).write_bytes(b"")
    assert remove_stale_segments(tmp_path) == [f"hbox-{dead}-00aa"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [f"hbox-{os.getpid()}-00bb", "hbox-x-00cc", "psm_00dd", f"hbox-{dead}"]
    )


def test_a_data_dir_that_is_not_a_folder_is_refused(tmp_path: Path) -> None:
    proc = subprocess.run(
        [str(EXE), "--data-dir", str(tmp_path / "nope")], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert f"--data-dir: '{tmp_path / 'nope'}' is not a folder" in proc.stderr
