"""The loop in its own process: shared-memory telemetry and commands, pipe deploys, parent death."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.errors import ParameterError
from hapticbox.common.params import ParameterSet
from hapticbox.target.loop.process import LoopProcess
from hapticbox.target.loop.telemetry import INDEX
from hapticbox.target.safety.layer import SafetyState
from hbox_test_io import read_line_with


def _wait_rows(lp: LoopProcess, n: int, timeout: float = 10.0) -> np.ndarray:
    got: list[np.ndarray] = []
    deadline = time.monotonic() + timeout
    count = 0
    while count < n and time.monotonic() < deadline:
        _, rows = lp.ring.drain()
        got.append(rows)
        count += len(rows)
        if len(rows) == 0:
            time.sleep(0.01)  # polling a ring: nothing to wait on but time
    assert count >= n, f"only {count} telemetry rows in {timeout} s"
    return np.concatenate(got)


@pytest.fixture
def lp() -> LoopProcess:
    pset = ParameterSet.default().with_values(
        {"safety.watchdog": False, "environment.stiffness": 2.0, "sim.operator.script": "slow-sweep"}
    )
    proc = LoopProcess(pset, realtime=False, capacity=1 << 16)
    proc.start()
    yield proc  # type: ignore[misc]
    proc.close()


def test_telemetry_and_commands_cross_the_process_boundary(lp: LoopProcess) -> None:
    rows = _wait_rows(lp, 2000)
    seq = rows[:, INDEX["seq"]]
    np.testing.assert_array_equal(np.diff(seq), 1)  # every tick, in order
    assert lp.ring.lost == 0
    assert rows[-1, INDEX["safety_state"]] == SafetyState.IDLE
    lp.control.start()
    lp.ring.drain()
    rows = _wait_rows(lp, 2000)
    assert rows[-1, INDEX["safety_state"]] == SafetyState.RUNNING
    lp.control.estop()
    lp.ring.drain()
    rows = _wait_rows(lp, 100)
    assert rows[-1, INDEX["safety_state"]] == SafetyState.ESTOP
    assert rows[-1, INDEX["tau_out"]] == 0.0
    stats, state, fault = lp.stats()
    assert state == "ESTOP"
    assert fault == "ESTOP_COMMAND"
    assert stats["ticks"] > 4000


def test_deploy_is_validated_in_the_loop_process(lp: LoopProcess) -> None:
    with pytest.raises(ParameterError, match="loop.rate: 2000 Hz differs"):
        lp.deploy(lp.pset.with_values({"loop.rate": 2000.0, "sim.plant.substeps": 10}), 2)
    lp.ring.drain()
    lp.deploy(lp.pset.with_values({"environment.stiffness": 3.0}), 7)  # returns once compiled
    lp.ring.drain()  # rows up to now may predate the swap at the next tick
    rows = _wait_rows(lp, 200)
    assert rows[-1, INDEX["revision"]] == 7
    rev = rows[:, INDEX["revision"]]
    assert set(np.unique(rev)) <= {1.0, 7.0}
    assert np.all(np.diff(rev) >= 0)  # one switch, at a tick boundary


def test_the_loop_process_dies_with_its_parent(tmp_path: object) -> None:
    script = textwrap.dedent(
        """
        import sys
        from hapticbox.common.params import ParameterSet
        from hapticbox.target.loop.process import LoopProcess
        if __name__ == "__main__":
            lp = LoopProcess(ParameterSet.default(), realtime=False)
            lp.start()
            print(lp._proc.pid, flush=True)
            sys.stdin.read()
        """
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    assert parent.stdout is not None
    child = int(read_line_with(parent.stdout, "", 30.0))
    os.kill(child, 0)  # alive
    parent.send_signal(signal.SIGKILL)
    parent.wait(10)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        with contextlib.suppress(ChildProcessError):  # not ours: init reaps it
            os.waitpid(child, os.WNOHANG)
        time.sleep(0.02)
    else:
        os.kill(child, signal.SIGKILL)
        pytest.fail("the loop process outlived its parent")


def test_a_late_answer_is_never_taken_for_the_next_request(lp: LoopProcess) -> None:
    """A deploy that times out is answered later: that answer must not become the next one's."""
    from hapticbox.common.errors import LoopProcessError

    rows = 10_000  # a set that takes a while to validate in the loop process
    t = ", ".join(f"{i * 0.001:.3f}" for i in range(rows))
    slow = ParameterSet.from_toml(
        f'[sim.operator]\nscript = "csv"\n[sim.operator.rows]\nt = [{t}]\ntheta = [{t}]\n'
    )
    with pytest.raises(LoopProcessError, match="did not answer 'deploy'"):
        lp.deploy(slow, 2, timeout=0.001)
    assert lp.deploy_unknown
    stats, state, _ = lp.stats(timeout=30.0)  # the deploy's "ok" arrives first, and is dropped
    assert isinstance(stats, dict)
    assert state == "IDLE"
    lp.deploy(ParameterSet.default(), 3, timeout=30.0)  # and the next deploy gets its own answer
    assert lp.revision == 3


def _environ(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes().decode(errors="replace")
    return dict(item.split("=", 1) for item in raw.split("\0") if "=" in item)


def test_the_loop_process_runs_one_blas_thread_unless_told_otherwise(
    lp: LoopProcess, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = lp._proc.pid
    assert pid is not None
    assert _environ(pid)["OPENBLAS_NUM_THREADS"] == "1"
    # a user's own choice is kept
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    other = LoopProcess(ParameterSet.default().with_values({"safety.watchdog": False}), realtime=False)
    try:
        other.start()
        pid = other._proc.pid
        assert pid is not None
        assert _environ(pid)["OPENBLAS_NUM_THREADS"] == "2"
    finally:
        other.close()
    assert os.environ["OPENBLAS_NUM_THREADS"] == "2"
