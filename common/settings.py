"""Named settings of pluggable parts (estimators, device backends): one declaration, one check.

A part declares its settings as :class:`Setting` rows (kind, default, unit,
description, rule); :func:`check` validates one value against its row and
raises :class:`~hapticbox.common.errors.ParameterError` naming the field
(e.g. ``device.settings.baud``), the value and the rule; :func:`resolve`
checks a whole table (unknown keys included) and fills in the defaults.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from hapticbox.common.errors import ParameterError

#: A setting value as given by a parameter set or on the command line.
SettingValue = int | float | str | bool


@dataclass(frozen=True, slots=True)
class Setting:
    """One tunable setting of an estimator or a device backend, as its registry lists it.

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

    def rule(self) -> str:
        """The constraint in words, e.g. ``"a number > 0 and <= 1"``."""
        if self.kind == "str":
            return "one of " + ", ".join(repr(c) for c in self.choices) if self.choices else "a string"
        if self.kind == "bool":
            return "true or false"
        what = "an integer" if self.kind == "int" else "a finite number"
        parts = []
        if self.minimum is not None:
            parts.append(f"{'>' if self.exclusive_minimum else '>='} {self.minimum:g}")
        if self.maximum is not None:
            parts.append(f"<= {self.maximum:g}")
        return what + (" " + " and ".join(parts) if parts else "")


def check(s: Setting, value: object, where: str) -> SettingValue:
    """Validate one value against its setting; return it normalised (int → float for floats)."""

    def bad(what: str) -> ParameterError:
        return ParameterError([(where, f"{value!r} {what}: must be {s.rule()}")])

    if s.kind == "bool":
        if not isinstance(value, bool):
            raise bad("is not allowed")
        return value
    if s.kind == "str":
        if not isinstance(value, str) or (s.choices and value not in s.choices):
            raise bad("is not allowed")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise bad("is not a number")
    if not math.isfinite(value):
        raise bad("is not finite")
    num: int | float
    if s.kind == "int":
        if isinstance(value, float):
            if not value.is_integer():
                raise bad("is not an integer")
            num = int(value)
        else:
            num = value
    else:
        num = float(value)
    low = s.minimum
    if low is not None and (num <= low if s.exclusive_minimum else num < low):
        raise bad("is out of range")
    if s.maximum is not None and num > s.maximum:
        raise bad("is out of range")
    return num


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
