"""Adaptive-window estimators: the thesis' fig. 5.1 and FOAW.

Symbols: ``c_k`` the count at tick k, ``θ(k) = c_k·Δ`` (rad), ``R = Δ`` the
encoder resolution, ``t_k`` the sample time (s). Both use the sample times
actually recorded, so a jittered period is accounted for. Position is
``c_k·Δ`` (rad); neither gives acceleration.

Warm-up: the history before the first sample is taken to be the first count
at rest (at the first sample's time minus multiples of ``spec.period``).
"""

from __future__ import annotations

from typing import ClassVar

from hapticbox.common.errors import EstimatorError
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation.base import EncoderSpec, Estimate, Estimator, Setting
from hapticbox.target.estimation.ring import Ring


def _window_samples(spec: EncoderSpec, seconds: float, setting: str) -> int:
    n = round(seconds / spec.period)
    if n < 1:
        raise EstimatorError(
            [
                (
                    f"estimator.{setting}",
                    f"{seconds!r} s is shorter than one period ({spec.period!r} s): must be >= the period",
                )
            ]
        )
    return n


class _Windowed(Estimator):
    def _setup(self, n: int) -> None:
        self._n = n
        self._c = Ring(n + 1)
        self._t = Ring(n + 1)
        self._step = self.spec.step

    def reset(self) -> None:
        self._c.clear()
        self._t.clear()
        self._j = 0
        self.estimate = Estimate()

    def _push(self, sample: DeviceReading) -> None:
        c = float(sample.count)
        if self._c.filled == 0:
            self._c.fill(c)
            # pretend the knob sat still at uniform past times
            size = self._t.size
            for i in range(size):
                self._t.buf[i] = sample.t - (size - 1 - i) * self.spec.period
            self._t.head = size - 1
            self._t.filled = size
        else:
            self._c.push(c)
            self._t.push(sample.t)


class AdaptiveWindow(_Windowed):
    """Adaptive backward window, thesis fig. 5.1 (eq. 5.8, 5.11, 5.12).

    Go back ``j = 1, 2, …`` samples until ``|θ(k) − θ(k−j)| ≥ s·R`` with
    ``s = 2/r`` (relative accuracy r), or until the window reaches ``m``
    (``j·T ≥ m``), then::

        v̂_j = (θ(k) − θ(k−j)) / (t_k − t_{k−j})        (eq. 5.8), rad/s

    The relative error is then below r (eq. 5.10–5.12) unless the ``m`` limit
    was hit, which ``internals()["at_limit"]`` reports (thesis fig. 6.4: at low
    speed it hits m).
    """

    name: ClassVar[str] = "adaptive"
    description: ClassVar[str] = "thesis fig. 5.1: go back until s = 2/r counts or the window limit m"
    settings: ClassVar[tuple[Setting, ...]] = (
        Setting("r", "float", 0.05, "1", "relative accuracy r (s = 2/r counts)", 0.0, 2.0, True),
        Setting("m", "float", 0.05, "s", "window limit m", 0.0, 10.0, True),
    )

    def __init__(self, spec: EncoderSpec, r: float = 0.05, m: float = 0.05) -> None:
        super().__init__(spec)
        self.r = r
        self.m = m
        self.s = 2.0 / r
        self._setup(_window_samples(spec, m, "m"))
        self.reset()

    def update(self, sample: DeviceReading) -> Estimate:
        self._push(sample)
        cb = self._c.buf
        size = self._c.size
        h = self._c.head
        ck = cb[h]
        s = self.s
        n = self._n
        j = 1
        while j < n:
            if abs(ck - cb[(h - j) % size]) >= s:
                break
            j += 1
        self._j = j
        e = self.estimate
        e.velocity = (ck - cb[(h - j) % size]) * self._step / (sample.t - self._t.back(j))
        e.position = ck * self._step
        return e

    def internals(self) -> dict[str, float]:
        return {"window": float(self._j), "at_limit": 1.0 if self._j >= self._n else 0.0}


class FirstOrderAdaptiveWindow(_Windowed):
    """First-order adaptive windowing (FOAW), Janabi-Sharifi, Hayward and Chen 2000.

    F. Janabi-Sharifi, V. Hayward, C.-S. J. Chen, "Discrete-time adaptive
    windowing for velocity estimation", IEEE Trans. Control Syst. Technol.
    8(6), 2000. The window is the longest ``n ≤ max_window/T`` for which a
    straight line through the last n+1 samples passes within ``d`` of every
    one of them::

        |y_{k−i} − L(t_{k−i})| ≤ d   for all i = 0 … n,    v̂_k = slope of L  (rad/s)

    * ``end-fit``: L passes through ``y_k`` and ``y_{k−n}``,
      slope ``b_n = (y_k − y_{k−n}) / (t_k − t_{k−n})``; checked in O(n) by
      keeping the interval of slopes every intermediate sample allows;
    * ``best-fit``: L is the least-squares line over the window (O(n²)).

    ``d = band·Δ``, by default Δ/2 (quantization to the count centre).
    """

    name: ClassVar[str] = "foaw"
    description: ClassVar[str] = "first-order adaptive windowing (Janabi-Sharifi et al. 2000)"
    settings: ClassVar[tuple[Setting, ...]] = (
        Setting(
            "band", "float", 0.5, "counts", "uncertainty band d in counts (d = band·Δ)", 0.0, 100.0, True
        ),
        Setting("max_window", "float", 0.05, "s", "longest window", 0.0, 10.0, True),
        Setting(
            "fit",
            "str",
            "end",
            "",
            "line through the window ends or the least-squares line",
            choices=("end", "best"),
        ),
    )

    def __init__(
        self, spec: EncoderSpec, band: float = 0.5, max_window: float = 0.05, fit: str = "end"
    ) -> None:
        super().__init__(spec)
        self.band = band
        self.max_window = max_window
        self.fit = fit
        self._best = fit == "best"
        self._setup(_window_samples(spec, max_window, "max_window"))
        self.reset()

    def update(self, sample: DeviceReading) -> Estimate:
        self._push(sample)
        slope = self._best_fit() if self._best else self._end_fit()
        e = self.estimate
        e.velocity = slope * self._step
        e.position = self._c.buf[self._c.head] * self._step
        return e

    def _end_fit(self) -> float:
        cb = self._c.buf
        tb = self._t.buf
        size = self._c.size
        h = self._c.head
        yk = cb[h]
        tk = tb[h]
        d = self.band
        lo = -1e300
        hi = 1e300
        slope = 0.0
        j = 0
        for n in range(1, self._n + 1):
            idx = (h - n) % size
            tau = tk - tb[idx]
            dy = yk - cb[idx]
            b = dy / tau
            if b < lo or b > hi:
                break
            slope = b
            j = n
            lo_n = (dy - d) / tau
            hi_n = (dy + d) / tau
            if lo_n > lo:
                lo = lo_n
            if hi_n < hi:
                hi = hi_n
        self._j = j
        return slope

    def _best_fit(self) -> float:
        cb = self._c.buf
        tb = self._t.buf
        size = self._c.size
        h = self._c.head
        tk = tb[h]
        yk = cb[h]
        d = self.band
        # running sums over i = 0..n of tau = t_{k-i} - t_k (<= 0) and y
        st = 0.0
        stt = 0.0
        sy = yk
        sty = 0.0
        slope = 0.0
        j = 0
        for n in range(1, self._n + 1):
            idx = (h - n) % size
            tau = tb[idx] - tk
            y = cb[idx]
            st += tau
            stt += tau * tau
            sy += y
            sty += tau * y
            m = n + 1
            den = m * stt - st * st
            b = (m * sty - st * sy) / den
            a = (sy - b * st) / m
            ok = True
            for i in range(m):
                ii = (h - i) % size
                if abs(cb[ii] - (a + b * (tb[ii] - tk))) > d:
                    ok = False
                    break
            if not ok:
                break
            slope = b
            j = n
        self._j = j
        return slope

    def internals(self) -> dict[str, float]:
        return {"window": float(self._j), "band": self.band * self._step}
