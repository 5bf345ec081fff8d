"""The one scalar-rule checker (common/settings.py Rule): types, finiteness, ranges, choices and
one wording, shared by parameter-set fields, pluggable parts' settings and the wire codec."""

from __future__ import annotations

import math

import pytest
from hapticbox.common.errors import MessageError, ParameterError
from hapticbox.common.messages import Command, CommandKind
from hapticbox.common.params import ParameterSet
from hapticbox.common.settings import Rule, Setting, check, resolve


@pytest.mark.parametrize(
    ("rule", "value", "what"),
    [
        (Rule("float", 0.0, 1.0), True, "is not a number"),
        (Rule("float", 0.0, 1.0), "0.5", "is not a number"),
        (Rule("float", 0.0, 1.0), math.nan, "is not finite"),
        (Rule("float", 0.0, 1.0), -math.inf, "is not finite"),
        (Rule("float", 0.0, 1.0), 10**400, "is too large for a float"),
        (Rule("float", 0.0, 1.0, exclusive_minimum=True), 0.0, "is out of range"),
        (Rule("float", 0.0, 1.0, exclusive_maximum=True), 1, "is out of range"),
        (Rule("int", 1, 6), 1.5, "is not an integer"),
        (Rule("int", 1, 6, strict=True), 2.0, "is not an integer"),
        (Rule("int", 1, 6), 7, "is out of range"),
        (Rule("bool"), 1, "is not allowed"),
        (Rule("str", choices=("a", "b")), "c", "is not allowed"),
        (Rule("str"), 3, "is not allowed"),
    ],
)
def test_what_is_wrong(rule: Rule, value: object, what: str) -> None:
    assert rule.problem(value)[0] == what
    with pytest.raises(ParameterError) as e:
        rule.check(value, "x.y")
    assert e.value.errors == [("x.y", f"{value!r} {what}: must be {rule.text()}")]


def test_what_is_right_comes_back_normalised() -> None:
    assert Rule("float", 0.0, 1.0).check(1, "f") == 1.0
    assert isinstance(Rule("float").check(1, "f"), float)
    assert Rule("int", 1, 6).check(2.0, "i") == 2
    assert isinstance(Rule("int").check(2.0, "i"), int)
    assert Rule("float", 0.0, 1.0, exclusive_maximum=True).check(0.999, "f") == 0.999
    assert Rule("str", choices=("a",)).check("a", "s") == "a"
    assert Rule("bool").check(False, "b") is False


def test_the_rule_in_words() -> None:
    assert Rule("float", 0.0, 2.0, exclusive_minimum=True).text() == "a finite number > 0 and <= 2"
    assert Rule("int", 0, 2**64 - 1).text() == "an integer >= 0 and <= 18446744073709551615"
    assert Rule("float", None, 1.0, exclusive_maximum=True).text() == "a finite number < 1"
    assert Rule("str", choices=("fast", "filterpy")).text() == "one of 'fast', 'filterpy'"
    assert Rule("bool").text() == "true or false"
    s = Setting("q", "float", 1.0, "1", "noise", minimum=0.0, exclusive_minimum=True)
    assert s.rule() == s.as_rule().text() == "a finite number > 0"


def test_settings_check_and_resolve() -> None:
    s = Setting("order", "int", 2, "1", "order", minimum=1, maximum=3)
    assert check(s, 3.0, "est.order") == 3
    with pytest.raises(
        ParameterError, match=r"^est\.order: 4 is out of range: must be an integer >= 1 and <= 3$"
    ):
        check(s, 4, "est.order")
    assert resolve([s], {}, "est", "x") == {"order": 2}
    with pytest.raises(ParameterError) as e:
        resolve([s], {"order": 0, "window": 5}, "est", "'x'")
    assert e.value.errors == [
        ("est.window", "5 is not a setting of 'x': settings are order"),
        ("est.order", "0 is out of range: must be an integer >= 1 and <= 3"),
    ]


def test_the_three_validators_say_the_same_thing_the_same_way() -> None:
    """A parameter-set field, a setting and a wire field refusing the same kind of value."""
    with pytest.raises(ParameterError) as p:
        ParameterSet.default().with_values({"safety.torque_limit": -1.0})
    assert p.value.errors == [
        ("safety.torque_limit", "-1.0 is out of range: must be a finite number > 0 and <= 1000")
    ]
    setting = Setting(
        "torque_limit", "float", 1.0, "N·m", "x", minimum=0.0, maximum=1000.0, exclusive_minimum=True
    )
    with pytest.raises(ParameterError) as s:
        check(setting, -1.0, "safety.torque_limit")
    assert s.value.errors == p.value.errors
    with pytest.raises(MessageError) as m:
        Command(CommandKind.START, "alice@lab1", seq=-1)
    assert str(m.value) == (
        "Command.seq: int -1 is out of range: must be an integer >= 0 and <= 18446744073709551615"
    )
    with pytest.raises(ParameterError, match=r"^loop\.rate: True is not a number: must be a finite number"):
        ParameterSet.default().with_values({"loop.rate": True})
    with pytest.raises(MessageError, match=r"bool True is not a number: must be an integer"):
        Command(CommandKind.START, "alice@lab1", seq=True)  # type: ignore[arg-type]
