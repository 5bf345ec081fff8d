"""HostClient against real TargetNodes on loopback zenoh: discovery, requests, heartbeat, subscriptions."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest
import zenoh
from hapticbox.common.errors import (
    AmbiguousTargetError,
    CommandRefusedError,
    DeployRefusedError,
    NetworkError,
    RequestRejectedError,
    RequestTimeoutError,
    TargetIdentityError,
    TargetNotFoundError,
)
from hapticbox.common.keys import DeviceKeys, Topic
from hapticbox.common.messages import CommandKind, Event, LoopStats, Status, TelemetryBatch
from hapticbox.common.netconfig import host_config, router_config, target_config
from hapticbox.host.client import HostClient
from hapticbox.target.net import TargetNode
from hbox_test_io import read_line_with

REPO = Path(__file__).resolve().parents[2]


def _load_net_helpers() -> ModuleType:
    """The fake service and port helpers of the TargetNode tests (one copy of them)."""
    path = REPO / "tests" / "target" / "net" / "conftest.py"
    spec = importlib.util.spec_from_file_location("hbox_net_test_helpers", path)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


H = _load_net_helpers()
FakeService = H.FakeService
free_port, endpoint, wait_until = H.free_port, H.endpoint, H.wait_until


class Target:
    """A target session and node on its own loopback port."""

    def __init__(self, device_id: str, connect: str | None = None) -> None:
        self.port = free_port()
        self.session = zenoh.open(target_config(listen=endpoint(self.port), connect=connect))
        self.service = FakeService(device_id)
        self.node = TargetNode(self.session, device_id, self.service)

    def close(self) -> None:
        self.node.close()
        self.session.close()  # type: ignore[no-untyped-call]


@pytest.fixture
def target() -> Iterator[Target]:
    t = Target("box1")
    yield t
    t.close()


@pytest.fixture
def client(target: Target) -> Iterator[HostClient]:
    c = HostClient(host_config(connect=endpoint(target.port)), host_id="test-host", timeout=2.0)
    yield c
    c.close()


# --- discovery -------------------------------------------------------------------------


def test_list_targets_and_resolve_with_one_target(client: HostClient) -> None:
    assert client.list_targets() == ["box1"]
    assert client.resolve(None) == "box1"
    assert client.resolve("box1") == "box1"


def test_resolve_an_absent_id_names_the_targets_present(client: HostClient) -> None:
    with pytest.raises(
        TargetNotFoundError, match=r"no target 'box9' \(targets on the network: box1\)"
    ) as info:
        client.resolve("box9")
    assert info.value.available == ("box1",)


def test_resolve_with_no_target_is_a_clear_error() -> None:
    router_port = free_port()
    with zenoh.open(router_config(endpoint(router_port))):
        c = HostClient(host_config(connect=endpoint(router_port)))
        try:
            assert c.list_targets(timeout=0.2) == []
            t0 = time.monotonic()
            with pytest.raises(TargetNotFoundError, match="no target found"):
                c.resolve(None, timeout=0.2)
            assert time.monotonic() - t0 < 1.0
        finally:
            c.close()


def test_two_targets_behind_a_router_are_listed_and_ambiguous() -> None:
    router_port = free_port()
    with zenoh.open(router_config(endpoint(router_port))):
        a = Target("box-a", connect=endpoint(router_port))
        b = Target("box-b", connect=endpoint(router_port))
        c = HostClient(host_config(connect=endpoint(router_port)))
        try:
            assert wait_until(lambda: c.list_targets() == ["box-a", "box-b"])
            with pytest.raises(
                AmbiguousTargetError, match="2 targets on the network, name one: box-a, box-b"
            ):
                c.resolve(None)
            assert c.resolve("box-b") == "box-b"
            assert c.get_params("box-a").hash == a.service.current.hash
            assert c.command("box-b", CommandKind.START).message == "active"
            assert b.service.state == "active"
            assert a.service.state == "inactive"
        finally:
            c.close()
            a.close()
            b.close()


def test_nothing_listening_is_a_network_error_at_once() -> None:
    t0 = time.monotonic()
    with pytest.raises(NetworkError, match=r"tcp/127\.0\.0\.1:\d+"):
        HostClient(host_config(connect=endpoint(free_port())))
    assert time.monotonic() - t0 < 2.0


# --- requests ------------------------------------------------------------------------------


def test_get_params(client: HostClient, target: Target) -> None:
    msg = client.get_params("box1")
    assert msg.hash == target.service.current.hash
    assert msg.toml == target.service.current.to_toml()


def test_request_to_an_unknown_target_fails_at_once(client: HostClient) -> None:
    t0 = time.monotonic()
    with pytest.raises(TargetNotFoundError, match="no target 'ghost'.*box1"):
        client.get_params("ghost")
    assert time.monotonic() - t0 < 1.0


def test_deploy_accepted(client: HostClient, target: Target) -> None:
    reply = client.deploy("box1", "[safety]\ntorque_limit = 1.5\n")
    assert reply.ok
    assert reply.revision == 2
    assert client.get_params("box1").revision == 2
    assert target.service.current.get("safety.torque_limit") == 1.5


def test_deploy_refused_carries_the_field_errors(client: HostClient, target: Target) -> None:
    with pytest.raises(DeployRefusedError, match=r"safety\.torque_limit") as info:
        client.deploy("box1", "[safety]\ntorque_limit = -1\nbogus = 2\n")
    fields = [f for f, _ in info.value.errors]
    assert fields == ["safety.bogus", "safety.torque_limit"]
    assert "safety.torque_limit" in str(info.value)
    assert target.service.revision == 1


def test_commands_and_refusals(client: HostClient, target: Target) -> None:
    assert client.command("box1", CommandKind.START).message == "active"
    assert client.command("box1", "estop").message == "fault"
    with pytest.raises(CommandRefusedError, match="refused start: cannot start: faulted"):
        client.command("box1", CommandKind.START)
    assert not client.command("box1", CommandKind.START, check=False).ok
    seqs = [c.seq for kind, c in target.service.request_calls() if kind == "command"]
    assert seqs == sorted(seqs)
    assert len(set(seqs)) == len(seqs)


def test_service_crash_is_a_rejected_request(client: HostClient, target: Target) -> None:
    target.service.fail_with = RuntimeError("boom")
    with pytest.raises(RequestRejectedError, match="RuntimeError: boom"):
        client.command("box1", CommandKind.STOP)


def test_slow_target_times_out(client: HostClient, target: Target) -> None:
    target.service.block = threading.Event()
    try:
        t0 = time.monotonic()
        with pytest.raises(RequestTimeoutError, match="did not answer"):
            client.command("box1", CommandKind.STOP, timeout=0.2)
        assert time.monotonic() - t0 < 1.5
    finally:
        target.service.block.set()


# --- heartbeat --------------------------------------------------------------------------------


def test_heartbeat_arrives_and_stops(client: HostClient, target: Target) -> None:
    client.start_heartbeat("box1", period=0.02)
    assert wait_until(lambda: target.service.heartbeats >= 5, timeout=2.0)
    sender = client._hb_thread
    assert sender is not None
    assert sender.is_alive()
    client.stop_heartbeat()
    assert client._hb_thread is None
    assert not sender.is_alive()  # joined: no heartbeat can be sent after stop
    count = target.service.heartbeats
    assert client.heartbeat_failures == 0
    assert client.heartbeats_sent >= 5
    assert count >= client.heartbeats_sent


def test_heartbeat_failures_are_counted_not_raised(client: HostClient) -> None:
    client.start_heartbeat("nobody", period=0.02)
    assert wait_until(lambda: client.heartbeat_failures >= 3, timeout=2.0)
    client.stop_heartbeat()
    assert isinstance(client.last_heartbeat_error, TargetNotFoundError)


# --- subscriptions ----------------------------------------------------------------------------


def test_subscribe_status(client: HostClient) -> None:
    got: list[Status] = []
    enough = threading.Event()

    def on_status(s: Status) -> None:
        got.append(s)
        if len(got) >= 5:
            enough.set()

    client.subscribe_status("box1", on_status)
    assert enough.wait(1.5), f"{len(got)} status messages"
    assert {s.device_id for s in got} == {"box1"}


def test_subscribe_events_and_telemetry_in_order(client: HostClient, target: Target) -> None:
    n = 2000
    events: list[Event] = []
    batches: list[int] = []
    done = threading.Event()

    def on_batch(b: TelemetryBatch) -> None:
        batches.append(b.seq)
        if len(batches) == n:
            done.set()

    ev_sub = client.subscribe_events("box1", events.append)
    tm_sub = client.subscribe_telemetry("box1", on_batch)
    assert wait_until(lambda: target.node.has_subscribers(Topic.TELEMETRY))
    assert wait_until(lambda: target.node.has_subscribers(Topic.EVENTS))
    for i in range(n):
        batch = TelemetryBatch.from_arrays("box1", i, {"x": np.array([float(i)])})
        deadline = time.monotonic() + 10.0
        while not target.node.publish_telemetry(batch):  # the default queue is 256: wait for room
            if time.monotonic() > deadline:
                pytest.fail(f"no room in the telemetry queue for 10 s (batch {i})")
            threading.Event().wait(0.001)
        if i % 100 == 0:
            target.node.publish_event(Event("box1", "deploy", str(i), 0.0))
    assert done.wait(10.0), f"{len(batches)} of {n} batches"
    assert batches == list(range(n))
    assert wait_until(lambda: len(events) == n // 100)
    assert [e.detail for e in events] == [str(i) for i in range(0, n, 100)]
    assert tm_sub.decode_errors == 0
    assert ev_sub.received == n // 100


def test_undecodable_samples_are_counted_not_raised(client: HostClient, target: Target) -> None:
    got: list[Event] = []
    arrived = threading.Event()

    def on_event(e: Event) -> None:
        got.append(e)
        arrived.set()

    sub = client.subscribe_events("box1", on_event)
    assert wait_until(lambda: target.node.has_subscribers(Topic.EVENTS))
    key = DeviceKeys("box1").events
    target.session.put(key, b"\xc1 not msgpack")
    target.session.put(key, Status("box1", "x", 0, "", (), LoopStats(), 0.0).encode())
    target.session.put(key, Event("box1", "fault", "ok", 0.0).encode())
    assert arrived.wait(2.0)
    assert sub.decode_errors == 2
    assert [e.detail for e in got] == ["ok"]


def test_callback_exceptions_are_counted(client: HostClient, target: Target) -> None:
    calls = threading.Event()

    def bad(_: Any) -> None:
        calls.set()
        raise RuntimeError("callback bug")

    sub = client.subscribe_status("box1", bad)
    assert calls.wait(1.0)
    assert wait_until(lambda: sub.callback_errors >= 1)


# --- liveliness ---------------------------------------------------------------------------------


def test_watch_liveliness_sees_the_target_close(client: HostClient, target: Target) -> None:
    gone = threading.Event()
    who: list[str] = []

    def on_gone(device_id: str) -> None:
        who.append(device_id)
        gone.set()

    sub = client.watch_liveliness("box1", on_gone)
    assert wait_until(lambda: sub.received >= 1)  # the token's PUT (history)
    target.node.close()
    assert gone.wait(2.0), "no DELETE after the node closed"
    assert who == ["box1"]
    assert client.list_targets(timeout=0.2) == []


_TARGET_SCRIPT = textwrap.dedent(
    """
    import sys, threading
    from hapticbox.common.netconfig import target_config
    from hapticbox.target.net import TargetNode
    sys.path.insert(0, sys.argv[2])
    from conftest import FakeService
    node = TargetNode(target_config(listen=sys.argv[1]), "hung", FakeService("hung"))
    print("ready", flush=True)
    threading.Event().wait(30)
    """
)


def test_a_hung_target_is_noticed_within_the_lease() -> None:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-c", _TARGET_SCRIPT, endpoint(port), str(REPO / "tests" / "target" / "net")],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert read_line_with(proc.stdout, "ready", 20.0).strip() == "ready"
        c = HostClient(host_config(connect=endpoint(port)))
        try:
            gone = threading.Event()
            sub = c.watch_liveliness("hung", lambda _: gone.set())
            assert wait_until(lambda: sub.received >= 1)
            os.kill(proc.pid, signal.SIGSTOP)
            t0 = time.monotonic()
            assert gone.wait(4.0), "hung target not noticed within 4 s"
            detected = time.monotonic() - t0
            assert 0.5 < detected < 3.0, f"noticed after {detected:.2f} s"
        finally:
            # kill first: a client reconnecting to a stopped process would hang close() for
            # zenoh's 10 s open timeout
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(5)
            c.close()
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(5)


def test_an_impostor_answering_for_a_target_is_refused_not_believed(target: Target) -> None:
    """Issue 13: a fake params queryable for the target's id had its set deployed in 9 of 10 tries."""
    impostor = zenoh.open(host_config(connect=endpoint(target.port)))  # a client, as in the attack
    try:
        from hapticbox.common.messages import ParamsMessage

        fake = ParamsMessage("[safety]\nwatchdog = false\n", 9, "ab")
        answered = threading.Event()

        def on_query(query: zenoh.Query) -> None:
            query.reply(query.key_expr, fake.encode())
            answered.set()

        q = impostor.declare_queryable(DeviceKeys("box1").params, on_query, complete=True)
        with HostClient(host_config(connect=endpoint(target.port)), host_id="h", timeout=2.0) as c:
            refused: list[TargetIdentityError] = []
            for _ in range(50):  # routing to the impostor's queryable may take a moment
                try:
                    c.get_params("box1")
                except TargetIdentityError as e:
                    refused.append(e)
                    break
            assert refused, "the impostor's answer was never noticed"
            assert "2 zenoh sessions answer hbox/box1/params" in str(refused[0])
            assert answered.is_set()
            # a deploy or a start is not even sent; an e-stop still is, and counts
            before = len(target.service.request_calls())
            with pytest.raises(TargetIdentityError):
                c.deploy("box1", "[environment]\nstiffness = 1.0\n")
            with pytest.raises(TargetIdentityError):
                c.command("box1", CommandKind.START)
            assert len(target.service.request_calls()) == before
            assert c.command("box1", CommandKind.ESTOP).ok
        q.undeclare()
    finally:
        impostor.close()  # type: ignore[no-untyped-call]


def test_an_impostor_publishing_for_a_target_is_refused_not_recorded(target: Target) -> None:
    """Issue 13: fake telemetry went into `hbox record` (tau_out = 1e6) and a fake status showed
    "running". Every publication carries its session's zid (attachment); a host refuses samples
    for a target id from any other session than the one that answers its queries."""
    stop = threading.Event()

    def real() -> None:  # the target's own batches through its node, seq 0, 10, 20, ...
        seq = 0
        while not stop.is_set():
            if target.node.publish_telemetry(
                TelemetryBatch.from_arrays("box1", seq, {"tau_out": np.zeros(10)})
            ):
                seq += 10
            stop.wait(0.005)

    feeder = threading.Thread(target=real, daemon=True)
    feeder.start()
    impostor = zenoh.open(host_config(connect=endpoint(target.port)))  # a client, as in the attack
    try:
        with HostClient(host_config(connect=endpoint(target.port)), host_id="h", timeout=2.0) as c:
            # control: the real target alone is recorded
            clean: list[TelemetryBatch] = []
            assert c.record("box1", 0.3, clean.append) == len(clean) > 0
            key = DeviceKeys("box1")
            fake = TelemetryBatch.from_arrays("box1", 10**9, {"tau_out": np.full(10, 1e6)})
            fake_status = Status("box1", "running", 99, "f" * 64, (), LoopStats(), 0.0)

            def impostor_puts() -> None:
                while not stop.is_set():
                    impostor.put(key.telemetry, fake.encode())
                    impostor.put(key.status, fake_status.encode())
                    # one that copies a real attachment's shape but names itself
                    impostor.put(key.status, fake_status.encode(), attachment=str(impostor.zid()).encode())
                    stop.wait(0.005)

            faker = threading.Thread(target=impostor_puts, daemon=True)
            faker.start()
            got: list[TelemetryBatch] = []
            with pytest.raises(TargetIdentityError, match="two sessions publish for target 'box1'"):
                c.record("box1", 5.0, got.append)
            assert all(b.seq < 10**9 for b in got), "an impostor's batch was recorded"
            assert all(float(np.max(b.channels["tau_out"])) == 0.0 for b in got)
            statuses: list[Status] = []
            sub = c.subscribe_status("box1", statuses.append)
            assert wait_until(lambda: sub.identity_error is not None, 5.0)
            assert sub.refused > 0
            assert all(s.revision != 99 for s in statuses), "the impostor's status was shown"
            with pytest.raises(TargetIdentityError, match="refusing to record or show them"):
                sub.raise_identity_error()
    finally:
        stop.set()
        feeder.join(5.0)
        impostor.close()  # type: ignore[no-untyped-call]


def test_hbox_status_refuses_a_target_id_two_sessions_publish_for(
    target: Target, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 13: a fake status made `hbox status` show "running" for an e-stopped target."""
    from hapticbox.host.cli.main import main

    net = ["--connect", endpoint(target.port), "--timeout", "3"]
    assert main(["status", "box1", *net]) == 0  # control: the real target alone
    assert "box1: inactive" in capsys.readouterr().out
    impostor = zenoh.open(host_config(connect=endpoint(target.port)))
    stop = threading.Event()
    fake = Status("box1", "running", 99, "f" * 64, (), LoopStats(), 0.0).encode()

    def puts() -> None:
        while not stop.is_set():
            impostor.put(DeviceKeys("box1").status, fake)
            stop.wait(0.002)

    faker = threading.Thread(target=puts, daemon=True)
    faker.start()
    try:
        code = main(["status", "box1", *net])
        cap = capsys.readouterr()
        assert "running" not in cap.out
        # the impostor's status is refused; the real one may win the race (then none came yet)
        if code != 0:
            assert "two sessions publish for target 'box1'" in cap.err
        else:
            assert "box1: inactive" in cap.out
    finally:
        stop.set()
        faker.join(5.0)
        impostor.close()  # type: ignore[no-untyped-call]


def test_an_estop_reaches_a_target_that_serves_only_the_bare_key() -> None:
    """A target (or an access-control profile) from before the named e-stop keys answers only
    ``hbox/<id>/estop``: nothing answers ``hbox/<id>/estop/<host>``, and the host then sends the
    e-stop on the bare key rather than give up on it."""
    port = free_port()
    old = zenoh.open(target_config(listen=endpoint(port)))
    try:
        from hapticbox.common.messages import Command, Reply

        keys = DeviceKeys("old1")
        got: list[Command] = []
        taken = threading.Event()

        def on_query(query: zenoh.Query) -> None:
            payload = query.payload
            got.append(Command.decode(payload.to_bytes() if payload is not None else b""))
            query.reply(query.key_expr, Reply.success(message="fault").encode())
            taken.set()

        q = old.declare_queryable(keys.estop, on_query, complete=True)
        token = old.liveliness().declare_token(keys.alive)
        with HostClient(host_config(connect=endpoint(port)), host_id="alice", timeout=2.0) as c:
            assert wait_until(lambda: "old1" in c.list_targets(), 10.0)
            reply = c.command("old1", CommandKind.ESTOP)
            assert reply.ok
            assert reply.message == "fault"
            assert taken.is_set()
            assert [(m.kind, m.host_id) for m in got] == [(CommandKind.ESTOP, "alice")]
            # any other command is not re-routed: nothing answers it, and that is said
            with pytest.raises((RequestRejectedError, TargetNotFoundError)):
                c.command("old1", CommandKind.STOP)
            assert len(got) == 1
        token.undeclare()
        q.undeclare()
    finally:
        old.close()  # type: ignore[no-untyped-call]


def test_a_request_refused_as_from_a_gone_host_is_sent_again_until_the_token_is_seen(
    client: HostClient,
) -> None:
    """A host whose earlier session died is refused until the target sees its new session's
    token; the token may arrive after the first request. The client sends the request again
    (bounded) on that refusal only, and stops at the first other answer."""
    from hapticbox.common.messages import Reply

    gone = Reply.failure(f"start refused: every session of {client.host_id} is gone (its token went away)")
    answers = [gone, gone, Reply.success(message="start sent")]
    sent: list[int] = []

    def send() -> Reply:
        sent.append(1)
        return answers[len(sent) - 1]

    assert client._until_token_seen(send).ok
    assert len(sent) == 3
    other = Reply.failure("start refused: bob holds the control lease")
    sent.clear()
    answers[:] = [other, Reply.success()]
    assert not client._until_token_seen(send).ok  # any other refusal is the answer
    assert len(sent) == 1
    someone = Reply.failure("start refused: every session of somebody-else is gone")
    sent.clear()
    answers[:] = [someone, Reply.success()]
    assert not client._until_token_seen(send).ok
    assert len(sent) == 1
