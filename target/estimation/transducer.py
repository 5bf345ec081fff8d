"""The torque transducer's scalar Kalman filter (thesis sec. 6.3).

It smooths a torque (or transducer voltage) signal, not the encoder, so it has
its own small interface: ``reset()``, ``update(value) -> float``, ``internals()``.

The same code filters G grid points at once in the batch loop
(:mod:`hapticbox.target.batch`), with ``value`` and ``x`` arrays of shape ``(G,)``,
as :class:`~hapticbox.target.estimation.kalman_fast.PlainCore` does: P and the
gain depend only on Q, R, H and the number of samples, never on the data, so one
scalar P is exact for every point, and x's recursion is the same floating-point
expression element by element.
"""

from __future__ import annotations

import math

from hapticbox.common import constants as C
from hapticbox.common.errors import EstimatorError
from hapticbox.target.control.laws import allof


class TransducerFilter:
    """Scalar random-walk Kalman filter, thesis sec. 6.3: ``Q = 0.0005``, ``R = 0.1``, ``H = 1``::

        predict:  x⁻ = x,            P⁻ = P + Q
        update:   K = P⁻H / (H P⁻ H + R),   x = x⁻ + K (z − H x⁻),   P = (1 − K H) P⁻

    ``z`` and ``x`` in the unit of the signal (V from the ADC, or N·m after K_t);
    Q and R in that unit squared. The first value initialises ``x = z/H`` with
    ``P = R/H²``; so does the value after a NaN one (x became NaN). On arrays
    (module doc) the filter starts when every point's x is NaN (the first
    sample): a NaN reading leaves its point NaN, since the shared P cannot start
    one point alone (the batch plant never reads NaN).
    """

    __slots__ = ("H", "P", "Q", "R", "gain", "x")

    def __init__(self, q: float = C.TRANSDUCER_KF_Q, r: float = C.TRANSDUCER_KF_R, h: float = 1.0) -> None:
        for key, v in (("q", q), ("r", r), ("h", h)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise EstimatorError(
                    [(f"estimator.{key}", f"{v!r} is not allowed: must be a finite number > 0")]
                )
        self.Q = float(q)
        self.R = float(r)
        self.H = float(h)
        self.reset()

    def reset(self) -> None:
        self.x = math.nan
        self.P = math.nan
        self.gain = math.nan

    def update(self, value: float) -> float:
        """Take one sample, return the filtered value."""
        x = self.x
        if allof(x != x):  # the first sample (or, on a float, the one after a NaN)
            self.x = value / self.H
            self.P = self.R / (self.H * self.H)
            return self.x
        p = self.P + self.Q
        h = self.H
        k = p * h / (h * p * h + self.R)
        self.x = x + k * (value - h * x)
        self.P = (1.0 - k * h) * p
        self.gain = k
        return self.x

    def update1(self, value: float) -> float:
        """:meth:`update` for one float (the tick): the same arithmetic, with the NaN test on the
        float itself instead of the elementwise ``allof``."""
        x = self.x
        if x != x:  # the first sample, or the one after a NaN
            self.x = value / self.H
            self.P = self.R / (self.H * self.H)
            return self.x
        p = self.P + self.Q
        h = self.H
        k = p * h / (h * p * h + self.R)
        self.x = x + k * (value - h * x)
        self.P = (1.0 - k * h) * p
        self.gain = k
        return self.x

    def internals(self) -> dict[str, float]:
        return {"gain": self.gain, "P": self.P}
