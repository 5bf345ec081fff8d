"""The in-process rig: target and host in one process, real Zenoh on loopback."""

from __future__ import annotations

import itertools
import threading

import pytest
from hapticbox.common.errors import DeployRefusedError
from hapticbox.common.messages import CommandKind, Event, Status, TelemetryBatch
from hapticbox.common.params import ParameterSet
from hapticbox.host.rig import Rig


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
