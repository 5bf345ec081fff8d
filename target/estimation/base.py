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
from hapticbox.common.settings import Setting as Setting  # re-exported: the estimators import it from here
from hapticbox.common.settings import SettingValue as SettingValue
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
