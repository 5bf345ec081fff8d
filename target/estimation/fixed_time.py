"""Fixed-time estimators: counts sampled every period T, differentiated numerically.

Brown, Schneider and Mulligan, "Analysis of algorithms for velocity estimation
from discrete position versus time data", IEEE Trans. Ind. Electron. 39(1),
1992 (the thesis' [2]), and the thesis, sec. 5.2.1.

Symbols: ``x_k = c_k·Δ`` the quantized position at tick k (rad; ``c_k`` the
count, ``Δ = spec.step``), ``T = spec.period`` (s), ``∇`` the backward
difference ``∇x_k = x_k − x_{k−1}``. Position is ``x_k`` (rad), velocity rad/s,
acceleration rad/s² (NaN where the method gives none).

Warm-up: the history before the first sample is taken to be the first count
at rest, so the first outputs are zero rather than undefined.

BDE, TSE and LSF assume uniform sampling at ``spec.period`` and reduce to a
fixed FIR filter on the counts, ``v_k = (Δ/T)·Σ_i w_i c_{k−i}``, whose weights
are computed once at construction (``internals()`` lists the window length).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from hapticbox.common.errors import EstimatorError
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation.base import EncoderSpec, Estimate, Estimator, Setting
from hapticbox.target.estimation.ring import Ring


class LinesPerPeriod(Estimator):
    """Lines per period (LPP), the thesis' eq. in sec. 5.2.1.

    ``v̂_k = (x_k − x_{k−1}) / (t_k − t_{k−1})``  — counts in one period over the
    measured period (rad/s); position ``x_k = c_k·Δ`` (rad); no acceleration.

    Below one count per period it shows steps and false zeros (thesis fig. 6.2).
    """

    name: ClassVar[str] = "lpp"
    description: ClassVar[str] = "lines per period: counts in one period / period (fixed-time)"
    settings: ClassVar[tuple[Setting, ...]] = ()

    def __init__(self, spec: EncoderSpec) -> None:
        super().__init__(spec)
        self._step = spec.step
        self.reset()

    def reset(self) -> None:
        self._c = 0
        self._t = math.nan
        self.estimate = Estimate()

    def update(self, sample: DeviceReading) -> Estimate:
        c = sample.count
        e = self.estimate
        if self._t != self._t:  # first sample
            e.velocity = 0.0
        else:
            dt = sample.t - self._t
            e.velocity = (c - self._c) * self._step / dt if dt > 0 else 0.0
        self._c = c
        self._t = sample.t
        e.position = c * self._step
        return e


def _binomial_backward(order: int) -> list[float]:
    """Coefficients of ``∇^order`` on ``x_k, x_{k−1}, …``: ``(−1)^m · C(order, m)``."""
    return [(-1.0) ** m * math.comb(order, m) for m in range(order + 1)]


def _add(acc: list[float], coeffs: list[float], scale: float) -> None:
    for i, c in enumerate(coeffs):
        acc[i] += scale * c


class _FirEstimator(Estimator):
    """``v_k = (Δ/T)·Σ w_i c_{k−i}``, ``a_k = (Δ/T²)·Σ u_i c_{k−i}`` (u empty: no acceleration)."""

    def _setup(self, vel_weights: list[float], acc_weights: list[float] | None) -> None:
        n = max(len(vel_weights), len(acc_weights or []))
        self._w = tuple(vel_weights + [0.0] * (n - len(vel_weights)))
        self._u = tuple(acc_weights + [0.0] * (n - len(acc_weights))) if acc_weights else None
        self._ring = Ring(n)
        self._step = self.spec.step
        self._kv = self.spec.step / self.spec.period
        self._ka = self.spec.step / self.spec.period**2
        self.reset()

    def reset(self) -> None:
        self._ring.clear()
        self.estimate = Estimate()

    def update(self, sample: DeviceReading) -> Estimate:
        c = float(sample.count)
        ring = self._ring
        if ring.filled == 0:
            ring.fill(c)
        else:
            ring.push(c)
        buf = ring.buf
        size = ring.size
        h = ring.head
        v = 0.0
        w = self._w
        u = self._u
        e = self.estimate
        if u is None:
            for i in range(size):
                v += w[i] * buf[(h - i) % size]
        else:
            a = 0.0
            for i in range(size):
                x = buf[(h - i) % size]
                v += w[i] * x
                a += u[i] * x
            e.acceleration = a * self._ka
        e.position = c * self._step
        e.velocity = v * self._kv
        return e

    def internals(self) -> dict[str, float]:
        return {"window": float(len(self._w))}


class BackwardDifference(_FirEstimator):
    """Backward difference expansion (BDE) of order N (thesis eq. 5.3–5.4; Brown 1992).

    ``dx/dt ≈ (1/T)·Σ_{i=1..N} ∇^i x_k / i``  — the series of ``−ln(1 − ∇)``
    truncated at order N (N = 1 is LPP at the nominal T); for N ≥ 2 also
    ``d²x/dt² ≈ (1/T²)·[(Σ_{i=1..N} ∇^i/i)²]_{≤N} x_k``. Units rad/s, rad/s².
    """

    name: ClassVar[str] = "bde"
    description: ClassVar[str] = "backward difference expansion of order N over N+1 samples (fixed-time)"
    settings: ClassVar[tuple[Setting, ...]] = (
        Setting("order", "int", 2, "1", "order N of the expansion", minimum=1, maximum=6),
    )

    def __init__(self, spec: EncoderSpec, order: int = 2) -> None:
        super().__init__(spec)
        self.order = order
        d1 = [0.0] * (order + 1)
        series = [0.0] * (order + 1)  # coefficients of Σ ∇^i/i in powers of ∇
        for i in range(1, order + 1):
            _add(d1, _binomial_backward(i), 1.0 / i)
            series[i] = 1.0 / i
        acc: list[float] | None = None
        if order >= 2:
            sq = [0.0] * (order + 1)  # (Σ ∇^i/i)² truncated to ∇^order
            for i in range(1, order + 1):
                for j in range(1, order + 1 - i):
                    sq[i + j] += series[i] * series[j]
            acc = [0.0] * (order + 1)
            for p in range(2, order + 1):
                _add(acc, _binomial_backward(p), sq[p])
        self._setup(d1, acc)


class TaylorSeries(_FirEstimator):
    """Taylor series expansion (TSE) of order N (thesis eq. 5.1–5.2; Brown 1992).

    The mean velocity of the last period ``v̄_k = ∇x_k / T`` belongs to the middle
    of the period, ``t_β = t_k − T/2``; its derivatives there are estimated by
    backward differences, ``v̄^(j) ≈ ∇^j v̄_k / T^j``, and extrapolated to t_k::

        v̂_k = Σ_{j=0..N} (1/j!) · v̄^(j) · (T/2)^j            (eq. 5.2), rad/s
        â_k = Σ_{j=1..N} (1/(j−1)!) · v̄^(j) · (T/2)^(j−1),    rad/s²  (N ≥ 1)
    """

    name: ClassVar[str] = "tse"
    description: ClassVar[str] = (
        "Taylor series expansion of the mean velocity to the sample time (fixed-time)"
    )
    settings: ClassVar[tuple[Setting, ...]] = (
        Setting("order", "int", 2, "1", "order N of the expansion", minimum=0, maximum=5),
    )

    def __init__(self, spec: EncoderSpec, order: int = 2) -> None:
        super().__init__(spec)
        self.order = order
        vel = [0.0] * (order + 2)
        for j in range(order + 1):
            _add(vel, _binomial_backward(j + 1), 1.0 / (math.factorial(j) * 2.0**j))
        acc: list[float] | None = None
        if order >= 1:
            acc = [0.0] * (order + 2)
            for j in range(1, order + 1):
                _add(acc, _binomial_backward(j + 1), 1.0 / (math.factorial(j - 1) * 2.0 ** (j - 1)))
        self._setup(vel, acc)


class LeastSquares(_FirEstimator):
    """Least-squares polynomial fit (LSF) over the last M samples (Brown 1992, fixed-time form).

    Fit ``x(t) ≈ Σ_{p=0..N} b_p (t − t_k)^p`` to ``x_{k−M+1} … x_k`` at
    ``t_{k−i} = t_k − iT`` by least squares, then ``v̂_k = b_1`` (rad/s) and, for
    N ≥ 2, ``â_k = 2·b_2`` (rad/s²). (The thesis' eq. 5.5 fits ``t(x)`` instead:
    the fixed-position form.) With uniform T the fit is a fixed FIR filter.
    """

    name: ClassVar[str] = "lsf"
    description: ClassVar[str] = "least-squares polynomial fit over the last M samples (fixed-time)"
    settings: ClassVar[tuple[Setting, ...]] = (
        Setting("window", "int", 20, "samples", "M, samples in the fit", minimum=2, maximum=1000),
        Setting("order", "int", 2, "1", "N, polynomial order (2 or more gives acceleration)", 1, 3),
    )

    def __init__(self, spec: EncoderSpec, window: int = 20, order: int = 2) -> None:
        super().__init__(spec)
        if window < order + 1:
            raise EstimatorError(
                [("estimator.window", f"{window} is too short for order {order}: must be >= order + 1")]
            )
        self.window = window
        self.order = order
        tau = -np.arange(window, dtype=float)  # in periods
        A = np.vander(tau, order + 1, increasing=True)
        pinv = np.linalg.pinv(A)
        vel = [float(w) for w in pinv[1]]
        acc = [float(2.0 * w) for w in pinv[2]] if order >= 2 else None
        self._setup(vel, acc)
