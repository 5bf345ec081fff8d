"""docs/protocol.md cannot drift from the code: its tables are compared with what the code defines.

A key, a message field (name, order, type, int range), a telemetry channel, a
command or event kind, a constant, a mode code, a safety state or a fault code
that changes in the code fails one of these tests until the document follows.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import typing
from typing import Any

import pytest
import zenoh
from hapticbox.common import keys, messages
from hapticbox.common.messages import CommandKind, EventKind, LoopStats, Message
from hapticbox.common.telemetry import MODE_CODES, NAMES, UNITS, Fault, SafetyState
from hbox_protocol_doc import code, number, tables

TABLES = tables()


def _message_tables() -> dict[str, tuple[str | None, list[dict[str, str]]]]:
    """class name -> (wire tag or None for a nested struct, rows), from ``message <Class> [tag]``."""
    out: dict[str, tuple[str | None, list[dict[str, str]]]] = {}
    for name, rows in TABLES.items():
        parts = name.split()
        if parts[0] == "message":
            assert len(parts) in (2, 3), f"table {name!r}: expected 'message <Class> [tag]'"
            out[parts[1]] = (parts[2] if len(parts) == 3 else None, rows)
    return out


MESSAGE_TABLES = _message_tables()


def _registered_messages() -> dict[str, type[Message]]:
    return {
        cls.__name__: cls
        for _, cls in inspect.getmembers(messages, inspect.isclass)
        if issubclass(cls, Message) and cls is not Message and cls.TYPE
    }


# --- keys ---------------------------------------------------------------------------


def _documented_key(topic: keys.Topic) -> str:
    """How the doc writes ``topic``'s key: a deploy or command names its sender, a host token
    its host and session."""
    base = f"{keys.ROOT}/<id>/{topic.value}"
    if topic in keys.NAMED:
        return f"{base}/<host>"
    if topic is keys.Topic.HOST:
        return f"{base}/<host>/<zid>"
    return base


def _built(topic: keys.Topic) -> str:
    dk = keys.DeviceKeys("box1")
    if topic is keys.Topic.COMMAND:
        return dk.command_as("alice")
    if topic is keys.Topic.DEPLOY:
        return dk.deploy_as("alice")
    if topic is keys.Topic.HOST:
        return dk.host_token("alice", "ab12")
    return dk.key(topic)


def test_per_device_keys_are_every_topic() -> None:
    documented = [code(row["key expression"]) for row in TABLES["keys"]]
    expected = [_documented_key(topic) for topic in keys.Topic]
    assert sorted(documented) == sorted(expected)
    # the same strings the code builds, with a real id, host and zid in their places
    built = {_built(t) for t in keys.Topic}
    fill = {"<id>": "box1", "<host>": "alice", "<zid>": "ab12"}
    filled = set()
    for k in documented:
        for hole, value in fill.items():
            k = k.replace(hole, value)
        filled.add(k)
    assert filled == built


def test_the_target_serves_the_named_and_the_bare_request_keys() -> None:
    dk = keys.DeviceKeys("box1")
    for topic in keys.NAMED:
        served = zenoh.KeyExpr(dk.served(topic))
        assert served.includes(zenoh.KeyExpr(dk.key(topic)))  # the bare key (schema-2 hosts)
        assert served.includes(zenoh.KeyExpr(f"{dk.key(topic)}/alice"))


def test_key_payloads_name_real_message_tags() -> None:
    tags = {cls.TYPE for cls in _registered_messages().values()}
    for row in TABLES["keys"]:
        for tag in (c for c in row["payload"].split("`")[1::2]):
            assert tag in tags, f"{row['key expression']}: {tag!r} is not a message tag"


def test_patterns() -> None:
    documented = {code(row["key expression"]) for row in TABLES["patterns"]}
    assert documented == {keys.ALL_ALIVE, keys.ALL_STATUS, keys.ALL_EVENTS, keys.ALL_TELEMETRY, keys.ALL}
    assert keys.pattern(keys.Topic.ALIVE) == keys.ALL_ALIVE


# --- messages ---------------------------------------------------------------------------


def test_every_message_and_loopstats_is_documented() -> None:
    registered = _registered_messages()
    documented = {name for name, (tag, _) in MESSAGE_TABLES.items() if tag is not None}
    assert documented == set(registered)
    assert MESSAGE_TABLES["LoopStats"][0] is None  # nested, no tag
    for name, (tag, _) in MESSAGE_TABLES.items():
        if tag is not None:
            assert tag == registered[name].TYPE, f"{name}: tag {registered[name].TYPE!r}, doc says {tag!r}"


def _wire_type(spec: Any) -> str:
    """How the doc writes a field spec's msgpack type."""
    kind = type(spec).__name__
    simple = {
        "_Int": "int",
        "_Float": "float",
        "_Str": "str",
        "_DeviceId": "str",
        "_Enum": "str",
        "_Bool": "bool",
        "_Nested": "map",
        "_Channels": "map",
    }
    if kind in simple:
        return simple[kind]
    if kind == "_Optional":
        return f"{_wire_type(spec.inner)} or nil"
    if kind == "_Tuple":
        return f"array of {_wire_type(spec.inner)}"
    if kind == "_Record":
        return "[" + ", ".join(_wire_type(s) for s in spec.items) + "]"
    raise AssertionError(f"no documented wire type for spec {kind}: add one here and in docs/protocol.md")


def _spec_of(cls: type, field: str) -> Any:
    hint = typing.get_type_hints(cls, include_extras=True)[field]
    (spec,) = hint.__metadata__
    return spec


@pytest.mark.parametrize("class_name", sorted(MESSAGE_TABLES))
def test_message_fields_match_the_dataclass(class_name: str) -> None:
    cls = LoopStats if class_name == "LoopStats" else _registered_messages()[class_name]
    _, rows = MESSAGE_TABLES[class_name]
    documented = [code(row["field"]) for row in rows]
    assert documented == [f.name for f in dataclasses.fields(cls)], "field names or order differ"
    for row in rows:
        name = code(row["field"])
        spec = _spec_of(cls, name)
        assert row["type"] == _wire_type(spec), f"{class_name}.{name}: type"
        inner = spec.inner if type(spec).__name__ == "_Optional" else spec
        if type(inner).__name__ == "_Int":
            lo, _, hi = row["range"].partition(" to ")
            assert (number(lo), number(hi)) == (inner.lo, inner.hi), f"{class_name}.{name}: range"
        if type(inner).__name__ == "_Float":
            expected = "finite" if inner.minimum is None else f">= {inner.minimum:g}"
            assert row["range"] == expected, f"{class_name}.{name}: range"


def test_command_and_event_kinds() -> None:
    assert [code(r["kind"]) for r in TABLES["command kinds"]] == [k.value for k in CommandKind]
    assert [code(r["kind"]) for r in TABLES["event kinds"]] == [k.value for k in EventKind]


def test_constants() -> None:
    for row in TABLES["constants"]:
        path = code(row["constant"])
        module_name, _, attr = path.rpartition(".")
        value = getattr(importlib.import_module(module_name), attr)
        text = code(row["value"])
        documented = type(value)(text) if not isinstance(value, str) else text
        assert documented == value, f"{path} = {value!r}, doc says {text}"


# --- telemetry, modes, safety ----------------------------------------------------------------


def test_telemetry_channels_in_order() -> None:
    documented = [(int(r["#"]), code(r["channel"])) for r in TABLES["telemetry channels"]]
    assert documented == list(enumerate(NAMES))


def test_telemetry_units() -> None:
    documented = {code(r["channel"]): r["unit"] for r in TABLES["telemetry channels"]}
    assert documented == UNITS


def test_mode_codes() -> None:
    documented = {code(r["mode"]): int(r["code"]) for r in TABLES["mode codes"]}
    assert documented == MODE_CODES


def test_safety_states() -> None:
    documented = [(int(r["code"]), r["state"], code(r["`status.state`"])) for r in TABLES["safety states"]]
    # the daemon publishes the state's name in lower case (target/service.py)
    assert documented == [(s.value, s.name, s.name.lower()) for s in SafetyState]


def test_fault_codes() -> None:
    rows = TABLES["fault codes"]
    assert [(int(r["code"]), r["fault"]) for r in rows] == [(f.value, f.name) for f in Fault]
    for r in rows:
        fault = Fault[r["fault"]]
        if fault not in (Fault.NONE, Fault.DEVICE):  # the daemon's status text: the name in lower case
            assert code(r["`status.faults` text"]) == fault.name.lower()
