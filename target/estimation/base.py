"""The one interface every motion estimator implements.

An estimator turns one :class:`~hapticbox.target.device.base.DeviceReading`
per tick (count, latest-edge time stamp and count, time) into an
:class:`Estimate` of the knob's position (rad), velocity (rad/s) and
acceleration (rad/s²). A field the method does not give is NaN.

``update`` returns the estimator's own preallocated :class:`Estimate`, which
the next ``update`` overwrites: nothing is allocated per tick.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import ClassVar

from hapticbox.common import constants as C
from hapticbox.target.device.base import DeviceReading


@dataclass(frozen=True, slots=True)
class EncoderSpec:
    """What an estimator must know of the encoder and the loop.

    Attributes:
        counts_per_rev: position-encoder counts per knob revolution (4X).
        timebase_hz: clock of the edge time stamps, Hz.
        period: the loop's actual sample period T, s.
    """

    counts_per_rev: float = C.ENCODER_COUNTS_PER_REV
    timebase_hz: float = C.COUNTER_TIMEBASE_HZ
    period: float = C.SAMPLE_PERIOD

    @property
    def step(self) -> float:
        """Δ, the encoder step at the knob, rad/count."""
        return 2.0 * math.pi / self.counts_per_rev


#: A setting value as given by a parameter set or on the command line.
SettingValue = int | float | str | bool


@dataclass(frozen=True, slots=True)
class Setting:
    """One tunable setting of an estimator, as listed by the registry.

    Attributes:
        name: the key in ``settings`` (``make(name, spec, {key: value})``).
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


class Estimate:
    """Position (rad), velocity (rad/s) and acceleration (rad/s²) at the knob."""

    __slots__ = ("acceleration", "position", "velocity")

    def __init__(self) -> None:
        self.position = math.nan
        self.velocity = math.nan
        self.acceleration = math.nan

    def __repr__(self) -> str:
        return (
            f"Estimate(position={self.position!r}, velocity={self.velocity!r}, "
            f"acceleration={self.acceleration!r})"
        )


class Estimator(abc.ABC):
    """Base class: ``reset()``, ``update(sample) -> Estimate``, ``internals()``."""

    #: registry name, as used in parameter sets and on the CLI.
    name: ClassVar[str]
    #: True if the method needs edge time stamps (``edge_ticks``).
    needs_edges: ClassVar[bool] = False
    #: one line for ``hbox estimators`` and the registry.
    description: ClassVar[str] = ""
    #: the settings the constructor accepts as keyword arguments (see the registry).
    settings: ClassVar[tuple[Setting, ...]] = ()

    def __init__(self, spec: EncoderSpec) -> None:
        self.spec = spec
        self.estimate = Estimate()

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget all history; the next update starts afresh."""

    @abc.abstractmethod
    def update(self, sample: DeviceReading) -> Estimate:
        """Take one tick's reading, return the (reused) estimate."""

    def internals(self) -> dict[str, float]:
        """Inspectable internals (window length, gains, covariance diagonal...) for telemetry."""
        return {}
