"""Constant elapsed time (CET, Bonert 1989) and its variable-T_el variant.

R. Bonert, "Design of a high performance digital tachometer with a
microcontroller", IEEE Trans. Instrum. Meas. 38(6), 1989 (the thesis' [29]),
thesis sec. 5.2.3 and fig. 6.3: a position counter ``C_p`` and a time counter
``C_t`` start at an encoder edge; after the elapsed time ``T_el`` the counters
stop at the *next* edge, and the mean velocity of the window is::

    v̂ = C_p·Δ / C_t = (θ_e,stop − θ_e,start) / (t_e,stop − t_e,start)   (rad/s)

The stop edge starts the next window. Here the counters are the edge time
stamps (``edge_ticks``) and the exact edge positions. The value is held between
window ends and bounded between edges as in
:func:`~hapticbox.target.estimation.fixed_position.bounded_velocity`
(``|v| ≤ Δ/τ``, zero after ``timeout``). Position is ``count·Δ`` (rad).

The variable variant (the thesis' [3]) chooses the next elapsed time from the
last estimate, so that a window holds about ``counts`` counts::

    T_el = clamp(counts·Δ / |v̂|, t_el_min, t_el_max)
"""

from __future__ import annotations

import math
from typing import ClassVar

from hapticbox.common import constants as C
from hapticbox.common.errors import EstimatorError
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation.base import EncoderSpec, Estimate, Estimator, Setting
from hapticbox.target.estimation.edges import EdgeTracker
from hapticbox.target.estimation.fixed_position import bounded_velocity

_TIMEOUT = Setting("timeout", "float", 0.05, "s", "no edge for this long: velocity is 0", 0.0, 10.0, True)
_PHASE = Setting(
    "phase", "float", C.ENCODER_PHASE, "counts", "encoder phase φ of count = floor(θ/Δ + φ)", 0, 1
)


class ConstantElapsedTime(Estimator):
    """CET with a fixed elapsed time ``t_el`` (s); see the module docstring for the equation."""

    name: ClassVar[str] = "cet"
    needs_edges: ClassVar[bool] = True
    description: ClassVar[str] = "constant elapsed time (Bonert 1989): edges-to-edge mean over >= T_el"
    settings: ClassVar[tuple[Setting, ...]] = (
        Setting("t_el", "float", 0.005, "s", "elapsed time T_el of a window", 0.0, 10.0),
        _TIMEOUT,
        _PHASE,
    )

    def __init__(
        self, spec: EncoderSpec, t_el: float = 0.005, timeout: float = 0.05, phase: float = C.ENCODER_PHASE
    ) -> None:
        super().__init__(spec)
        self.t_el0 = t_el
        self.timeout = timeout
        self._step = spec.step
        self._edges = EdgeTracker(spec, phase)
        self.reset()

    def reset(self) -> None:
        self._edges.reset()
        self.t_el = self.t_el0
        self._v = 0.0
        self._started = False
        self._t_start = math.nan
        self._p_start = math.nan
        self._t_last = math.nan
        self._windows = 0
        self.estimate = Estimate()

    def _next_t_el(self) -> float:
        return self.t_el0

    def update(self, sample: DeviceReading) -> Estimate:
        edges = self._edges
        if edges.update(sample):
            t_e = edges.time
            if not self._started:
                self._started = True
                self._t_start = t_e
                self._p_start = edges.position
            elif t_e - self._t_start >= self.t_el:
                self._v = (edges.position - self._p_start) / (t_e - self._t_start)
                self._windows += 1
                self._t_start = t_e
                self._p_start = edges.position
                self.t_el = self._next_t_el()
            self._t_last = t_e
        e = self.estimate
        if self._started:
            e.velocity = bounded_velocity(self._v, sample.t - self._t_last, self._step, self.timeout)
        else:
            e.velocity = 0.0
        e.position = sample.count * self._step
        return e

    def internals(self) -> dict[str, float]:
        return {"t_el": self.t_el, "window_velocity": self._v, "windows": float(self._windows)}


class VariableElapsedTime(ConstantElapsedTime):
    """CET whose next ``T_el = clamp(counts·Δ/|v̂|, t_el_min, t_el_max)`` (s); starts at ``t_el_max``."""

    name: ClassVar[str] = "cet_variable"
    description: ClassVar[str] = "CET with the elapsed time chosen from the last estimate (variable T_el)"
    settings: ClassVar[tuple[Setting, ...]] = (
        Setting("counts", "float", 4.0, "counts", "counts a window should hold", 0.0, 1e6, True),
        Setting("t_el_min", "float", 0.001, "s", "shortest elapsed time", 0.0, 10.0),
        Setting("t_el_max", "float", 0.05, "s", "longest elapsed time (and the first)", 0.0, 10.0, True),
        _TIMEOUT,
        _PHASE,
    )

    def __init__(
        self,
        spec: EncoderSpec,
        counts: float = 4.0,
        t_el_min: float = 0.001,
        t_el_max: float = 0.05,
        timeout: float = 0.05,
        phase: float = C.ENCODER_PHASE,
    ) -> None:
        if t_el_min > t_el_max:
            raise EstimatorError(
                [("estimator.t_el_min", f"{t_el_min!r} exceeds t_el_max = {t_el_max!r}: must be <= t_el_max")]
            )
        self.counts = counts
        self.t_el_min = t_el_min
        self.t_el_max = t_el_max
        super().__init__(spec, t_el_max, timeout, phase)

    def _next_t_el(self) -> float:
        v = abs(self._v)
        if v <= 0.0:
            return self.t_el_max
        t = self.counts * self._step / v
        return self.t_el_min if t < self.t_el_min else self.t_el_max if t > self.t_el_max else t
