"""One scalar-rule checker, and the named settings of pluggable parts built on it.

:class:`Rule` says what a scalar must be (type, finite, range, choices) and
checks it, with one wording of errors everywhere: ``{value!r} {what}: must be
{rule}``, e.g. ``0 is out of range: must be a finite number > 0 and <= 10``.
Parameter-set fields (:mod:`hapticbox.common.params`), the settings below and
the wire codec (:mod:`hapticbox.common.messages`) all check their scalars with it.

A pluggable part (an estimator, a device backend, a control mode) declares its
settings as :class:`Setting` rows (kind, default, unit, description, rule);
:func:`check` validates one value against its row and raises
:class:`~hapticbox.common.errors.ParameterError` naming the field (e.g.
``device.settings.baud``), the value and the rule; :func:`resolve` checks a
whole table (unknown keys included) and fills in the defaults.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from hapticbox.common.errors import ParameterError

#: A setting value as given by a parameter set or on the command line.
SettingValue = int | float | str | bool

#: the kinds of scalar a rule checks
KINDS = ("int", "float", "str", "bool")


@dataclass(frozen=True, slots=True)
class Rule:
    """What one scalar must be, and the check.

    Attributes:
        kind: ``"int"``, ``"float"``, ``"str"`` or ``"bool"``. A float accepts an int (and
            gives a float); an int accepts an integral float (2.0) unless ``strict``.
        minimum, maximum: numeric bounds (``None``: unbounded), inclusive unless
            ``exclusive_minimum`` / ``exclusive_maximum``.
        choices: allowed values of a ``"str"`` (empty: any string).
        strict: an ``"int"`` takes only an int (a parameter set's and the wire's integers).
    """

    kind: str
    minimum: float | None = None
    maximum: float | None = None
    exclusive_minimum: bool = False
    exclusive_maximum: bool = False
    choices: tuple[str, ...] = ()
    strict: bool = False

    def text(self) -> str:
        """The rule in words, e.g. ``"a finite number > 0 and <= 1"``."""
        if self.kind == "str":
            return "one of " + ", ".join(repr(c) for c in self.choices) if self.choices else "a string"
        if self.kind == "bool":
            return "true or false"
        what = "an integer" if self.kind == "int" else "a finite number"
        parts = []
        if self.minimum is not None:
            parts.append(f"{'>' if self.exclusive_minimum else '>='} {self._bound(self.minimum)}")
        if self.maximum is not None:
            parts.append(f"{'<' if self.exclusive_maximum else '<='} {self._bound(self.maximum)}")
        return what + (" " + " and ".join(parts) if parts else "")

    def _bound(self, x: float) -> str:
        """A bound in words: an integer's exactly (2**64 − 1 too), a number's as ``:g``."""
        return str(int(x)) if self.kind == "int" and float(x).is_integer() else f"{x:g}"

    def message(self, value: object, what: str, shown: str | None = None) -> str:
        """The one wording: ``{value!r} {what}: must be {rule}`` (``shown``: the value as the
        caller shows it, e.g. with its type and shortened)."""
        return f"{repr(value) if shown is None else shown} {what}: must be {self.text()}"

    def problem(self, value: object) -> tuple[str, SettingValue]:
        """``("", normalised value)`` if ``value`` keeps the rule, else ``(what is wrong, 0)``
        (``"is not a number"``, ``"is not finite"``, ``"is out of range"``, ...)."""
        if self.kind == "bool":
            return ("", value) if isinstance(value, bool) else ("is not allowed", 0)
        if self.kind == "str":
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                return ("is not allowed", 0)
            return ("", value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return ("is not a number", 0)
        num: int | float
        if self.kind == "int":
            if isinstance(value, float):
                if self.strict or not math.isfinite(value) or not value.is_integer():
                    return ("is not finite" if not math.isfinite(value) else "is not an integer", 0)
                num = int(value)
            else:
                num = value
        else:
            try:
                num = float(value)
            except OverflowError:
                return ("is too large for a float", 0)
            if not math.isfinite(num):
                return ("is not finite", 0)
        return ("", num) if self.holds(num) else ("is out of range", 0)

    def holds(self, num: float) -> bool:
        """Whether a number lies within the bounds."""
        low, high = self.minimum, self.maximum
        if low is not None and (num <= low if self.exclusive_minimum else num < low):
            return False
        return not (high is not None and (num >= high if self.exclusive_maximum else num > high))

    def check(self, value: object, where: str) -> SettingValue:
        """The value, normalised; or ParameterError ``(where, message)``."""
        what, num = self.problem(value)
        if what:
            raise ParameterError([(where, self.message(value, what))])
        return num


@dataclass(frozen=True, slots=True)
class Setting:
    """One tunable setting of an estimator, a device backend or a control mode, as its
    registry lists it.

    Attributes:
        name: the key in a ``settings`` table.
        kind: ``"int"``, ``"float"``, ``"str"`` or ``"bool"``.
        default: value used when the setting is not given.
        unit: SI unit (or ``"counts"``, ``"samples"``, ``"1"``; ``""`` for strings and flags).
        description: one line.
        minimum, maximum: inclusive numeric bounds (``None``: unbounded).
        exclusive_minimum: the minimum itself is not allowed (``value > minimum``).
        choices: allowed values of a ``"str"`` setting.
    """

    name: str
    kind: str
    default: SettingValue
    unit: str
    description: str
    minimum: float | None = None
    maximum: float | None = None
    exclusive_minimum: bool = False
    choices: tuple[str, ...] = ()

    def as_rule(self) -> Rule:
        """The scalar rule this setting's values keep."""
        return Rule(self.kind, self.minimum, self.maximum, self.exclusive_minimum, choices=self.choices)

    def rule(self) -> str:
        """The constraint in words, e.g. ``"a number > 0 and <= 1"``."""
        return self.as_rule().text()


def check(s: Setting, value: object, where: str) -> SettingValue:
    """Validate one value against its setting; return it normalised (int → float for floats)."""
    return s.as_rule().check(value, where)


def resolve(
    declared: Sequence[Setting], given: Mapping[str, object], prefix: str, owner: str
) -> dict[str, SettingValue]:
    """Every declared setting's value (``given`` checked, defaults filled in); all problems at
    once, as ``(f"{prefix}.{key}", message)`` pairs. ``owner`` names the part in messages."""
    known = {s.name: s for s in declared}
    errors: list[tuple[str, str]] = []
    for key in given:
        if key not in known:
            allowed = ", ".join(known) if known else "none"
            errors.append(
                (f"{prefix}.{key}", f"{given[key]!r} is not a setting of {owner}: settings are {allowed}")
            )
    values: dict[str, SettingValue] = {}
    for key, s in known.items():
        if key in given:
            try:
                values[key] = check(s, given[key], f"{prefix}.{key}")
            except ParameterError as e:
                errors.extend(e.errors)
        else:
            values[key] = s.default
    if errors:
        raise ParameterError(errors)
    return values
