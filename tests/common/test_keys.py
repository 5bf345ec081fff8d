"""Key expressions: the layout, id validation, wildcards (checked with real zenoh), parsing."""

from __future__ import annotations

import dataclasses
import string

import pytest
import zenoh
from hapticbox.common import keys
from hapticbox.common.errors import KeyExprError
from hapticbox.common.keys import (
    ALL,
    ALL_ALIVE,
    ALL_EVENTS,
    ALL_STATUS,
    ALL_TELEMETRY,
    DeviceKeys,
    ParsedKey,
    Topic,
    device_id_from_key,
    host_of_token,
    parse_key,
    pattern,
    sender_of,
    validate_device_id,
    validate_host_id,
)
from hypothesis import given
from hypothesis import strategies as st

ID_ALPHABET = string.ascii_letters + string.digits + "_-"
device_ids = st.text(alphabet=ID_ALPHABET, min_size=1, max_size=64)

# The layout, spelled out once here so a change to it fails a test.
EXPECTED = {
    "telemetry": "hbox/box-1/telemetry",
    "status": "hbox/box-1/status",
    "events": "hbox/box-1/events",
    "alive": "hbox/box-1/alive",
    "params": "hbox/box-1/params",
    "device": "hbox/box-1/device",
    "deploy": "hbox/box-1/deploy",
    "command": "hbox/box-1/command",
    "estop": "hbox/box-1/estop",
}


def ke(text: str) -> zenoh.KeyExpr:
    """A zenoh KeyExpr; zenoh refuses a key that is not canonical."""
    return zenoh.KeyExpr(text)


# --- builders ----------------------------------------------------------------


@pytest.mark.parametrize(("prop", "expected"), EXPECTED.items())
def test_every_builder_spells_the_documented_key(prop: str, expected: str) -> None:
    dk = DeviceKeys("box-1")
    assert getattr(dk, prop) == expected
    assert dk.key(Topic(prop)) == expected


def test_every_topic_has_a_property() -> None:
    # "host" is a prefix only: each host session's token is hbox/<id>/host/<host>/<zid>
    assert {t.value for t in Topic} == {*EXPECTED, "host"}


# --- the sender's name in the key (TLS access control binds it to the certificate) ----------


def test_named_request_keys_and_the_host_token() -> None:
    dk = DeviceKeys("box-1")
    assert dk.command_as("alice") == "hbox/box-1/command/alice"
    assert dk.deploy_as("root@lab-1.example") == "hbox/box-1/deploy/root@lab-1.example"
    assert dk.served(Topic.COMMAND) == "hbox/box-1/command/**"
    assert dk.served(Topic.DEPLOY) == "hbox/box-1/deploy/**"
    # the e-stop: its sender's key (TLS binds the name), and the bare key stays served (open to all)
    assert dk.estop_as("alice") == "hbox/box-1/estop/alice"
    assert dk.served(Topic.ESTOP) == "hbox/box-1/estop/**"
    for k in (dk.estop, dk.estop_as("alice")):
        assert zenoh.KeyExpr(dk.served(Topic.ESTOP)).includes(ke(k))
    assert sender_of(dk.estop_as("alice"), "box-1", Topic.ESTOP) == "alice"
    assert sender_of(dk.estop, "box-1", Topic.ESTOP) is None
    assert dk.host_token("alice", "ab12") == "hbox/box-1/host/alice/ab12"
    assert dk.hosts == "hbox/box-1/host/**"
    for key in (dk.command_as("alice"), dk.host_token("alice", "ab12")):
        ke(key)  # zenoh takes them as canonical keys
        assert zenoh.KeyExpr(dk.hosts if "host/" in key else dk.served(Topic.COMMAND)).includes(ke(key))


def test_sender_and_token_keys_parse_back() -> None:
    assert sender_of("hbox/b/command/alice", "b", Topic.COMMAND) == "alice"
    assert sender_of(ke("hbox/b/deploy/u@h.x"), "b", Topic.DEPLOY) == "u@h.x"
    assert sender_of("hbox/b/command", "b", Topic.COMMAND) is None  # the bare key: the payload says
    assert host_of_token("hbox/b/host/alice/ab12", "b") == ("alice", "ab12")


@pytest.mark.parametrize(
    "key",
    [
        "hbox/b/command/*",  # a wildcard never names a sender
        "hbox/b/command/**",
        "hbox/b/command/a$*",
        "hbox/*/command",
        "hbox/b/command/alice/more",
        "hbox/c/command/alice",  # another device
        "hbox/b/deploy/alice",  # another topic
        "hbox/b/command/@alice",
    ],
)
def test_a_sender_key_that_names_no_single_host_is_refused(key: str) -> None:
    with pytest.raises(KeyExprError):
        sender_of(key, "b", Topic.COMMAND)


@pytest.mark.parametrize(
    ("host_id", "why"),
    [("", "empty"), ("a/b", "'/'"), ("*", "'*'"), ("@a", "'@'"), (".a", "'.'"), ("a" * 129, "too long")],
)
def test_invalid_host_ids_say_why(host_id: str, why: str) -> None:
    with pytest.raises(KeyExprError, match=why):
        validate_host_id(host_id)
    with pytest.raises(KeyExprError):
        DeviceKeys("b").command_as(host_id)


@pytest.mark.parametrize("key", ["hbox/b/host/alice", "hbox/b/host/alice/x/y", "hbox/c/host/a/1", "x"])
def test_a_bad_token_key_is_refused(key: str) -> None:
    with pytest.raises(KeyExprError):
        host_of_token(key, "b")


def test_prefix_and_everything() -> None:
    dk = DeviceKeys("box-1")
    assert dk.prefix == "hbox/box-1"
    assert dk.everything == "hbox/box-1/**"
    assert ALL == "hbox/**"


def test_keys_of_two_devices_differ() -> None:
    a, b = DeviceKeys("a"), DeviceKeys("b")
    for topic in Topic:
        assert a.key(topic) != b.key(topic)


def test_device_keys_is_frozen() -> None:
    dk = DeviceKeys("box1")
    with pytest.raises(dataclasses.FrozenInstanceError):
        dk.device_id = "other"  # type: ignore[misc]


@given(device_ids)
def test_every_key_is_a_canonical_zenoh_key(device_id: str) -> None:
    dk = DeviceKeys(device_id)
    for topic in Topic:
        key = dk.key(topic)
        assert str(ke(key)) == key
    assert str(ke(dk.everything)) == dk.everything


# --- wildcards ---------------------------------------------------------------


def test_pattern_constants() -> None:
    assert ALL_ALIVE == "hbox/*/alive" == pattern(Topic.ALIVE)
    assert ALL_STATUS == "hbox/*/status" == pattern(Topic.STATUS)
    assert ALL_EVENTS == "hbox/*/events" == pattern(Topic.EVENTS)
    assert ALL_TELEMETRY == "hbox/*/telemetry" == pattern(Topic.TELEMETRY)


@given(device_ids)
def test_wildcards_match_the_concrete_key_of_their_topic_only(device_id: str) -> None:
    dk = DeviceKeys(device_id)
    for wild in Topic:
        for concrete in Topic:
            matches = ke(pattern(wild)).intersects(ke(dk.key(concrete)))
            assert matches == (wild is concrete), (wild, concrete)
            assert ke(pattern(wild)).includes(ke(dk.key(concrete))) == (wild is concrete)


def test_discovery_wildcards_match_liveliness_and_status() -> None:
    dk = DeviceKeys("box1")
    assert ke(ALL_ALIVE).intersects(ke(dk.alive))
    assert ke(ALL_STATUS).intersects(ke(dk.status))
    assert not ke(ALL_ALIVE).intersects(ke(dk.status))
    assert not ke(ALL_STATUS).intersects(ke(dk.alive))


@given(device_ids, device_ids)
def test_everything_of_one_device_matches_only_its_own_keys(mine: str, other: str) -> None:
    dk, ok = DeviceKeys(mine), DeviceKeys(other)
    for topic in Topic:
        assert ke(dk.everything).includes(ke(dk.key(topic)))
        assert ke(ALL).includes(ke(dk.key(topic)))
        assert ke(dk.everything).intersects(ke(ok.key(topic))) == (mine == other)


# --- device id validation ----------------------------------------------------


@pytest.mark.parametrize("good", ["a", "Z", "0", "box-1", "my_box_2", "x" * 64, "-", "_"])
def test_valid_ids(good: str) -> None:
    assert validate_device_id(good) == good
    assert DeviceKeys(good).device_id == good


@pytest.mark.parametrize(
    ("bad", "why"),
    [
        ("*", r"character\(s\) '\*' not allowed"),
        ("**", r"character\(s\) '\*' not allowed"),
        ("$*", r"'\$\*' not allowed"),
        ("a$b", r"'\$' not allowed"),
        ("a/b", r"'/' not allowed"),
        ("#", r"'#' not allowed"),
        ("a?b", r"'\?' not allowed"),
        ("a b", r"' ' not allowed"),
        ("box\n", r"'\\n' not allowed"),
        ("é", r"'é' not allowed"),
        ("", "empty"),
        ("x" * 65, "65 characters is too long"),
    ],
)
def test_invalid_ids_name_the_id_and_the_rule(bad: str, why: str) -> None:
    with pytest.raises(KeyExprError, match=why) as info:
        validate_device_id(bad)
    assert "invalid device id" in str(info.value)
    assert keys.DEVICE_ID_RULE in str(info.value)
    assert repr(bad[:16]) in str(info.value)
    with pytest.raises(KeyExprError, match=why):
        DeviceKeys(bad)


@pytest.mark.parametrize("bad", [None, 5, b"box", ["box"]])
def test_non_str_ids_are_refused(bad: object) -> None:
    with pytest.raises(KeyExprError, match=rf"must be a str .*got {type(bad).__name__}"):
        validate_device_id(bad)
    with pytest.raises(KeyExprError, match="must be a str"):
        DeviceKeys(bad)  # type: ignore[arg-type]


@given(st.text(max_size=80))
def test_any_text_is_accepted_exactly_when_it_obeys_the_rule(text: str) -> None:
    obeys = 1 <= len(text) <= 64 and all(c in ID_ALPHABET for c in text)
    if obeys:
        assert validate_device_id(text) == text
    else:
        with pytest.raises(KeyExprError, match="device id"):
            validate_device_id(text)


# --- parsing -----------------------------------------------------------------


@given(device_ids, st.sampled_from(list(Topic)))
def test_parse_round_trip(device_id: str, topic: Topic) -> None:
    key = DeviceKeys(device_id).key(topic)
    assert parse_key(key) == ParsedKey(device_id, topic)
    assert parse_key(ke(key)) == ParsedKey(device_id, topic)  # a zenoh.KeyExpr, as in sample.key_expr
    assert device_id_from_key(key) == device_id


@pytest.mark.parametrize(
    ("key", "why"),
    [
        ("", "expected 'hbox/<device-id>/<topic>'"),
        ("hbox", "expected 'hbox/<device-id>/<topic>'"),
        ("hbox/box1", "expected 'hbox/<device-id>/<topic>'"),
        ("hbox/box1/status/extra", "expected 'hbox/<device-id>/<topic>'"),
        ("other/box1/status", "expected 'hbox/<device-id>/<topic>'"),
        ("/hbox/box1/status", "expected 'hbox/<device-id>/<topic>'"),
        ("hbox/*/status", r"invalid device id '\*'"),
        ("hbox//status", "invalid device id '': empty"),
        ("hbox/box1/unknown", "unknown topic 'unknown'"),
        ("hbox/box1/**", r"unknown topic '\*\*'"),
        ("hbox/box1/Status", "unknown topic 'Status'"),
    ],
)
def test_parse_refuses_keys_that_are_not_ours(key: str, why: str) -> None:
    with pytest.raises(KeyExprError, match=why) as info:
        parse_key(key)
    assert f"not a hapticbox key {key!r}" in str(info.value)
    with pytest.raises(KeyExprError, match=why):
        device_id_from_key(key)


@given(st.text(max_size=100))
def test_parse_raises_only_key_expr_error(text: str) -> None:
    try:
        parsed = parse_key(text)
    except KeyExprError:
        return
    assert DeviceKeys(parsed.device_id).key(parsed.topic) == text
