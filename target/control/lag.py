"""Current-lag compensation: a deadbeat lead on the rendered torque (``controller.lag_compensation``).

The amplifier's current loop is a first-order lag τ_i (0.3 ms, [assumed]): the
knob torque it delivers, m, follows the torque written, u, as

    τ_i·ṁ = u − m                                                    [N·m]

and under the zero-order hold over one period T,

    m(n+1) = a·m(n) + (1 − a)·u(n),       a = e^(−T/τ_i).

At 1 kHz the lag is a third of a period and matters little; at 10 kHz it is three
periods, and it is what caps the stiffness a faster loop buys (k_max(10 kHz) ≈ 2.7 ×
k_max(1 kHz) in the linear model, not 10: BENCHMARKS.md "Theory beside measurement").

The compensator inverts the sampled lag. It keeps a model m̂ of the delivered torque,
advanced with what the safety layer actually wrote (u_w: saturated, rate-limited, zero
when stopped or faulted, so the model never drifts from the amplifier), and writes

    u(n)   = (τ(n) − a·m̂(n)) / (1 − a)                                 [N·m]
    m̂(n+1) = a·m̂(n) + (1 − a)·u_w(n)

so that, unsaturated and with τ_c = τ_i, the lag delivers the commanded torque at the
end of the period (m(n+1) = τ(n): deadbeat). As a filter on τ it is the lead

    L(z) = (1 − a·z⁻¹)/(1 − a),       |L| from 1 (DC) to (1 + a)/(1 − a) (Nyquist)

(1 kHz, τ_c = 0.3 ms: a = 0.036, at most 1.07; 10 kHz: a = 0.72, at most 6.05: the
written torque steps are larger, the delivered torque is the lag-free one). τ_c is the
parameter (the lag to compensate, s); 0 turns the compensator off (no object is built).

The same two methods run on a float (the tick) and, in the batch loop, on arrays of
shape (G,): ``+ − ×`` are the same IEEE operations on both, so each point of a batch
computes exactly what the tick computes. Neither allocates on a float.
"""

from __future__ import annotations

import math
from typing import Any

from hapticbox.common.errors import ParameterError


class LagCompensator:
    """The deadbeat inverse of the amplifier's sampled first-order lag (module doc)."""

    __slots__ = ("a", "b", "gain", "lag", "m", "period")

    def __init__(self, period: float, lag: float) -> None:
        if not (lag > 0.0 and math.isfinite(lag)):
            raise ParameterError(
                [
                    (
                        "controller.lag_compensation",
                        f"{lag!r}: the lag to compensate must be a finite time > 0 s",
                    )
                ]
            )
        if not (period > 0.0 and math.isfinite(period)):
            raise ParameterError([("loop.rate", f"period {period!r} s: must be a finite time > 0")])
        self.period = period  # T, s
        self.lag = lag  # τ_c, s
        self.a = math.exp(-period / lag)  # a = e^(−T/τ_c)
        self.b = 1.0 - self.a  # 1 − a
        self.gain = 1.0 / self.b  # 1/(1 − a)
        self.m: Any = 0.0  # m̂(n), the modelled delivered torque, N·m (an array in the batch)

    def reset(self) -> None:
        """Nothing delivered (a START: the safety layer wrote 0 while idle)."""
        self.m = 0.0

    def carry_over(self, previous: LagCompensator | None, tau_out: float) -> None:
        """A live deploy replaces ``previous`` (None: the old set had no compensator, so the
        amplifier holds about the last written ``tau_out``, N·m) at a tick boundary: start from
        the torque the amplifier is delivering, not from 0 (a bump of τ/(1 − a) otherwise)."""
        self.m = previous.m if previous is not None else tau_out

    def apply(self, tau: Any) -> Any:
        """u(n) = (τ(n) − a·m̂(n))/(1 − a): the torque to write for ``tau`` to be delivered, N·m."""
        return (tau - self.a * self.m) * self.gain

    def written(self, tau_out: Any) -> None:
        """The torque the safety layer wrote on this tick (held until the next), N·m:
        m̂(n+1) = a·m̂(n) + (1 − a)·u_w(n)."""
        self.m = self.a * self.m + self.b * tau_out

    def response(self, w: Any) -> Any:
        """L(e^{jωT}) = (1 − a·e^{−jωT})/(1 − a) at angular frequencies ``w`` (rad/s): the
        linear model's factor (host/zwidth/theory.py). Off the real-time path (allocates)."""
        import numpy as np

        z1 = np.exp(-1j * np.asarray(w, dtype=float) * self.period)
        return (1.0 - self.a * z1) * self.gain
