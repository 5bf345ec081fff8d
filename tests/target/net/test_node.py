"""TargetNode on a real zenoh stack (loopback): queryables, bad requests, publishers, liveliness."""

from __future__ import annotations

import threading
import time
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from hapticbox.common.errors import NetworkError
from hapticbox.common.keys import DeviceKeys, Topic
from hapticbox.common.messages import (
    ENCODING,
    MAX_MESSAGE_BYTES,
    Command,
    CommandKind,
    Deploy,
    Event,
    ParamsMessage,
    Reply,
    Status,
    TelemetryBatch,
)
from hapticbox.common.netconfig import target_config
from hapticbox.target.net import TargetNode, TargetService

from .conftest import DEVICE, FakeService, Rig, endpoint, free_port, wait_until

KEYS = DeviceKeys(DEVICE)


def _get(rig: Rig, key: str, payload: bytes | None = None, timeout: float = 2.0) -> list[Any]:
    kwargs: dict[str, Any] = {"timeout": timeout}
    if payload is not None:
        kwargs["payload"] = payload
        kwargs["encoding"] = zenoh.Encoding(ENCODING)
    return list(rig.host.get(key, **kwargs))


def _only_error(replies: list[Any]) -> Reply:
    assert len(replies) == 1
    err = replies[0].err
    assert err is not None, "expected an error reply"
    reply = Reply.decode(err.payload.to_bytes())
    assert not reply.ok
    return reply


def test_fake_service_is_a_target_service() -> None:
    assert isinstance(FakeService(), TargetService)


def test_params_query_answers_the_services_set(rig: Rig) -> None:
    replies = _get(rig, KEYS.params)
    assert len(replies) == 1
    msg = ParamsMessage.decode(replies[0].ok.payload.to_bytes())
    assert msg.hash == rig.service.current.hash
    assert msg.revision == 1


def test_deploy_and_command_queries_reach_the_service(rig: Rig) -> None:
    toml = "[safety]\ntorque_limit = 1.0\n"
    (r,) = _get(rig, KEYS.deploy, Deploy(toml, "h").encode())
    assert Reply.decode(r.ok.payload.to_bytes()).revision == 2
    (r,) = _get(rig, KEYS.command, Command(CommandKind.START, "h", 7).encode())
    assert Reply.decode(r.ok.payload.to_bytes()).message == "active"
    assert rig.service.request_calls() == [("deploy", toml), ("command", Command(CommandKind.START, "h", 7))]


_WRONG_VERSION = msgpack.packb({"v": 1, "type": "command", "kind": "start", "host_id": "h", "seq": 1})
_BAD_REQUESTS = {
    "garbage": b"\xc1\xff\x00garbage",
    "empty": b"",
    "not-a-map": msgpack.packb([1, 2, 3]),
    "wrong-version": _WRONG_VERSION,
    "wrong-type": Event(DEVICE, "x", "", 0.0).encode(),
    "bad-field": msgpack.packb(
        {"v": 2, "type": "command", "kind": "fly", "host_id": "h", "seq": 1, "force": False}
    ),
    "oversized": b"\x00" * (MAX_MESSAGE_BYTES + 1),
}


@pytest.mark.parametrize("key", [KEYS.deploy, KEYS.command], ids=["deploy", "command"])
@pytest.mark.parametrize("name", list(_BAD_REQUESTS))
def test_bad_request_gets_error_reply_and_service_is_not_called(rig: Rig, key: str, name: str) -> None:
    reply = _only_error(_get(rig, key, _BAD_REQUESTS[name]))
    assert reply.message.startswith("bad ")
    assert rig.service.request_calls() == []
    assert rig.node.stats.bad_requests == 1


def test_bad_request_reasons_are_specific(rig: Rig) -> None:
    assert "schema version 1" in _only_error(_get(rig, KEYS.command, _WRONG_VERSION)).message
    oversized = _only_error(_get(rig, KEYS.deploy, _BAD_REQUESTS["oversized"])).message
    assert f"{MAX_MESSAGE_BYTES}-byte limit" in oversized
    assert "'fly'" in _only_error(_get(rig, KEYS.command, _BAD_REQUESTS["bad-field"])).message


def test_a_query_without_payload_on_command_is_refused(rig: Rig) -> None:
    assert "empty payload" in _only_error(_get(rig, KEYS.command)).message
    assert rig.service.request_calls() == []


def test_service_exception_gets_error_reply_and_node_keeps_serving(rig: Rig) -> None:
    rig.service.fail_with = RuntimeError("boom")
    msg = _only_error(_get(rig, KEYS.command, Command(CommandKind.STOP, "h", 1).encode())).message
    assert "RuntimeError: boom" in msg
    rig.service.fail_with = None
    (r,) = _get(rig, KEYS.command, Command(CommandKind.STOP, "h", 2).encode())
    assert Reply.decode(r.ok.payload.to_bytes()).ok
    assert rig.node.stats.service_errors == 1


def test_params_with_no_set_loaded_is_an_error_reply(rig: Rig) -> None:
    rig.service.params = lambda: None  # type: ignore[method-assign]
    assert "no parameter set" in _only_error(_get(rig, KEYS.params)).message


def test_status_is_published_at_about_10_hz(rig: Rig) -> None:
    times: list[float] = []
    got = threading.Event()

    def on_status(sample: zenoh.Sample) -> None:
        Status.decode(sample.payload.to_bytes())
        times.append(time.monotonic())
        if len(times) >= 6:
            got.set()

    sub = rig.host.declare_subscriber(KEYS.status, on_status)
    try:
        assert got.wait(1.5), f"only {len(times)} status messages in 1.5 s"
        intervals = np.diff(times[1:])  # the first may be partial
        assert 0.05 < float(np.median(intervals)) < 0.2
    finally:
        sub.undeclare()


def _wait_matching(node: TargetNode, topic: Topic) -> None:
    assert wait_until(lambda: node.has_subscribers(topic)), f"no subscriber on {topic} seen"


def test_events_arrive_in_order_with_no_loss(rig: Rig) -> None:
    n = 500
    got: list[Event] = []
    done = threading.Event()

    def on_event(sample: zenoh.Sample) -> None:
        got.append(Event.decode(sample.payload.to_bytes()))
        if len(got) == n:
            done.set()

    assert not rig.node.has_subscribers(Topic.EVENTS)
    sub = rig.host.declare_subscriber(KEYS.events, on_event)
    try:
        _wait_matching(rig.node, Topic.EVENTS)
        results: list[bool] = []
        producer = threading.Thread(
            target=lambda: results.extend(
                rig.node.publish_event(Event(DEVICE, "fault", str(i), float(i))) for i in range(n)
            )
        )
        producer.start()
        producer.join(5.0)
        assert results == [True] * n
        assert done.wait(5.0), f"{len(got)} of {n} events arrived"
        assert [e.detail for e in got] == [str(i) for i in range(n)]
        assert rig.node.stats.events_dropped == 0
    finally:
        sub.undeclare()


def test_telemetry_2000_batches_arrive_in_order_with_no_loss(rig: Rig) -> None:
    n, k = 2000, 10
    seqs: list[int] = []
    last: list[TelemetryBatch] = []
    done = threading.Event()

    def on_batch(sample: zenoh.Sample) -> None:
        batch = TelemetryBatch.decode(sample.payload.to_bytes())
        seqs.append(batch.seq)
        if len(seqs) == n:
            last.append(batch)
            done.set()

    sub = rig.host.declare_subscriber(KEYS.telemetry, on_batch)
    try:
        _wait_matching(rig.node, Topic.TELEMETRY)
        for i in range(n):
            t = np.arange(i * k, (i + 1) * k, dtype=np.float64) * 1e-3
            accepted = rig.node.publish_telemetry(
                TelemetryBatch.from_arrays(DEVICE, i * k, {"t_s": t, "x_rad": -t})
            )
            assert accepted
        assert done.wait(10.0), f"{len(seqs)} of {n} batches arrived"
        assert seqs == [i * k for i in range(n)]
        np.testing.assert_array_equal(last[0].channels["t_s"], np.arange((n - 1) * k, n * k) * 1e-3)
        assert rig.node.stats.telemetry_dropped == 0
        # the sender counts a batch after its put returns, which may be after the subscriber
        # has it: wait for the count (it was 1999 ≠ 2000 on a loaded machine), never above n
        assert wait_until(lambda: rig.node.stats.telemetry_sent >= n, timeout=10.0)
        assert rig.node.stats.telemetry_sent == n
    finally:
        sub.undeclare()


def test_publish_telemetry_never_blocks_and_counts_drops(rig: Rig) -> None:
    node = TargetNode(rig.target, "box2", FakeService("box2"), telemetry_queue=64)
    batch = TelemetryBatch.from_arrays("box2", 0, {"x": np.zeros(10)})
    n = 100_000
    results: list[int] = []

    def publish_all() -> None:
        results.append(sum(node.publish_telemetry(batch) for _ in range(n)))

    try:
        # far more than the queue and the sender can take: a blocking publish would hang
        # here (the guard is a deadline, not a speed: 100 000 calls, 60 s)
        th = threading.Thread(target=publish_all, daemon=True)
        th.start()
        th.join(60.0)
        assert not th.is_alive(), "publish_telemetry blocked"
        (accepted,) = results
        assert node.stats.telemetry_dropped == n - accepted
        assert node.stats.telemetry_dropped > 0
        assert accepted >= 64
    finally:
        node.close()
    assert not node.publish_telemetry(batch)
    assert not node.publish_event(Event("box2", "x", "", 0.0))


def test_close_withdraws_the_token_and_stops_threads(rig: Rig) -> None:
    gone = threading.Event()
    seen = threading.Event()

    def on_alive(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            seen.set()
        elif sample.kind == zenoh.SampleKind.DELETE:
            gone.set()

    sub = rig.host.liveliness().declare_subscriber(KEYS.alive, on_alive, history=True)
    try:
        assert seen.wait(2.0)
        rig.node.close()
        assert gone.wait(2.0), "no liveliness DELETE after close()"
        assert not any(t.is_alive() for t in rig.node._threads)
        assert list(rig.host.get(KEYS.params, timeout=1.0)) == []  # queryables gone
        rig.node.close()  # idempotent
    finally:
        sub.undeclare()


def test_node_opens_and_closes_its_own_session_and_reports_a_taken_port() -> None:
    port = free_port()
    node = TargetNode(target_config(listen=endpoint(port)), "own", FakeService("own"))
    try:
        with pytest.raises(NetworkError, match="cannot open"):
            TargetNode(target_config(listen=endpoint(port)), "own2", FakeService("own2"))
    finally:
        node.close()
    assert node._session.is_closed()


def test_has_subscribers_rejects_unpublished_topics(rig: Rig) -> None:
    with pytest.raises(NetworkError, match="not a published topic"):
        rig.node.has_subscribers(Topic.ALIVE)
