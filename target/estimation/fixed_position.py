"""Fixed-position estimation: the time between encoder edges (thesis sec. 5.2.2).

Uses the edge time stamps (``edge_ticks``, 80 MHz on the PCI-6602) rather than
the sample clock, so the time resolution is the timebase, not T.
"""

from __future__ import annotations

import math
from typing import ClassVar

from hapticbox.common import constants as C
from hapticbox.target.device.base import DeviceReading
from hapticbox.target.estimation.base import EncoderSpec, Estimate, Estimator, Setting
from hapticbox.target.estimation.edges import EdgeTracker


def bounded_velocity(v: float, since_edge: float, step: float, timeout: float) -> float:
    """Bound a held edge velocity by the time elapsed since the last edge.

    No edge for ``τ = since_edge`` seconds means the knob has covered less than
    one count Δ since (if it kept its direction), so ``|v| < Δ/τ``::

        v_out = sign(v) · min(|v|, Δ/τ),    and v_out = 0 once τ ≥ timeout

    so a stopped knob's estimate decays like ``Δ/τ`` and is exactly zero after
    ``timeout``: never a stale value, never an unbounded extrapolation.
    """
    if since_edge >= timeout:
        return 0.0
    if since_edge > 0.0:
        bound = step / since_edge
        if v > bound:
            return bound
        if v < -bound:
            return -bound
    return v


class FixedPosition(Estimator):
    """Velocity from the time between the two latest edges, rad/s.

    ``v̂ = (θ_e,n − θ_e,n−1) / (t_e,n − t_e,n−1)``  — ``θ_e`` the exact edge
    positions (see :mod:`~hapticbox.target.estimation.edges`), ``t_e`` their
    time stamps; a tick that saw several edges uses the latest one, so the
    numerator is then several counts. Between edges the value is bounded by
    :func:`bounded_velocity` (``|v| ≤ Δ/τ``, zero after ``timeout``).
    Position is ``count·Δ`` (rad); no acceleration. Zero before two edges.
    """

    name: ClassVar[str] = "fixed_position"
    needs_edges: ClassVar[bool] = True
    description: ClassVar[str] = "time between encoder edges from the edge time stamps (fixed-position)"
    settings: ClassVar[tuple[Setting, ...]] = (
        Setting("timeout", "float", 0.05, "s", "no edge for this long: velocity is 0", 0.0, 10.0, True),
        Setting(
            "phase", "float", C.ENCODER_PHASE, "counts", "encoder phase φ of count = floor(θ/Δ + φ)", 0, 1
        ),
    )

    def __init__(self, spec: EncoderSpec, timeout: float = 0.05, phase: float = C.ENCODER_PHASE) -> None:
        super().__init__(spec)
        self.timeout = timeout
        self._step = spec.step
        self._edges = EdgeTracker(spec, phase)
        self.reset()

    def reset(self) -> None:
        self._edges.reset()
        self._v = 0.0
        self._have = False
        self._t_prev = math.nan
        self._p_prev = math.nan
        self._since = math.inf
        self.estimate = Estimate()

    def update(self, sample: DeviceReading) -> Estimate:
        edges = self._edges
        if edges.update(sample):
            if self._have:
                dt = edges.time - self._t_prev
                if dt > 0.0:
                    self._v = (edges.position - self._p_prev) / dt
            self._have = True
            self._t_prev = edges.time
            self._p_prev = edges.position
        e = self.estimate
        if self._have:
            self._since = sample.t - self._t_prev
            e.velocity = bounded_velocity(self._v, self._since, self._step, self.timeout)
        else:
            e.velocity = 0.0
        e.position = sample.count * self._step
        return e

    def internals(self) -> dict[str, float]:
        return {"edge_velocity": self._v, "since_edge": self._since}
