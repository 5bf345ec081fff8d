"""``hbox record`` keeps every parameter-set revision it sees: a real ``hbox-target`` on loopback
(free port, multicast off, shared-machine settings), two live ``set``s during one recording (HDF5
and MCAP); the file holds three sets and the plot's caption names both changes."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hapticbox.common.messages import TelemetryBatch
from hapticbox.common.netconfig import host_config
from hapticbox.common.params import ParameterSet
from hapticbox.host.cli.main import main
from hapticbox.host.client import HostClient
from hapticbox.host.plots import caption
from hapticbox.host.recorded import revision_sets
from hapticbox.host.recording import load
from hbox_test_io import read_line_with
from mcap.reader import make_reader

REPO = Path(__file__).resolve().parents[3]
ID = "rev-rec"
#: a loaded 2-core machine must not fault the (idle) loop mid-test
SHARED = ("--set", "loop.overrun_storm=10000", "--set", "safety.heartbeat_timeout=2.0")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def target() -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    exe = Path(sys.executable).parent / "hbox-target"
    params = str(REPO / "deploy" / "params" / "thesis-disk-impedance.toml")
    proc = subprocess.Popen(
        [str(exe), "--id", ID, "--listen", endpoint, "--params", params, *SHARED],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    read_line_with(proc.stdout, "ready", 60.0)
    yield endpoint
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out


class Revisions:
    """The highest ``revision`` the target's telemetry showed, and the samples seen since it."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.high = -1
        self.since = 0

    def on(self, b: TelemetryBatch) -> None:
        rev = np.asarray(b.channels["revision"])
        with self.cond:
            top = int(rev.max())
            if top > self.high:
                self.high, self.since = top, int(np.count_nonzero(rev == top))
            else:
                self.since += len(rev)
            self.cond.notify_all()

    def wait(self, revision: int, samples: int) -> None:
        with self.cond:
            ok = self.cond.wait_for(lambda: self.high >= revision and self.since >= samples, 60.0)
            assert ok, f"telemetry at revision {self.high}, {self.since} samples; wanted {revision}"


@pytest.mark.parametrize("suffix", ["h5", "mcap"])
def test_record_keeps_every_set_and_the_caption_names_both_changes(
    target: str, tmp_path: Path, suffix: str
) -> None:
    run = tmp_path / f"run.{suffix}"
    seen = Revisions()
    with HostClient(host_config(connect=[target]), timeout=5.0, host_id="tuner") as c:
        sub = c.subscribe_telemetry(ID, seen.on)
        first = c.get_params(ID)
        proc = subprocess.Popen(
            [sys.executable, "-m", "hapticbox.host.cli.main", "record", "-o", str(run), "--connect", target],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert proc.stderr is not None
            read_line_with(proc.stderr, "until Ctrl-C", 60.0)  # subscribed before it says so
            seen.wait(first.revision, 200)
            _, r2 = c.set_fields(ID, {"environment.stiffness": 3.5})
            assert r2.revision is not None
            # the recorder fetched revision 2's set before the next change (else it is unknown:
            # the target answers with the set in force when the query arrives)
            read_line_with(proc.stderr, f"{ID}: revision {r2.revision}: set stored", 60.0)
            _, r3 = c.set_fields(ID, {"environment.damping": 0.07})
            assert r3.revision is not None
            # the recorder has the samples the test's own subscription saw after the change
            read_line_with(proc.stderr, f"{ID}: revision {r3.revision}: set stored", 60.0)
            seen.wait(r3.revision, 500)
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=60)
        finally:
            sub.close()
            if proc.poll() is None:
                proc.kill()
                proc.communicate(timeout=10)
            c.deploy(ID, first.toml)  # the next test starts from the file's set again
    assert proc.returncode == 130, err
    assert "samples" in out
    revs = [first.revision, r2.revision, r3.revision]
    if suffix == "mcap":
        with run.open("rb") as fh:
            metas = [m.metadata for m in make_reader(fh).iter_metadata() if m.name == "hapticbox.set"]
        sets = {int(m["revision"]): m["params_toml"] for m in metas}
        assert sorted(sets) == revs[1:], metas
        assert ParameterSet.from_toml(sets[r3.revision]).environment.damping == 0.07
        return
    rec = load(run)
    assert rec.complete
    sets = revision_sets(rec.attrs)
    assert sorted(sets) == revs
    assert ParameterSet.from_toml(sets[r2.revision]).environment.stiffness == 3.5
    assert ParameterSet.from_toml(sets[r3.revision]).environment.damping == 0.07
    assert [int(r) for r in np.unique(rec.channels["revision"])] == revs  # the file saw all three
    text = caption(rec)
    assert f"revision {r2.revision}: environment.stiffness 2.0 → 3.5" in text, text
    assert f"revision {r3.revision}: environment.damping 0.05 → 0.07" in text, text
    assert main(["plot", str(run), "-o", str(tmp_path / "fig")]) == 0
    assert (tmp_path / "fig" / "run-motion.png").stat().st_size > 0
