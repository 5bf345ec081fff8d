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
* :func:`volts`: the amplifier reference u = τ/K_τV, clipped to ±V_max;
* :class:`LimitCycle`: a limit cycle at the torque limit, or (optional) a torque held
  at the limit too long, in the torque written (below).

**Limit cycle.** An unstable rendering on a current-driven device does not
diverge: the reference saturates and the knob settles into a limit cycle of
tens of hertz, τ_out swinging between +τ_max and −τ_max (the thesis
admittance on a released knob: ≈ 56 Hz, ±2.5 N·m, about 10 rad/s, below the
velocity limit). With the level L = λ·τ_max (``safety.limit_cycle_level``,
λ = 0.95) a Schmitt trigger gives the sign σ(n) ∈ {−1, 0, +1} of τ_out(n)
beyond ±L, and a *reversal* is a tick with σ(n) ≠ 0 opposite to the last
non-zero σ: a swing of at least 2L. Reversals chain while each follows the
last within t_g (``safety.limit_cycle_gap``, 50 ms: the half-period of
10 Hz, above the 5–10 Hz bandwidth of voluntary hand motion), and the chain's
length reaching N (``safety.limit_cycle_reversals``, 10: five cycles,
≈ 90 ms at 56 Hz) is the fault::

    rev(n)   = σ(n) ≠ 0 ∧ σ_last ≠ 0 ∧ σ(n) ≠ σ_last
    c(n)     = c(n−1) + 1   if rev(n) and t(n) − t_rev ≤ t_g
             = 1            if rev(n) otherwise
    fault    ⇔ c(n) ≥ N

A user pushing steadily into a stiff wall at the limit holds one sign: σ
never reverses, so it is never a limit cycle. Optionally
(``safety.saturation_time`` t_s > 0; 0, off, by default, because that steady
push is exactly a torque held at the limit) |τ_out| ≥ L without a break for
t_s is a fault as well. Written once for a float (the layer's tick, no
allocation) and arrays of shape (G,) (the batch loop), like the functions
above.
"""

from __future__ import annotations

import math
from typing import Any, overload

import numpy as np
import numpy.typing as npt
from hapticbox.common.telemetry import Fault
from hapticbox.target.control.laws import V, saturate, where, zeros_like

__all__ = [
    "LimitCycle",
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


class LimitCycle:
    """The limit-cycle (and sustained-saturation) detector of the module doc, on the torque written.

    One device (floats: :meth:`reset` with ``like=0.0``) or G cells (arrays: ``like`` an array of
    shape (G,)); :meth:`observe` once per tick with the torque about to be written, then
    :meth:`cycling` and :meth:`held` say whether it is a fault (a bool, or a mask per cell).
    """

    __slots__ = ("_gap", "chain", "enabled", "hold", "last", "level", "reversals", "sign", "since")

    def __init__(
        self,
        limit: float,
        *,
        enabled: bool = True,
        level: float = 0.95,
        reversals: int = 10,
        gap: float = 0.05,
        saturation_time: float = 0.0,
        now: float = 0.0,
        like: Any = 0.0,
    ) -> None:
        self.configure(
            limit, enabled=enabled, level=level, reversals=reversals, gap=gap, saturation_time=saturation_time
        )
        self.reset(now, like)

    def configure(
        self,
        limit: float,
        *,
        enabled: bool,
        level: float,
        reversals: int,
        gap: float,
        saturation_time: float,
    ) -> None:
        """Thresholds (at a tick boundary; the state is kept): L = ``level``·τ_max (N·m), N, t_g and
        t_s (s, 0 = off)."""
        self.enabled = bool(enabled)
        self.level = level * limit
        self.reversals = float(reversals)
        self._gap = gap + 1e-9  # t_g, s (a tick's time is a sum of periods: allow its rounding)
        self.hold = saturation_time

    def reset(self, now: Any, like: Any = 0.0) -> None:
        """No sign seen, no chain, not saturated since ``now`` (s); state shaped as ``like``."""
        z = zeros_like(like)
        self.sign = z  # σ_last: the last sign beyond ±L (0: none yet)
        self.chain = z + 0.0  # c: reversals in the current chain
        self.last = z - math.inf  # t_rev: time of the last reversal, s
        self.since = z + now  # the last time |τ_out| was below L, s

    def observe(self, now: float, tau: V) -> None:
        """Tick n: τ_out(n) (N·m, float or array) at time ``now`` (s)."""
        lvl = self.level
        s = where(tau >= lvl, 1.0, where(tau <= -lvl, -1.0, 0.0))
        prev = self.sign
        beyond = s != 0.0
        rev = beyond & (prev != 0.0) & (s != prev)
        self.chain = where(rev, where(now - self.last <= self._gap, self.chain + 1.0, 1.0), self.chain)
        self.last = where(rev, now, self.last)
        self.sign = where(beyond, s, prev)
        self.since = where(beyond, self.since, now)

    def observe1(self, now: float, tau: float) -> Fault:
        """:meth:`observe`, then :meth:`cycling` and :meth:`held`, for one device on floats (the
        tick): the same comparisons and the same arithmetic in the same order, bit for bit, as
        plain ``if``s instead of the elementwise primitives (about a fifth of the time). The
        fault the tick completes: ``LIMIT_CYCLE``, ``SATURATION``, or ``NONE``."""
        lvl = self.level
        if tau >= lvl or tau <= -lvl:  # beyond ±L: σ(n) ≠ 0
            s = 1.0 if tau >= lvl else -1.0
            prev = self.sign
            if prev != 0.0 and s != prev:  # a reversal
                self.chain = self.chain + 1.0 if now - self.last <= self._gap else 1.0
                self.last = now
            self.sign = s
        else:
            self.since = now
        if self.enabled and self.chain >= self.reversals:
            return Fault.LIMIT_CYCLE
        if self.hold > 0.0 and now - self.since >= self.hold:
            return Fault.SATURATION
        return Fault.NONE

    def cycling(self) -> Any:
        """c(n) ≥ N and the detector on: a limit cycle (bool, or a mask per cell)."""
        return (self.chain >= self.reversals) & self.enabled

    def held(self, now: float) -> Any:
        """|τ_out| ≥ L without a break for t_s (only when t_s > 0): sustained saturation."""
        return (now - self.since >= self.hold) & (self.hold > 0.0)
