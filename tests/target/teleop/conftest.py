"""Two real targets on loopback Zenoh (multicast scouting off): TargetDaemons with their loops in
their own processes (realtime clock), coupled through their TargetNodes' sessions.

Each :class:`Side` collects its daemon's telemetry batches and events (the daemon's pump
hands them over), and waits on counts and events, never on bare sleeps.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from hapticbox.common.messages import Command, CommandKind, Event, TelemetryBatch
from hapticbox.common.netconfig import target_config
from hapticbox.common.params import ParameterSet
from hapticbox.target.net.node import TargetNode
from hapticbox.target.service import TargetDaemon

HOST = "tester"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


def teleop_set(peer: str, role: str, script: str, **sections: dict[str, Any]) -> ParameterSet:
    """A coupling's set: no watchdog (the test is the host), an overrun storm of 10 s and a 2 s
    heartbeat timeout (the tests share a loaded 2-vCPU machine: a stall there is not what they
    test), ``sections`` over it."""
    data: dict[str, Any] = {
        "loop": {"overrun_storm": 10000},
        "controller": {"mode": "teleop-position-position"},
        "safety": {"watchdog": False, "heartbeat_timeout": 2.0},
        "teleop": {"peer": peer, "role": role},
        "sim": {"operator": {"script": script}},
    }
    for name, table in sections.items():
        if name == "sim":
            data["sim"] = {**data["sim"], **table}
        else:
            data[name] = {**data.get(name, {}), **table}
    return ParameterSet.from_dict(data)


@dataclass(repr=False)
class Side:
    """One target: its daemon and node, what its pump published, helpers to wait on it."""

    daemon: TargetDaemon
    node: TargetNode | None = None
    batches: list[TelemetryBatch] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    changed: threading.Condition = field(default_factory=threading.Condition)
    n_cmd: int = 0
    n_rows: int = 0  # rows seen, and of them rows while running (counted as they come: cheap
    n_running: int = 0  # to wait on, so the waiting test thread leaves the GIL to the daemons)
    last_state: float = -1.0
    last_age: float = -1.0
    last_gain: float = -1.0

    @property
    def id(self) -> str:
        return self.daemon.device_id

    def __repr__(self) -> str:  # short: a failing test's report shows it
        return f"Side({self.id}, {self.n_rows} rows, state {self.last_state:g})"

    def attach(self) -> None:
        def on_batch(b: TelemetryBatch) -> None:
            states = b.channels["safety_state"]
            with self.changed:
                self.batches.append(b)
                self.n_rows += len(states)
                self.n_running += int(np.count_nonzero(states == 1.0))
                self.last_state = float(states[-1])
                self.last_age = float(b.channels["peer_age"][-1])
                self.last_gain = float(b.channels["coupling_gain"][-1])
                self.changed.notify_all()

        def on_event(e: Event) -> None:
            with self.changed:
                self.events.append(e)
                self.changed.notify_all()

        self.daemon.publish_telemetry = on_batch
        self.daemon.publish_event = on_event

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        with self.changed:
            return self.changed.wait_for(predicate, timeout)

    def rows(self) -> int:
        return self.n_rows

    def since(self, first: int) -> dict[str, np.ndarray]:
        """Every channel of the rows from row ``first`` (a count of rows seen) on."""
        with self.changed:
            batches = list(self.batches)
        cat = {k: np.concatenate([b.channels[k] for b in batches]) for k in batches[0].channels}
        return {k: v[first:] for k, v in cat.items()}

    def state(self) -> float:
        return self.last_state

    def command(self, kind: CommandKind) -> None:
        self.n_cmd += 1
        reply = self.daemon.command(Command(kind, HOST, self.n_cmd))
        assert reply.ok, reply.message

    def deploy(self, pset: ParameterSet) -> None:
        reply = self.daemon.deploy(pset.to_toml(), HOST)
        assert reply.ok, reply

    def event(self, words: str, timeout: float = 5.0) -> Event:
        found: list[Event] = []

        def seen() -> bool:
            found[:] = [e for e in self.events if words in e.detail]
            return bool(found)

        assert self.wait(seen, timeout), (
            f"{self.id}: no event with {words!r}: {[e.detail for e in self.events]}"
        )
        return found[0]

    def close(self) -> None:
        self.daemon.close()
        if self.node is not None:
            self.node.close(timeout=0.5)


def start_side(device_id: str, pset: ParameterSet, listen: int, connect: int | None) -> Side:
    daemon = TargetDaemon(device_id, pset, realtime=True)
    side = Side(daemon)
    try:
        side.attach()
        daemon.start()
        config = target_config(
            listen=[f"tcp/127.0.0.1:{listen}"], connect=[f"tcp/127.0.0.1:{connect}"] if connect else None
        )
        side.node = TargetNode(config, device_id, daemon)
    except BaseException:  # a side half started (its loop process running) is closed, not leaked
        side.close()
        raise
    return side


@dataclass
class Pair:
    lead: Side
    foll: Side
    lead_port: int

    def deploy(self, **sections: dict[str, Any]) -> None:
        """Both sides' sets with ``sections`` (``leader=``/``follower=`` tables: one side)."""
        own_l = sections.pop("leader", {})
        own_f = sections.pop("follower", {})
        for s in (self.lead, self.foll):  # a test that failed half-way leaves no latch behind
            if s.state() >= 3:
                s.command(CommandKind.RESET)
                assert s.wait(lambda s=s: s.state() == 0.0, 5.0)
        self.foll.deploy(teleop_set(self.lead.id, "follower", "release", **sections, **own_f))
        self.lead.deploy(teleop_set(self.foll.id, "leader", "demo", **sections, **own_l))

    def run(self, seconds: float, *, until_fault: bool = False) -> tuple[dict[str, np.ndarray], ...]:
        """Start both (follower first), until both ran ``seconds`` of ticks (or, with
        ``until_fault``, one faulted), stop both; the rows of each while it ran."""
        first = (self.lead.rows(), self.foll.rows())
        running = (self.lead.n_running, self.foll.n_running)
        n = round(seconds * 1000)
        for s in (self.foll, self.lead):
            s.command(CommandKind.START)

        def done() -> bool:
            if until_fault and (self.lead.state() >= 3 or self.foll.state() >= 3):
                return True
            return self.lead.n_running - running[0] >= n and self.foll.n_running - running[1] >= n

        ok = self.lead.wait(done, 3 * seconds + 10) or self.foll.wait(done, 1.0)
        for s in (self.lead, self.foll):
            s.command(CommandKind.STOP)
        assert ok, (
            f"the run did not complete: ran {self.lead.n_running - running[0]} and "
            f"{self.foll.n_running - running[1]} of {n} ticks; {self.lead!r}, {self.foll!r}; "
            f"events {[(e.kind, e.detail) for e in self.lead.events[-3:]]} "
            f"{[(e.kind, e.detail) for e in self.foll.events[-3:]]}"
        )
        for s in (self.lead, self.foll):
            assert s.wait(lambda s=s: s.state() != 1.0 and s.state() != 2.0, 5.0)
        out = []
        for s, f in ((self.lead, first[0]), (self.foll, first[1])):
            rows = s.since(f)
            ran = rows["safety_state"] == 1
            out.append({k: v[ran] for k, v in rows.items()})
        return tuple(out)

    def reset(self) -> None:
        for s in (self.lead, self.foll):
            s.command(CommandKind.RESET)
            assert s.wait(lambda s=s: s.state() == 0.0, 5.0)


@pytest.fixture(scope="module")
def pair() -> Iterator[Pair]:
    lp, fp = free_port(), free_port()
    lead = start_side("tlead", teleop_set("tfoll", "leader", "demo"), lp, None)
    try:
        foll = start_side("tfoll", teleop_set("tlead", "follower", "release"), fp, lp)
    except BaseException:  # the leader's loop process must not outlive a failed setup
        lead.close()  # (a loaded CI run left one ticking for the rest of the session)
        raise
    p = Pair(lead, foll, lp)
    try:
        # both sides see each other's states (the link is up) before any test starts
        for s in (lead, foll):
            assert s.wait(lambda s=s: s.last_age == 0.0, 15.0)
        yield p
    finally:
        for s in (foll, lead):
            s.close()
