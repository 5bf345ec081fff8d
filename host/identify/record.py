"""What a play measured (:class:`Record`) and who plays (:class:`Player`): the interface the fit
consumes, with no device code behind it (the simulator's player is :mod:`.driver`, a running
target's :mod:`.remote`; importing this module loads nothing of ``hapticbox.target``).

Timing convention (as the real loop): sample k is read at t_k = k·T, then the command
τ_k (N·m at the knob) is written and held until t_{k+1}. The reference sent is
u_k = τ_k / K_τ,declared (V), with K_τ,declared the torque per volt the device *declares*.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from hapticbox.host.identify.signals import Excitation
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Progress = Callable[[str], None]


@dataclass(frozen=True, slots=True)
class Record:
    """What a play measured, one entry per tick (see the module for the timing).

    ``edge_time`` is the time stamp (s) of the latest encoder edge (NaN before the first);
    ``transducer`` the transducer's torque, N·m (None on a device without one);
    ``omega_true`` the knob's true velocity, rad/s (simulator only, for checks; the fit never
    reads it). ``tripped_at``: when the velocity guard tripped (s), −1 if it did not.
    """

    t: FloatArray
    tau_cmd: FloatArray
    u: FloatArray
    count: IntArray
    edge_time: FloatArray
    transducer: FloatArray | None
    period: float
    counts_per_rev: float
    torque_per_volt_declared: float
    excitation: Excitation
    tripped_at: float = -1.0
    omega_true: FloatArray | None = None

    @property
    def held(self) -> bool:
        return self.excitation.held

    @property
    def theta(self) -> FloatArray:
        """Encoder angle at the knob, rad (the count times the resolution)."""
        out: FloatArray = self.count.astype(np.float64) * (2.0 * math.pi / self.counts_per_rev)
        return out


class Player(Protocol):
    """Anything that can play an excitation on a device and record it."""

    def play(self, excitation: Excitation, progress: Progress | None = None) -> Record: ...
