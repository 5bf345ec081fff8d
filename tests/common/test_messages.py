"""Messages: round trips, the wire form, every rejection, and fuzzing that only ever yields MessageError."""

from __future__ import annotations

import dataclasses
import math
import string
from typing import Any

import msgpack
import numpy as np
import pytest
from hapticbox.common import messages as M
from hapticbox.common.errors import MessageError, ParameterError
from hapticbox.common.messages import (
    ENCODING,
    MAX_MESSAGE_BYTES,
    MAX_TELEMETRY_BYTES,
    SCHEMA_VERSION,
    Command,
    CommandKind,
    DeviceSample,
    Event,
    EventKind,
    LoopStats,
    Message,
    ParamsMessage,
    Reply,
    Status,
    TelemetryBatch,
    decode_any,
)
from hapticbox.target.device.base import DeviceReading
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

INT64_MIN, INT64_MAX, UINT64_MAX = -(2**63), 2**63 - 1, 2**64 - 1
ALL_TYPES: list[type[Message]] = [DeviceSample, TelemetryBatch, Status, Command, ParamsMessage, Reply, Event]
TAGS = {
    DeviceSample: "sample",
    TelemetryBatch: "telemetry",
    Status: "status",
    Command: "command",
    ParamsMessage: "params",
    Reply: "reply",
    Event: "event",
}


# --- strategies ----------------------------------------------------------------

device_ids = st.text(alphabet=string.ascii_letters + string.digits + "_-", min_size=1, max_size=64)
finite = st.floats(allow_nan=False, allow_infinity=False)
nonneg = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)
int64 = st.integers(INT64_MIN, INT64_MAX)
uint64 = st.integers(0, UINT64_MAX)
counts = st.integers(0, INT64_MAX)
names = st.text(min_size=1, max_size=64)
hexes = st.text(alphabet="0123456789abcdef", min_size=1, max_size=128)

samples = st.builds(
    DeviceSample,
    t=finite,
    count=int64,
    edge_ticks=st.integers(-1, INT64_MAX),
    edge_count=int64,
    transducer_v=finite,
    amp_fault=st.booleans(),
    estop=st.booleans(),
)
loop_stats = st.builds(
    LoopStats,
    ticks=counts,
    misses=counts,
    lateness_p50=finite,
    lateness_p99=finite,
    lateness_max=finite,
    body_p50=nonneg,
    body_max=nonneg,
)
statuses = st.builds(
    Status,
    device_id=device_ids,
    state=names,
    revision=counts,
    param_hash=st.just("") | hexes,
    faults=st.lists(st.text(min_size=1, max_size=50), max_size=5).map(tuple),
    loop=loop_stats,
    t=finite,
)
commands = st.builds(
    Command, kind=st.sampled_from(CommandKind), host_id=st.text(min_size=1, max_size=128), seq=uint64
)
param_sets = st.builds(ParamsMessage, toml=st.text(max_size=300), revision=counts, hash=hexes)
error_pairs = st.lists(st.tuples(st.text(max_size=20), st.text(max_size=50)), max_size=5).map(tuple)
replies = st.one_of(
    st.builds(
        Reply, ok=st.just(True), revision=st.none() | counts, message=st.text(max_size=50), errors=st.just(())
    ),
    st.builds(
        Reply,
        ok=st.just(False),
        revision=st.none() | counts,
        message=st.text(max_size=50),
        errors=error_pairs,
    ),
)
events = st.builds(
    Event,
    device_id=device_ids,
    kind=st.sampled_from(EventKind) | names,
    detail=st.text(max_size=200),
    t=finite,
)
channel_names = st.from_regex(r"[A-Za-z_][A-Za-z0-9_.]{0,20}", fullmatch=True)


@st.composite
def batches(draw: st.DrawFn) -> TelemetryBatch:
    n = draw(st.integers(0, 40))
    chans = draw(
        st.dictionaries(
            channel_names,
            hnp.arrays(np.float64, n, elements=st.floats(width=64)),  # NaN and inf included
            max_size=6,
        )
    )
    return TelemetryBatch(draw(device_ids), draw(st.integers(0, UINT64_MAX - n)), n, chans)


any_message = st.one_of(samples, batches(), statuses, commands, param_sets, replies, events)


def pack(body: Any) -> bytes:
    data: bytes = msgpack.packb(body, use_bin_type=True)
    return data


def body_of(msg: Message) -> dict[str, Any]:
    """The decoded wire map of a message (to tamper with)."""
    body: dict[str, Any] = msgpack.unpackb(msg.encode(), raw=False)
    return body


SAMPLE = DeviceSample(
    t=0.5, count=10, edge_ticks=400, edge_count=9, transducer_v=0.25, amp_fault=False, estop=False
)
STATUS = Status(
    device_id="box1",
    state="active",
    revision=3,
    param_hash="ab" * 32,
    faults=("overheat", "late"),
    loop=LoopStats(
        ticks=100, misses=1, lateness_p50=1e-6, lateness_p99=1e-5, lateness_max=2e-5, body_p50=1e-4
    ),
    t=12.5,
)
COMMAND = Command(kind=CommandKind.START, host_id="host-a", seq=7)
PARAMS = ParamsMessage(toml="[loop]\nperiod = 0.001\n", revision=2, hash="0123abcd")
REPLY = Reply(ok=False, revision=None, message="refused", errors=(("loop.period", "must be > 0"),))
EVENT = Event(device_id="box1", kind="fault", detail="amplifier fault line", t=3.0)
BATCH = TelemetryBatch.from_arrays(
    "box1", 100, {"t": [0.0, 0.001, 0.002], "theta": np.array([1.0, 2.0, math.nan])}
)
EXAMPLES: list[Message] = [SAMPLE, BATCH, STATUS, COMMAND, PARAMS, REPLY, EVENT]


# --- constants -------------------------------------------------------------------


def test_constants() -> None:
    assert SCHEMA_VERSION == 2
    assert ENCODING == "application/msgpack"
    assert MAX_MESSAGE_BYTES == 1 << 20
    assert MAX_TELEMETRY_BYTES > MAX_MESSAGE_BYTES
    assert {cls: cls.TYPE for cls in ALL_TYPES} == TAGS
    assert TelemetryBatch.MAX_BYTES == MAX_TELEMETRY_BYTES
    assert all(cls.MAX_BYTES == MAX_MESSAGE_BYTES for cls in ALL_TYPES if cls is not TelemetryBatch)


# --- round trips -----------------------------------------------------------------


@given(any_message)
def test_round_trip_any_message(msg: Message) -> None:
    data = msg.encode()
    assert isinstance(data, bytes)
    again = type(msg).decode(data)
    assert type(again) is type(msg)
    assert again == msg
    assert decode_any(data) == msg
    assert again.encode() == data  # the encoding is deterministic


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_wire_form_is_a_versioned_map_of_exactly_the_fields(msg: Message) -> None:
    body = body_of(msg)
    assert list(body)[:2] == ["v", "type"]
    assert body["v"] == SCHEMA_VERSION
    assert body["type"] == TAGS[type(msg)]
    assert set(body) == {"v", "type"} | {f.name for f in dataclasses.fields(msg)}  # type: ignore[arg-type]


def test_decode_accepts_bytearray_and_memoryview() -> None:
    data = STATUS.encode()
    assert Status.decode(bytearray(data)) == STATUS  # type: ignore[arg-type]
    assert decode_any(memoryview(data)) == STATUS  # type: ignore[arg-type]


def test_status_wire_form_nests_loop_stats() -> None:
    body = body_of(STATUS)
    assert body["loop"] == {
        "ticks": 100,
        "misses": 1,
        "lateness_p50": 1e-6,
        "lateness_p99": 1e-5,
        "lateness_max": 2e-5,
        "body_p50": 1e-4,
        "body_max": 0.0,
    }
    assert body["faults"] == ["overheat", "late"]


def test_command_kind_is_its_value_on_the_wire_and_an_enum_after_decode() -> None:
    assert body_of(COMMAND)["kind"] == "start"
    assert Command.decode(COMMAND.encode()).kind is CommandKind.START
    assert Command(kind="stop", host_id="h", seq=0).kind is CommandKind.STOP  # type: ignore[arg-type]


def test_event_kind_is_stored_as_a_plain_str() -> None:
    event = Event(device_id="box1", kind=EventKind.DEPLOY, detail="revision 4", t=1.0)
    assert type(event.kind) is str
    assert event.kind == "deploy"
    assert Event.decode(event.encode()) == event


def test_reply_errors_round_trip_as_pairs() -> None:
    body = body_of(REPLY)
    assert body["errors"] == [["loop.period", "must be > 0"]]
    assert body["revision"] is None
    assert Reply.decode(REPLY.encode()).errors == (("loop.period", "must be > 0"),)


def test_reply_helpers() -> None:
    assert Reply.success(5, "deployed") == Reply(ok=True, revision=5, message="deployed", errors=())
    assert Reply.failure("no", (("a", "b"),)) == Reply(
        ok=False, revision=None, message="no", errors=(("a", "b"),)
    )
    err = ParameterError([("safety.torque_limit", "must be <= 2.74"), ("loop.period", "must be > 0")])
    reply = Reply.from_parameter_error(err, revision=3)
    assert not reply.ok
    assert reply.revision == 3
    assert reply.errors == (("safety.torque_limit", "must be <= 2.74"), ("loop.period", "must be > 0"))


def test_a_reply_of_many_long_non_ascii_field_errors_stays_under_the_byte_cap() -> None:
    """Review (issue 14): the field bounds are characters, and UTF-8 takes up to 4 bytes each:
    1024 errors of 4096 four-byte characters made a 16 MiB reply that could not be encoded."""
    wide = "\U0001d11e"  # 𝄞, 4 bytes in UTF-8
    errors = [(f"sim.operator.rows[{i}]", wide * 4096) for i in range(1024)]
    reply = Reply.from_parameter_error(ParameterError(errors), revision=2)
    data = reply.encode()
    assert len(data) <= M.MAX_MESSAGE_BYTES
    back = Reply.decode(data)
    kept, last = back.errors[:-1], back.errors[-1]
    assert len(kept) > 0
    # the kept ones are the first, in order, whole (4096 characters is within the field bound)
    assert kept == tuple(errors[: len(kept)])
    assert last == ("", f"({1024 - len(kept)} more errors)")
    # the budget is used: one more pair would not have fitted
    assert len(data) + len(msgpack.packb(kept[0])) > M.MAX_MESSAGE_BYTES - 64


def test_a_reply_counts_the_errors_beyond_its_1024_pairs() -> None:
    many = [(f"f{i}", "bad") for i in range(2000)]
    reply = Reply.from_parameter_error(ParameterError(many))
    assert len(reply.errors) == 1024
    assert reply.errors[:1023] == tuple(many[:1023])
    assert reply.errors[-1] == ("", "(977 more errors)")
    exactly = Reply.from_parameter_error(ParameterError(many[:1024]))
    assert exactly.errors == tuple(many[:1024])  # all of them fit: nothing to count
    Reply.decode(reply.encode())


def test_sample_from_device_reading() -> None:
    reading = DeviceReading()
    reading.t, reading.count, reading.edge_ticks, reading.edge_count = 0.25, 42, 123456, 41
    reading.transducer_v, reading.amp_fault, reading.estop = -0.5, True, False
    sample = DeviceSample.from_reading(reading)
    assert sample == DeviceSample(0.25, 42, 123456, 41, -0.5, True, False)
    assert DeviceSample.decode(sample.encode()) == sample


def test_numpy_scalars_are_normalized_to_python_types() -> None:
    values: list[Any] = [
        np.float64(0.5),
        np.int64(3),
        np.int32(-1),
        np.uint16(2),
        np.float32(0.25),
        np.bool_(True),
    ]
    sample = DeviceSample(*values, False)  # type: ignore[call-arg]
    assert type(sample.count) is int
    assert type(sample.edge_ticks) is int
    assert type(sample.t) is float
    assert type(sample.transducer_v) is float
    assert sample.amp_fault is True
    assert DeviceSample.decode(sample.encode()) == sample


def test_int_is_accepted_where_a_float_is_expected() -> None:
    event = Event(device_id="box1", kind="stop", detail="", t=3)
    assert type(event.t) is float
    body = body_of(event)
    body["t"] = 4  # another implementation may send an integral time as an int
    assert Event.decode(pack(body)).t == 4.0


def test_lists_are_normalized_to_tuples() -> None:
    status = dataclasses.replace(STATUS, faults=["a", "b"])  # type: ignore[arg-type]
    assert status.faults == ("a", "b")
    reply = Reply(ok=False, errors=[["f", "m"]])  # type: ignore[arg-type]
    assert reply.errors == (("f", "m"),)


def test_messages_are_frozen_and_hashable() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        STATUS.revision = 4  # type: ignore[misc]
    assert hash(STATUS) == hash(Status.decode(STATUS.encode()))
    assert len({COMMAND, Command.decode(COMMAND.encode())}) == 1


def test_status_may_have_no_parameter_hash() -> None:
    status = dataclasses.replace(STATUS, param_hash="", revision=0)
    assert Status.decode(status.encode()) == status


# --- telemetry batches ---------------------------------------------------------


def test_batch_channels_are_raw_little_endian_float64() -> None:
    body = body_of(BATCH)
    assert body["n"] == 3
    assert body["seq"] == 100
    assert body["channels"]["t"] == np.array([0.0, 0.001, 0.002], dtype="<f8").tobytes()
    assert len(body["channels"]["theta"]) == 8 * 3


@given(batches())
def test_batch_round_trip_is_bit_exact(batch: TelemetryBatch) -> None:
    again = TelemetryBatch.decode(batch.encode())
    assert list(again.channels) == list(batch.channels)
    for name, column in batch.channels.items():
        assert again.channels[name].dtype == np.float64
        assert again.channels[name].tobytes() == column.tobytes()


def test_batch_arrays_are_read_only_and_detached_from_the_input() -> None:
    buffer = np.array([1.0, 2.0, 3.0])
    batch = TelemetryBatch.from_arrays("box1", 0, {"x": buffer})
    buffer[0] = 99.0  # the caller reuses its buffer
    assert batch.channels["x"][0] == 1.0
    with pytest.raises(ValueError, match="read-only"):
        batch.channels["x"][0] = 5.0
    decoded = TelemetryBatch.decode(batch.encode())
    with pytest.raises(ValueError, match="read-only"):
        decoded.channels["x"][0] = 5.0
    with pytest.raises(TypeError):
        batch.channels["y"] = np.zeros(3)  # type: ignore[index]


def test_batch_converts_ints_and_float32_to_float64() -> None:
    batch = TelemetryBatch.from_arrays("box1", 0, {"a": [1, 2], "b": np.array([0.5, 1.5], dtype=np.float32)})
    assert batch.n == 2
    assert all(c.dtype == np.float64 for c in batch.channels.values())
    assert batch.channels["a"].tolist() == [1.0, 2.0]


def test_batch_from_arrays_with_no_channels() -> None:
    batch = TelemetryBatch.from_arrays("box1", 5, {})
    assert batch.n == 0
    assert TelemetryBatch.decode(batch.encode()) == batch


def test_batch_equality() -> None:
    same = TelemetryBatch.from_arrays("box1", 100, {"t": [0.0, 0.001, 0.002], "theta": [1.0, 2.0, math.nan]})
    assert same == BATCH  # NaN equals NaN here
    assert (
        TelemetryBatch.from_arrays("box1", 100, {"t": [0.0, 0.001, 0.002], "theta": [1.0, 2.0, 3.0]}) != BATCH
    )
    assert (
        TelemetryBatch.from_arrays("box1", 101, {"t": [0.0, 0.001, 0.002], "theta": [1, 2, math.nan]})
        != BATCH
    )
    assert BATCH != "not a batch"


def test_batch_larger_than_the_general_cap_round_trips() -> None:
    n = 200_000  # 1.6 MB: above MAX_MESSAGE_BYTES, below MAX_TELEMETRY_BYTES
    batch = TelemetryBatch.from_arrays("box1", 0, {"x": np.arange(n, dtype=np.float64)})
    data = batch.encode()
    assert len(data) > MAX_MESSAGE_BYTES
    assert decode_any(data) == batch


@pytest.mark.parametrize(
    ("channels", "why"),
    [
        ({"a": [1.0, 2.0], "b": [1.0]}, r"TelemetryBatch\.channels: unequal lengths \{'a': 2, 'b': 1\}"),
        ({"a": [[1.0, 2.0]]}, r"TelemetryBatch\.channels\['a'\]: expected a 1-D array, got shape \(1, 2\)"),
        ({"a": 1.0}, r"TelemetryBatch\.channels\['a'\]: expected a 1-D array, got shape \(\)"),
        ({"a": ["x", "y"]}, r"TelemetryBatch\.channels\['a'\]: expected real numbers, got dtype <U1"),
        ({"a": [True, False]}, r"TelemetryBatch\.channels\['a'\]: expected real numbers, got dtype bool"),
        ({"a": [1j]}, r"TelemetryBatch\.channels\['a'\]: expected real numbers, got dtype complex128"),
        ({"a": [[1.0], [1.0, 2.0]]}, r"TelemetryBatch\.channels\['a'\]: not an array of numbers"),
        ({"a b": [1.0]}, r"TelemetryBatch\.channels: channel name str 'a b' is not 1-64 characters"),
        ({"": [1.0]}, r"TelemetryBatch\.channels: channel name str '' is not"),
        ({"1a": [1.0]}, r"TelemetryBatch\.channels: channel name str '1a' is not"),
        ({3: [1.0]}, r"TelemetryBatch\.channels: channel name int 3 is not"),
        ({f"c{i}": [1.0] for i in range(257)}, r"TelemetryBatch\.channels: 257 channels is more than 256"),
    ],
)
def test_batch_from_arrays_rejections(channels: dict[Any, Any], why: str) -> None:
    with pytest.raises(MessageError, match=why):
        TelemetryBatch.from_arrays("box1", 0, channels)


def test_batch_constructor_rejections() -> None:
    with pytest.raises(
        MessageError, match=r"TelemetryBatch\.channels\['x'\]: 2 samples \(16 bytes\), expected n = 3"
    ):
        TelemetryBatch("box1", 0, 3, {"x": np.zeros(2)})
    with pytest.raises(
        MessageError, match=r"TelemetryBatch\.seq: seq 18446744073709551615 \+ n 2 overflows uint64"
    ):
        TelemetryBatch("box1", UINT64_MAX, 2, {"x": np.zeros(2)})
    assert TelemetryBatch("box1", UINT64_MAX, 1, {"x": np.zeros(1)}).seq == UINT64_MAX
    with pytest.raises(MessageError, match=r"TelemetryBatch\.channels: expected a mapping"):
        TelemetryBatch("box1", 0, 0, [])  # type: ignore[arg-type]
    with pytest.raises(MessageError, match=r"TelemetryBatch\.n: int -1 is out of range"):
        TelemetryBatch("box1", 0, -1, {})
    with pytest.raises(MessageError, match=r"TelemetryBatch\.device_id: invalid device id '\*'"):
        TelemetryBatch("*", 0, 0, {})


def tampered_batch(**changes: Any) -> bytes:
    body = body_of(BATCH)
    body.update(changes)
    return pack(body)


@pytest.mark.parametrize(
    ("payload", "why"),
    [
        (
            tampered_batch(n=4),
            r"TelemetryBatch\.channels\['t'\]: 3 samples \(24 bytes\), expected n = 4 \(32 bytes\)",
        ),
        (tampered_batch(n=2), r"TelemetryBatch\.channels\['t'\]: 3 samples \(24 bytes\), expected n = 2"),
        (
            tampered_batch(channels={"t": b"\x00" * 23}),
            r"TelemetryBatch\.channels\['t'\]: 23 bytes is not a whole",
        ),
        (
            tampered_batch(channels={"t": [1.0, 2.0, 3.0]}),
            r"TelemetryBatch\.channels\['t'\]: expected bytes, got list",
        ),
        (tampered_batch(channels={"t": "abc"}), r"TelemetryBatch\.channels\['t'\]: expected bytes, got str"),
        (
            tampered_batch(channels=[b"x"]),
            r"TelemetryBatch\.channels: expected a map of name to bytes, got list",
        ),
        (
            tampered_batch(channels={b"t": b"\x00" * 24}),
            r"TelemetryBatch\.channels: channel name bytes b't' is not",
        ),
        (
            tampered_batch(seq=-1),
            r"TelemetryBatch\.seq: int -1 is out of range: must be an integer >= 0 "
            r"and <= 18446744073709551615",
        ),
        (tampered_batch(n=True), r"TelemetryBatch\.n: bool True is not a number: must be an integer"),
        (tampered_batch(device_id="a/b"), r"TelemetryBatch\.device_id: invalid device id 'a/b'"),
    ],
)
def test_batch_decode_rejections(payload: bytes, why: str) -> None:
    with pytest.raises(MessageError, match=why):
        TelemetryBatch.decode(payload)
    with pytest.raises(MessageError, match=why):
        decode_any(payload)


def test_batch_above_its_own_cap_is_refused_before_unpacking() -> None:
    data = b"\x00" * (MAX_TELEMETRY_BYTES + 1)
    with pytest.raises(
        MessageError, match=rf"TelemetryBatch: payload of {MAX_TELEMETRY_BYTES + 1} bytes exceeds"
    ):
        TelemetryBatch.decode(data)
    with pytest.raises(MessageError, match=r"Message: payload of \d+ bytes exceeds"):
        decode_any(data)


# --- constructor rejections ------------------------------------------------------


def make(cls: type[Message], base: Message, **changes: Any) -> Message:
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}  # type: ignore[arg-type]
    fields.update(changes)
    return cls(**fields)


REJECTIONS: list[tuple[Message, dict[str, Any], str]] = [
    (SAMPLE, {"count": True}, r"DeviceSample\.count: bool True is not a number: must be an integer"),
    (SAMPLE, {"count": 1.0}, r"DeviceSample\.count: float 1\.0 is not an integer: must be an integer"),
    (SAMPLE, {"count": "1"}, r"DeviceSample\.count: str '1' is not a number: must be an integer"),
    (SAMPLE, {"count": 2**63}, r"DeviceSample\.count: int 9223372036854775808 is out of range"),
    (
        SAMPLE,
        {"edge_ticks": -2},
        r"DeviceSample\.edge_ticks: int -2 is out of range: must be an integer >= -1 and",
    ),
    (SAMPLE, {"t": math.nan}, r"DeviceSample\.t: float nan is not finite: must be a finite number"),
    (SAMPLE, {"t": math.inf}, r"DeviceSample\.t: float inf is not finite: must be a finite number"),
    (SAMPLE, {"t": 10**400}, r"DeviceSample\.t: int .* is too large for a float"),
    (SAMPLE, {"t": True}, r"DeviceSample\.t: bool True is not a number: must be a finite number"),
    (SAMPLE, {"t": None}, r"DeviceSample\.t: NoneType None is not a number: must be a finite number"),
    (
        SAMPLE,
        {"transducer_v": -math.inf},
        r"DeviceSample\.transducer_v: float -inf is not finite: must be a finite number",
    ),
    (SAMPLE, {"amp_fault": 1}, r"DeviceSample\.amp_fault: int 1 is not allowed: must be true or false"),
    (SAMPLE, {"estop": "no"}, r"DeviceSample\.estop: str 'no' is not allowed: must be true or false"),
    (STATUS, {"device_id": ""}, r"Status\.device_id: invalid device id '': empty"),
    (STATUS, {"device_id": "box#1"}, r"Status\.device_id: invalid device id 'box#1'.*'#' not allowed"),
    (STATUS, {"state": ""}, r"Status\.state: must not be empty"),
    (STATUS, {"state": "x" * 65}, r"Status\.state: 65 characters is more than 64"),
    (STATUS, {"revision": -1}, r"Status\.revision: int -1 is out of range"),
    (STATUS, {"revision": False}, r"Status\.revision: bool False is not a number: must be an integer"),
    (STATUS, {"param_hash": "ABCD"}, r"Status\.param_hash: 'ABCD' is not lowercase hex digits"),
    (STATUS, {"param_hash": "a" * 129}, r"Status\.param_hash: 129 characters is more than 128"),
    (STATUS, {"faults": ("ok", "")}, r"Status\.faults\[1\]: must not be empty"),
    (STATUS, {"faults": ("ok", 3)}, r"Status\.faults\[1\]: expected a str, got int 3"),
    (STATUS, {"faults": "overheat"}, r"Status\.faults: expected a list, got str 'overheat'"),
    (STATUS, {"faults": ("f",) * 65}, r"Status\.faults: 65 items is more than 64"),
    (STATUS, {"loop": {"ticks": 1}}, r"Status\.loop: expected a LoopStats, got dict"),
    (STATUS, {"t": math.nan}, r"Status\.t: float nan is not finite: must be a finite number"),
    (COMMAND, {"kind": "launch"}, r"Command\.kind: unknown CommandKind 'launch' \(one of 'start', 'stop'"),
    (COMMAND, {"kind": 1}, r"Command\.kind: expected a str, got int 1"),
    (COMMAND, {"host_id": ""}, r"Command\.host_id: must not be empty"),
    (COMMAND, {"seq": True}, r"Command\.seq: bool True is not a number: must be an integer"),
    (
        COMMAND,
        {"seq": -1},
        r"Command\.seq: int -1 is out of range: must be an integer >= 0 and <= 18446744073709551615",
    ),
    (COMMAND, {"seq": 2**64}, r"Command\.seq: int 18446744073709551616 is out of range"),
    (PARAMS, {"toml": b"x = 1"}, r"ParamsMessage\.toml: expected a str, got bytes"),
    (
        PARAMS,
        {"toml": "x" * (MAX_MESSAGE_BYTES + 1)},
        r"ParamsMessage\.toml: 1048577 characters is more than",
    ),
    (PARAMS, {"hash": ""}, r"ParamsMessage\.hash: must not be empty"),
    (PARAMS, {"hash": "xyz"}, r"ParamsMessage\.hash: 'xyz' is not lowercase hex digits"),
    (PARAMS, {"revision": 1.5}, r"ParamsMessage\.revision: float 1\.5 is not an integer: must be an integer"),
    (REPLY, {"ok": 0}, r"Reply\.ok: int 0 is not allowed: must be true or false"),
    (REPLY, {"ok": True}, r"Reply\.errors: an ok reply cannot carry errors"),
    (REPLY, {"revision": -3}, r"Reply\.revision: int -3 is out of range"),
    (REPLY, {"revision": True}, r"Reply\.revision: bool True is not a number: must be an integer"),
    (
        REPLY,
        {"errors": (("a", "b", "c"),)},
        r"Reply\.errors\[0\]: expected a list of 2 items, got (tuple|list)",
    ),
    (REPLY, {"errors": (("a", 1),)}, r"Reply\.errors\[0\]\[1\]: expected a str, got int 1"),
    (REPLY, {"errors": ("ab",)}, r"Reply\.errors\[0\]: expected a list of 2 items, got str 'ab'"),
    (REPLY, {"message": None}, r"Reply\.message: expected a str, got NoneType None"),
    (EVENT, {"kind": ""}, r"Event\.kind: must not be empty"),
    (EVENT, {"detail": 5}, r"Event\.detail: expected a str, got int 5"),
    (EVENT, {"t": -math.inf}, r"Event\.t: float -inf is not finite: must be a finite number"),
    (EVENT, {"device_id": None}, r"Event\.device_id: invalid device id None: must be a str"),
]


@pytest.mark.parametrize(("base", "changes", "why"), REJECTIONS, ids=lambda x: str(x)[:40])
def test_constructors_refuse_invalid_fields(base: Message, changes: dict[str, Any], why: str) -> None:
    with pytest.raises(MessageError, match=why):
        make(type(base), base, **changes)


def _wire_rejections() -> list[tuple[Message, dict[str, Any], str]]:
    """The REJECTIONS msgpack can carry (not 2**64, 10**400, or a LoopStats given as a dict)."""
    out = []
    for base, changes, why in REJECTIONS:
        if "loop" in changes:
            continue  # on the wire loop *is* a map: see test_nested_loop_stats_rejections
        try:
            pack(changes)
        except OverflowError:
            continue
        out.append((base, changes, why))
    return out


@pytest.mark.parametrize(("base", "changes", "why"), _wire_rejections(), ids=lambda x: str(x)[:40])
def test_decoders_refuse_the_same_fields(base: Message, changes: dict[str, Any], why: str) -> None:
    body = {**body_of(base), **changes}
    payload = pack(body)
    if len(payload) > MAX_MESSAGE_BYTES:
        why = rf"{type(base).__name__}: payload of \d+ bytes exceeds the {MAX_MESSAGE_BYTES}-byte limit"
    with pytest.raises(MessageError, match=why):
        type(base).decode(payload)
    with pytest.raises(MessageError, match=why):
        decode_any(payload)


def test_most_rejections_are_checked_on_the_wire_too() -> None:
    assert len(_wire_rejections()) >= len(REJECTIONS) - 4


def test_loop_stats_rejections() -> None:
    with pytest.raises(
        MessageError, match=r"LoopStats\.body_max: float -1e-06 is out of range: must be a finite number >= 0"
    ):
        LoopStats(body_max=-1e-6)
    with pytest.raises(
        MessageError, match=r"LoopStats\.ticks: bool True is not a number: must be an integer"
    ):
        LoopStats(ticks=True)
    with pytest.raises(
        MessageError, match=r"LoopStats\.lateness_p99: float nan is not finite: must be a finite number"
    ):
        LoopStats(lateness_p99=math.nan)
    assert LoopStats(lateness_p50=-1e-6).lateness_p50 == -1e-6  # early wake-ups are not an error


@pytest.mark.parametrize(
    ("loop", "why"),
    [
        ({"ticks": 1}, r"Status\.loop: missing field\(s\) 'misses', 'lateness_p50'"),
        ("fast", r"Status\.loop: expected a map, got str 'fast'"),
        (
            {**body_of(STATUS)["loop"], "ticks": True},
            r"Status\.loop\.ticks: bool True is not a number: must be an integer",
        ),
        (
            {**body_of(STATUS)["loop"], "lateness_max": math.nan},
            r"Status\.loop\.lateness_max: float nan is not finite: must be a finite number",
        ),
        ({**body_of(STATUS)["loop"], "jitter": 0.0}, r"Status\.loop: unknown field\(s\) 'jitter'"),
        ({**body_of(STATUS)["loop"], "v": 1}, r"Status\.loop: unknown field\(s\) 'v'"),
    ],
)
def test_nested_loop_stats_rejections(loop: Any, why: str) -> None:
    body = body_of(STATUS)
    body["loop"] = loop
    with pytest.raises(MessageError, match=why):
        Status.decode(pack(body))


# --- decode rejections: framing --------------------------------------------------


@pytest.mark.parametrize("cls", ALL_TYPES)
def test_wrong_type_is_refused(cls: type[Message]) -> None:
    for other in EXAMPLES:
        if type(other) is cls:
            continue
        with pytest.raises(MessageError, match=rf"{cls.__name__}\.type: wrong message type '{other.TYPE}'"):
            cls.decode(other.encode())


@pytest.mark.parametrize(
    ("payload", "why"),
    [
        (b"", "Message: empty payload"),
        (b"\xc1", r"Message: not a valid msgpack payload \(FormatError"),
        (b"\x93\x01", r"Message: not a valid msgpack payload \(ValueError: Unpack failed: incomplete input"),
        (pack({"v": 1}) + b"\x00", r"Message: not a valid msgpack payload \(ExtraData"),
        (b"\xa2\xff\xfe", r"Message: not a valid msgpack payload \(UnicodeDecodeError"),
        (b"\x81\x01\x02", r"Message: not a valid msgpack payload \(ValueError: .*not allowed for map key"),
        (pack([1, 2]), r"Message: expected a msgpack map, got list \[1, 2\]"),
        (pack(3), "Message: expected a msgpack map, got int 3"),
        (pack(None), "Message: expected a msgpack map, got NoneType None"),
        (pack({"type": "status"}), r"Message: missing field 'v' \(schema version\)"),
        (pack({"v": 1, "type": "status"}), r"Message\.v: unsupported schema version 1 \(expected 2\)"),
        (pack({"v": 0, "type": "status"}), r"Message\.v: unsupported schema version 0"),
        (pack({"v": True, "type": "status"}), r"Message\.v: bool True is not a number: must be an integer"),
        (pack({"v": "2", "type": "status"}), r"Message\.v: str '2' is not a number: must be an integer"),
        (pack({"v": 1.0, "type": "status"}), r"Message\.v: float 1\.0 is not an integer: must be an integer"),
        (pack({"v": 2}), r"Message: missing field 'type' \(message type tag\)"),
        (pack({"v": 2, "type": 3}), r"Message\.type: expected a str, got int 3"),
        (pack({"v": 2, "type": "bogus"}), r"Message\.type: unknown message type 'bogus' \(one of 'command'"),
        (pack({"v": 2, "type": "Status"}), r"Message\.type: unknown message type 'Status'"),
        (pack({"v": 2, "type": "status"}), r"Status: missing field\(s\) 'device_id', 'state'"),
        (pack({**body_of(COMMAND), "extra": 1}), r"Command: unknown field\(s\) 'extra'"),
        (pack({**body_of(COMMAND), b"seq": 1}), r"Command: unknown field\(s\) b'seq'"),
        (
            pack({k: v for k, v in body_of(COMMAND).items() if k != "seq"}),
            r"Command: missing field\(s\) 'seq'",
        ),
        (
            pack({**body_of(COMMAND), "kind": msgpack.ExtType(5, b"")}),
            r"Command\.kind: expected a str, got ExtType",
        ),
        (pack(msgpack.ExtType(5, b"abc")), r"Message: not a valid msgpack payload"),
        (b"\x91" * 5000 + b"\x00", r"Message: not a valid msgpack payload"),
    ],
)
def test_garbage_is_refused_with_a_reason(payload: bytes, why: str) -> None:
    with pytest.raises(MessageError, match=why):
        decode_any(payload)


def test_class_decode_names_its_own_type_for_framing_errors() -> None:
    with pytest.raises(MessageError, match="Status: empty payload"):
        Status.decode(b"")
    with pytest.raises(MessageError, match=r"Command\.v: unsupported schema version 1"):
        Command.decode(pack({**body_of(COMMAND), "v": 1}))
    with pytest.raises(MessageError, match=r"Event: expected a msgpack map, got list"):
        Event.decode(pack([]))


@pytest.mark.parametrize("not_bytes", ["text", None, 42, [1, 2]])
def test_non_bytes_input_is_refused(not_bytes: Any) -> None:
    with pytest.raises(MessageError, match=rf"Message: expected bytes, got {type(not_bytes).__name__}"):
        decode_any(not_bytes)
    with pytest.raises(MessageError, match=rf"Status: expected bytes, got {type(not_bytes).__name__}"):
        Status.decode(not_bytes)


def test_oversized_payloads_are_refused_before_unpacking() -> None:
    big = pack({**body_of(PARAMS), "toml": "x" * MAX_MESSAGE_BYTES})
    assert len(big) > MAX_MESSAGE_BYTES
    with pytest.raises(
        MessageError, match=r"ParamsMessage: payload of \d+ bytes exceeds the 1048576-byte limit"
    ):
        ParamsMessage.decode(big)
    with pytest.raises(
        MessageError, match=r"ParamsMessage: payload of \d+ bytes exceeds the 1048576-byte limit"
    ):
        decode_any(big)  # the telemetry cap does not apply to other types
    with pytest.raises(MessageError, match=r"Status: payload of 1048577 bytes exceeds"):
        Status.decode(b"\x00" * (MAX_MESSAGE_BYTES + 1))


def test_encode_refuses_a_message_too_big_to_decode() -> None:
    near = ParamsMessage(toml="x" * (MAX_MESSAGE_BYTES - 10), revision=0, hash="00")
    with pytest.raises(
        MessageError, match=r"ParamsMessage: encoded size \d+ bytes exceeds the 1048576-byte limit"
    ):
        near.encode()
    fits = ParamsMessage(toml="x" * (MAX_MESSAGE_BYTES - 100), revision=0, hash="00")
    assert ParamsMessage.decode(fits.encode()) == fits


def test_every_truncation_of_a_valid_payload_is_refused() -> None:
    for msg in EXAMPLES:
        data = msg.encode()
        name = type(msg).__name__
        for cut in range(len(data)):
            with pytest.raises(MessageError, match=r"^Message: (empty payload|not a valid)"):
                decode_any(data[:cut])
            with pytest.raises(MessageError, match=rf"^{name}: (empty payload|not a valid)"):
                type(msg).decode(data[:cut])


# --- fuzzing -----------------------------------------------------------------------


def decode_or_message_error(data: Any) -> None:
    """decode_any and every class decode: a message, or MessageError, nothing else."""
    for decode in [decode_any, *(cls.decode for cls in ALL_TYPES)]:
        try:
            result = decode(data)
        except MessageError:
            pass
        else:
            assert isinstance(result, Message)


@given(st.binary(max_size=512))
def test_random_bytes_raise_only_message_error(data: bytes) -> None:
    decode_or_message_error(data)


msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(INT64_MIN, UINT64_MAX)
    | st.floats()
    | st.text(max_size=20)
    | st.binary(max_size=40),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner, max_size=4),
    max_leaves=10,
)
field_names = st.sampled_from(sorted({f.name for cls in ALL_TYPES for f in dataclasses.fields(cls)}))  # type: ignore[arg-type]


@settings(max_examples=300)
@given(
    st.sampled_from([*TAGS.values(), "nope"]),
    st.dictionaries(field_names | st.text(max_size=8), msgpack_values, max_size=10),
)
def test_well_framed_random_fields_raise_only_message_error(tag: str, fields: dict[str, Any]) -> None:
    decode_or_message_error(pack({"v": SCHEMA_VERSION, "type": tag, **fields}))


@given(any_message, st.data())
def test_valid_payloads_with_one_field_replaced_raise_only_message_error(
    msg: Message, data: st.DataObject
) -> None:
    body = body_of(msg)
    name = data.draw(st.sampled_from(sorted(body)))
    body[name] = data.draw(msgpack_values)
    decode_or_message_error(pack(body))


@given(any_message, st.data())
def test_corrupted_payloads_raise_only_message_error(msg: Message, data: st.DataObject) -> None:
    raw = bytearray(msg.encode())
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    decode_or_message_error(bytes(raw))


def test_decode_raises_nothing_but_message_error_on_a_struct_field_forced_past_its_check() -> None:
    # A message that was tampered with after construction still cannot produce another exception.
    sample = DeviceSample(0.0, 0, -1, 0, 0.0, False, False)
    object.__setattr__(sample, "count", object())
    with pytest.raises(MessageError, match="DeviceSample: cannot encode"):
        sample.encode()


def test_internal_error_type_never_escapes() -> None:
    assert not issubclass(M._RuleError, MessageError)  # so a leak would fail the tests above
