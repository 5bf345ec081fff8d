"""The in-process rig: target and host in one process, real Zenoh on loopback."""

from __future__ import annotations

import itertools
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hapticbox.common.errors import DeployRefusedError, ParameterError
from hapticbox.common.messages import CommandKind, Event, Status, TelemetryBatch
from hapticbox.common.params import ParameterSet
from hapticbox.common.telemetry import NAMES as CHANNELS
from hapticbox.host.recorded import revision_sets
from hapticbox.host.recording import load
from hapticbox.host.rig import Rig, check_script


@pytest.mark.parametrize(("clock", "in_process"), [("virtual", True), ("realtime", False)])
def test_rig_round_trip(clock: str, in_process: bool) -> None:
    pset = ParameterSet.default().with_values({"safety.watchdog": False, "environment.stiffness": 1.0})
    with Rig(pset, clock=clock, loop_in_process=in_process) as rig:
        c, dev = rig.client, rig.device_id
        assert c.list_targets() == [dev]
        assert c.get_params(dev).hash == pset.hash
        batches: list[TelemetryBatch] = []
        enough = threading.Event()
        events: list[Event] = []
        got_event = threading.Event()
        status: list[Status] = []
        running = threading.Event()

        def on_batch(b: TelemetryBatch) -> None:
            batches.append(b)
            if sum(x.n for x in batches) >= 500:
                enough.set()

        def on_status(s: Status) -> None:
            status.append(s)
            if s.state == "running":
                running.set()

        def on_event(e: Event) -> None:
            events.append(e)
            if e.kind == "start":
                got_event.set()

        c.subscribe_telemetry(dev, on_batch)
        c.subscribe_status(dev, on_status)
        c.subscribe_events(dev, on_event)
        c.command(dev, CommandKind.START)
        assert running.wait(10)
        assert got_event.wait(10)
        assert [e.kind for e in events][:2] == ["lease", "start"]  # it took the control lease first
        assert enough.wait(10)
        seqs = [b.seq for b in batches]
        assert all(a.seq + a.n == b.seq for a, b in itertools.pairwise(batches)), seqs[:5]
        with pytest.raises(DeployRefusedError, match=r"environment\.inertia") as info:
            c.deploy(dev, "[environment]\ninertia = -1.0\n")
        assert info.value.errors[0][0] == "environment.inertia"
        reply = c.deploy(dev, pset.with_values({"environment.stiffness": 2.0}).to_toml())
        assert reply.revision == 2
        assert c.get_params(dev).revision == 2


# --- the experiment methods: set, record, run -----------------------------------------------


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    pset = ParameterSet.default().with_values({"sim.operator.script": "demo"})
    with Rig(pset, device_id="exp") as r:
        yield r


def test_set_takes_dotted_names_as_keywords_or_as_they_are(rig: Rig) -> None:
    before = rig.client.get_params(rig.device_id).revision
    rev = rig.set(environment__stiffness=3.0, environment__damping=0.02)
    assert rev == before + 1
    assert rig.params().environment.stiffness == 3.0
    assert rig.params().environment.damping == 0.02
    assert rig.set(**{"environment.stiffness": 4.0}) == rev + 1
    assert rig.set({"environment.stiffness": 2.0}) == rev + 2
    assert rig.params().environment.stiffness == 2.0
    assert ParameterSet.from_toml(rig.sets[rev + 2]).environment.stiffness == 2.0
    with pytest.raises(ParameterError, match=r"environment\.stiffness") as info:
        rig.set(environment__stiffness=-1.0)  # refused before anything is sent
    assert info.value.errors[0][0] == "environment.stiffness"
    with pytest.raises(ParameterError, match="no field given"):
        rig.set()
    assert rig.client.get_params(rig.device_id).revision == rev + 2  # nothing deployed


def test_record_returns_named_arrays_with_units(rig: Rig) -> None:
    rec = rig.record(0.5)
    assert rec.n == 500  # 0.5 s at 1 kHz: that many sequence numbers
    assert set(rec.channels) == set(CHANNELS) - {"seq"}
    assert rec.units["velocity"] == "rad/s"
    assert rec.units["t"] == "s"
    assert rec.units["tau_out"] == "N·m"
    assert rec.velocity is rec["velocity"]
    assert all(len(v) == rec.n for v in rec.channels.values())
    assert (np.diff(rec.seq) == 1).all()
    assert rec.lost == 0
    assert len(rec.gaps) == 0
    assert rec.time[0] == 0.0
    assert rec.time[-1] == pytest.approx(0.499, abs=1e-6)  # device time, one period per tick
    with pytest.raises(KeyError, match="no channel 'nope'"):
        rec["nope"]
    with pytest.raises(ParameterError, match="seconds"):
        rig.record(0.0)


def test_run_applies_the_script_at_its_times_and_the_saved_file_keeps_every_set(
    rig: Rig, tmp_path: Path
) -> None:
    rev0 = rig.client.get_params(rig.device_id).revision
    rec = rig.run([(0.3, {"environment.stiffness": 5.0}), (0.6, {"environment__damping": 0.03})], 1.0)
    assert rec.n == 1000
    assert [(c.revision, dict(c.fields)) for c in rec.changes] == [
        (rev0 + 1, {"environment.stiffness": 5.0}),
        (rev0 + 2, {"environment__damping": 0.03}),
    ]
    assert rec.changes[0].t >= 0.3
    assert rec.changes[1].t >= 0.6
    revs = rec.revisions()
    assert [r for _, r in revs] == [rev0, rev0 + 1, rev0 + 2]
    assert revs[1][0] >= 0.3
    assert revs[2][0] >= 0.6
    assert (rec.safety_state[200:] == 1).any()  # run() started it (and stopped it at the end)
    path = rec.save(tmp_path / "run.h5")
    saved = load(path)
    assert saved.n == 1000
    assert saved.attrs["revision"] == rev0
    sets = revision_sets(saved.attrs)
    assert ParameterSet.from_toml(sets[rev0 + 1]).environment.stiffness == 5.0
    assert ParameterSet.from_toml(sets[rev0 + 2]).environment.damping == 0.03
    np.testing.assert_array_equal(saved.channels["revision"], rec.revision)


@pytest.mark.parametrize(
    ("script", "field"),
    [
        ([(0.5,)], "script[0]"),
        ([(-1.0, {"a": 1})], "script[0].t"),
        ([(float("nan"), {"a": 1})], "script[0].t"),
        ([(1.0, {"a": 1}), (0.5, {"a": 2})], "script[1].t"),
        ([(1.0, {})], "script[0].fields"),
    ],
)
def test_a_bad_script_is_refused_naming_the_step(script: list[Any], field: str) -> None:
    with pytest.raises(ParameterError) as info:
        check_script(script)
    assert info.value.errors[0][0] == field


# --- a failed start leaves nothing behind ------------------------------------------------

_SHM_CHECK = """
import os, sys
def leftovers():
    return [p for p in os.listdir("/dev/shm") if p.startswith(f"hbox-{os.getpid()}-")]
"""

_BAD_DEVICE = (
    _SHM_CHECK
    + """
from hapticbox.host.rig import Rig
if __name__ == "__main__":
    try:
        Rig(device="serial:/nonexistent/tty-for-the-rig-test")
    except Exception as e:
        print("refused:", type(e).__name__, e)
    print("left:", leftovers())
"""
)

_NO_GUARD = (
    _SHM_CHECK
    + """
from hapticbox.host.rig import Rig
try:  # no `if __name__ == "__main__":` guard: the spawned loop process runs this too, and fails
    Rig(device_id="noguard").close()
except Exception as e:
    if __name__ == "__mp_main__":
        raise  # the spawned loop process: it dies, as it does in any script without the guard
    print("refused:", type(e).__name__, e)
    print("left:", leftovers())
"""
)


@pytest.mark.parametrize(
    ("script", "why"),
    [(_BAD_DEVICE, "cannot open serial port"), (_NO_GUARD, 'if __name__ == "__main__":')],
    ids=["bad-device", "no-main-guard"],
)
def test_a_failed_start_releases_the_shared_memory(tmp_path: Path, script: str, why: str) -> None:
    main = tmp_path / "experiment.py"
    main.write_text(script, encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, str(main)], capture_output=True, text=True, timeout=180, check=False, cwd=tmp_path
    )
    out = proc.stdout
    refused = [line for line in out.splitlines() if line.startswith("refused:")]
    assert refused, out + proc.stderr
    assert why in refused[-1], out + proc.stderr
    assert out.splitlines()[-1] == "left: []", out
    assert "leaked shared_memory" not in proc.stderr, proc.stderr
