"""Each real-time loop claims its own CPU: distinct CPUs for targets on one machine, a taken
``--cpu`` refused, and a claim that dies with its process."""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.target.loop.cpus import claim_cpu, lock_path
from hbox_test_io import read_line_with

EXE = Path(sys.executable).parent / "hbox-target"


def test_loops_get_distinct_cpus_then_share_the_last(tmp_path: Path) -> None:
    a = claim_cpu(None, [0, 1], tmp_path)
    b = claim_cpu(None, [0, 1], tmp_path)
    c = claim_cpu(None, [0, 1], tmp_path)
    assert (a.cpu, a.shared) == (1, False)
    assert (b.cpu, b.shared) == (0, False)
    assert "other targets' loops run on 1" in b.note
    assert (c.cpu, c.shared) == (1, True)
    assert "SHARED" in c.note
    a.release()
    d = claim_cpu(None, [0, 1], tmp_path)
    assert (d.cpu, d.shared) == (1, False)  # given back, taken again
    for claim in (b, c, d):
        claim.release()


def test_a_taken_or_foreign_cpu_is_refused(tmp_path: Path) -> None:
    a = claim_cpu(1, [0, 1], tmp_path)
    with pytest.raises(ParameterError, match=r"--cpu: CPU 1 already runs another target's loop \(pid \d+\)"):
        claim_cpu(1, [0, 1], tmp_path)
    with pytest.raises(ParameterError, match=r"--cpu: 7: not one of this process's CPUs \(0, 1\)"):
        claim_cpu(7, [0, 1], tmp_path)
    a.release()
    claim_cpu(1, [0, 1], tmp_path).release()


def test_a_claim_dies_with_its_process(tmp_path: Path) -> None:
    code = (
        "import sys; from pathlib import Path; from hapticbox.target.loop.cpus import claim_cpu; "
        f"c = claim_cpu(0, [0], Path({str(tmp_path)!r})); print('held', flush=True); sys.stdin.read()"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        read_line_with(proc.stdout, "held", 60.0)
        with pytest.raises(ParameterError, match=f"pid {proc.pid}"):
            claim_cpu(0, [0], tmp_path)
        proc.kill()  # SIGKILL: no chance to clean up; the kernel drops the lock
        proc.wait(30)
        claim_cpu(0, [0], tmp_path).release()
        assert lock_path(0, tmp_path).exists()  # the file stays; only the lock counts
    finally:
        proc.kill()
        proc.wait(30)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_second_target_on_a_taken_cpu_is_refused_and_says_so() -> None:
    first = subprocess.Popen(
        [str(EXE), "--id", "cpu-a", "--listen", f"tcp/127.0.0.1:{_free_port()}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert first.stdout is not None
        line = read_line_with(first.stdout, "cpu: pinned to cpu", 60.0)  # it says what it chose
        match = re.search(r"pinned to cpu (\d+)", line)
        assert match is not None
        cpu = int(match.group(1))
        second = subprocess.run(
            [str(EXE), "--id", "cpu-b", "--listen", f"tcp/127.0.0.1:{_free_port()}", "--cpu", str(cpu)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert second.returncode == 2, second.stdout + second.stderr
        assert f"--cpu: CPU {cpu} already runs another target's loop (pid " in second.stderr
    finally:
        first.send_signal(signal.SIGTERM)
        first.wait(30)


def test_a_claim_dropped_without_release_gives_the_cpu_back(tmp_path: Path) -> None:
    import gc

    claim = claim_cpu(0, [0], tmp_path)
    del claim  # a loop built and never run
    gc.collect()
    claim_cpu(0, [0], tmp_path).release()
