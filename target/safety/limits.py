"""The safety layer's per-tick bounds, written once for a float (the tick) and arrays (the sweep).

:class:`~hapticbox.target.safety.layer.SafetyLayer` calls these with floats, one
device, inside its state machine; the batch loop (:mod:`hapticbox.target.batch.loop`)
calls them with arrays of shape ``(G,)`` for the subset of the layer a sweep
has (RUNNING, no host, no stop, no e-stop). Elementwise only (see
:mod:`hapticbox.target.control.laws`), no container built on a float.

* :func:`velocity_trips`: ``¬(|θ̂̇| ≤ ω_max)``: above the limit, or NaN → trip;
* :func:`torque_nonfinite`: τ NaN or ±∞ → trip;
* :func:`torque_limit`: τ_max = min(the set's limit, |K_τV|·V_max), N·m (what the device can do);
* :func:`saturate` (from laws): τ clipped to ±τ_max;
* :func:`rate_limited`: after a START or a deploy, the torque moves at most r = τ_max·T/t_ramp
  per tick (bumpless), then is clipped again to ±τ_max;
* :func:`volts`: the amplifier reference u = τ/K_τV, clipped to ±V_max.
"""

from __future__ import annotations

import math
from typing import Any, overload

import numpy as np
import numpy.typing as npt
from hapticbox.target.control.laws import V, saturate, where

__all__ = [
    "rate_limited",
    "saturate",
    "switch_rate",
    "torque_limit",
    "torque_nonfinite",
    "velocity_trips",
    "volts",
]

Mask = npt.NDArray[np.bool_]


@overload
def velocity_trips(velocity: float, limit: float) -> bool: ...
@overload
def velocity_trips(velocity: npt.NDArray[np.float64], limit: float) -> Mask: ...
def velocity_trips(velocity: Any, limit: float) -> Any:
    """``not |θ̂̇| ≤ limit`` (rad/s): above the velocity limit, or NaN (which compares false)."""
    return (abs(velocity) > limit) | (velocity != velocity)


@overload
def torque_nonfinite(tau: float) -> bool: ...
@overload
def torque_nonfinite(tau: npt.NDArray[np.float64]) -> Mask: ...
def torque_nonfinite(tau: Any) -> Any:
    """τ is NaN or ±∞ (N·m): never saturated into a full-scale command, tripped instead."""
    return (tau != tau) | (abs(tau) == math.inf)


def torque_limit(set_limit: float, torque_per_volt: float, reference_limit: float) -> float:
    """τ_max = min(safety.torque_limit, |K_τV|·V_max), N·m: never above what the device can do."""
    return min(set_limit, abs(torque_per_volt) * reference_limit)


def switch_rate(limit: float, period: float, switch_ramp: float) -> float:
    """r = τ_max·T/t_ramp, N·m per tick: full scale in ``switch_ramp`` s (∞ without a ramp)."""
    return limit * period / switch_ramp if switch_ramp > 0 else math.inf


def rate_limited(out: V, prev: V, rate: float, limit: float) -> V:
    """``out`` moved at most ``rate`` from ``prev`` (the torque written last tick), then clipped to
    ±``limit``: from above a lowered limit the rate limit must not hold the torque over it."""
    d = out - prev
    return saturate(where(d > rate, prev + rate, where(d < -rate, prev - rate, out)), limit)


def volts(tau: V, torque_per_volt: float, reference_limit: float) -> V:
    """The amplifier reference u = τ/K_τV, V, clipped to ±V_max (the device clips it again)."""
    return saturate(tau / torque_per_volt, reference_limit)
