"""The identification excitation: a knob torque τ(t) [N·m] as a pure function of time.

Two plays (the fit needs both for absolute units, see :mod:`.fit`):

- **free** (nobody touches the knob): rest, a multisine faded in over one period
  ``P``, ``periods`` whole periods, faded out over one period, rest; then a slow torque
  ramp towards +θ, rest, a ramp towards −θ, rest (breakaway, each direction); then ``kicks``
  short torque pulses, alternately towards +θ and −θ, each followed by a coast to a stop
  (coast-down: viscous and Coulomb friction without a reversal in sight);
- **held** (an operator holds the knob, any way they like; the transducer measures
  their torque): the low band of the multisine only, faded in and out.

The multisine is ``τ(t) = w(t)·Σ_k A_k·sin(2π f_k t + φ_k)`` with lines on whole multiples of
1/P (so every steady period holds whole cycles of every line: leakage-free DFT), Schroeder
phases φ_k = −π k(k−1)/n (low crest factor) and a raised-cosine envelope w(t) over the first
and last period. The low band (rigid-body fit: ``low_band`` Hz, A_k ∝ √f_k) carries most of
the motion; the high band (``high_step`` Hz apart from ``high_start`` to 0.45 × the loop rate,
equal amplitudes) excites the first compliant mode and the current-loop lag.

**How the limits are met.**

- Torque: the design scales the sum so that max|τ(t)| ≤ 0.9·τ_lim, computed on a 10 kHz grid
  of the whole signal; :class:`Guard` clips every output to ±τ_lim as well.
- Velocity, by design: a free knob of inertia J driven by τ, with no friction at all, turns at
  ω(t) = (1/J)∫₀ᵗ τ dt. The design takes a conservative **lower** bound J_min on the inertia
  (``inertia_min``; default half the nominal Haptic Box's 8.3e-4 kg·m²) and scales the low
  band so that max|(1/J_min)∫τ| ≤ ``speed_fraction`` × ω_lim. Friction and damping only slow
  the knob down; a heavier knob turns slower. A ramp stops as soon as the knob moves (below).
- A kick of torque τ_k for t_k gives at most Δω = τ_k·t_k/J_min: t_k is chosen so that this is
  ``speed_fraction`` × ω_lim.
- Velocity, at run time: :class:`Guard` (applied by the caller on every tick) estimates
  ω̂ = Δθ/Δt over the last 5 ticks; beyond 0.8·ω_lim it trips and ramps the torque to zero
  over ``stop_ramp`` and keeps it there (the record says when). During a ramp segment it
  sets the torque to zero once the encoder has moved ``release_counts`` from where the ramp
  began (breakaway seen: the knob must not spin up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from hapticbox.common.errors import IdentificationError
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

NOMINAL_INERTIA = 8.28e-4  # kg·m², the Haptic Box at the knob (rotor 6.78e-4 + knob side 1.5e-4)
DEFAULT_INERTIA_MIN = 0.5 * NOMINAL_INERTIA
LOW_BAND = (6.0, 8.0, 10.0, 12.0, 15.0, 18.0, 22.0, 26.0, 30.0, 35.0, 40.0)  # Hz
TRIP_FRACTION = 0.8  # the guard trips at this fraction of the velocity limit
TORQUE_FRACTION = 0.9  # the design's torque peak, fraction of the limit


@dataclass(frozen=True, slots=True)
class Segment:
    """One part of a play: ``kind`` is ``rest``, ``multisine`` or ``ramp`` (``direction`` ±1)."""

    kind: str
    start: float  # s
    duration: float  # s
    direction: int = 0

    @property
    def end(self) -> float:
        return self.start + self.duration


@dataclass(frozen=True, slots=True)
class Excitation:
    """A designed play: τ(t) in N·m at the knob, a pure function of time (see the module)."""

    held: bool
    period: float  # s, P
    periods: int  # steady periods between fade-in and fade-out
    lines: tuple[float, ...]  # Hz
    amplitudes: tuple[float, ...]  # N·m
    phases: tuple[float, ...]  # rad
    ramp_rate: float  # N·m/s
    ramp_peak: float  # N·m
    kick_torque: float  # N·m
    kick_time: float  # s
    torque_limit: float  # N·m
    velocity_limit: float  # rad/s
    inertia_min: float  # kg·m²
    design_speed: float  # rad/s, max |(1/J_min)∫τ| of the multisine
    n_low: int  # lines[:n_low] are the low band, the rest the high band
    segments: tuple[Segment, ...] = field(default=())

    @property
    def duration(self) -> float:
        return self.segments[-1].end

    @property
    def multisine(self) -> Segment:
        return next(s for s in self.segments if s.kind == "multisine")

    def steady(self) -> tuple[float, float]:
        """Start and end (s) of the steady periods (after the fade-in and one settling period)."""
        m = self.multisine
        return m.start + 2.0 * self.period, m.start + (1 + self.periods) * self.period

    def segment_at(self, t: float) -> Segment:
        for s in self.segments:
            if t < s.end:
                return s
        return self.segments[-1]

    def torque(self, t: FloatArray | float) -> FloatArray:
        """τ(t), N·m, for an array of times (s)."""
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        out = np.zeros_like(tt)
        for s in self.segments:
            sel = (tt >= s.start) & (tt < s.end)
            if not sel.any():
                continue
            x = tt[sel] - s.start
            if s.kind == "multisine":
                out[sel] = self._envelope(x, s.duration) * self._sum(x)
            elif s.kind == "kick":
                out[sel] = s.direction * np.where(x < self.kick_time, self.kick_torque, 0.0)
            elif s.kind == "ramp":
                out[sel] = s.direction * np.minimum(self.ramp_rate * x, self.ramp_peak)
        return out

    def _sum(self, x: FloatArray) -> FloatArray:
        f = np.asarray(self.lines)[:, None]
        a = np.asarray(self.amplitudes)[:, None]
        p = np.asarray(self.phases)[:, None]
        out: FloatArray = (a * np.sin(2.0 * math.pi * f * x[None, :] + p)).sum(axis=0)
        return out

    def _envelope(self, x: FloatArray, duration: float) -> FloatArray:
        P = self.period
        w = np.ones_like(x)
        rise = x < P
        w[rise] = 0.5 * (1.0 - np.cos(math.pi * x[rise] / P))
        fall = x > duration - P
        w[fall] = 0.5 * (1.0 - np.cos(math.pi * (duration - x[fall]) / P))
        return w


def _schroeder(n: int) -> FloatArray:
    k = np.arange(1, n + 1, dtype=np.float64)
    return -math.pi * k * (k - 1) / n


def _peaks(
    lines: FloatArray, amps: FloatArray, phases: FloatArray, P: float, total: float
) -> tuple[float, float]:
    """max|τ| and max|∫τ dt| (N·m, N·m·s) of the enveloped multisine, on a 10 kHz grid."""
    t = np.arange(0.0, total, 1e-4)
    w = np.ones_like(t)
    w[t < P] = 0.5 * (1.0 - np.cos(math.pi * t[t < P] / P))
    fall = t > total - P
    w[fall] = 0.5 * (1.0 - np.cos(math.pi * (total - t[fall]) / P))
    tau = np.zeros_like(t)
    for f, a, p in zip(lines, amps, phases, strict=True):
        tau += a * np.sin(2.0 * math.pi * f * t + p)
    tau *= w
    integral = np.cumsum(tau) * 1e-4
    return float(np.max(np.abs(tau))), float(np.max(np.abs(integral)))


def design(
    *,
    torque_limit: float,
    velocity_limit: float,
    rate: float = 1000.0,
    held: bool = False,
    inertia_min: float = DEFAULT_INERTIA_MIN,
    speed_fraction: float = 0.75,
    periods: int = 8,
    period: float = 1.0,
    high_start: float = 80.0,
    high_step: float = 5.0,
    high_share: float = 0.45,
    ramp_rate: float = 0.04,
    ramp_peak: float = 0.25,
    rest: float = 1.0,
    kicks: int = 12,
    kick_coast: float = 0.7,
) -> Excitation:
    """Design a play within ``torque_limit`` (N·m) and ``velocity_limit`` (rad/s).

    ``high_share``: the high band's share of the torque peak (free play only). ``ramp_peak`` is
    capped at the torque limit. Refuses (:class:`IdentificationError`) limits or settings it
    cannot meet, naming the field.
    """
    checks = (
        ("torque_limit", torque_limit, torque_limit > 0.0, "must be > 0 N·m"),
        ("velocity_limit", velocity_limit, velocity_limit > 0.0, "must be > 0 rad/s"),
        ("rate", rate, rate >= 2.0 * max(LOW_BAND) * 4.0, f"must be ≥ {8 * max(LOW_BAND):g} Hz"),
        ("inertia_min", inertia_min, inertia_min > 0.0, "must be > 0 kg·m²"),
        ("speed_fraction", speed_fraction, 0.0 < speed_fraction <= TRIP_FRACTION, "must be in (0, 0.8]"),
        ("periods", periods, periods >= 3, "must be ≥ 3 (one settles, the rest are averaged)"),
        (
            "period",
            period,
            period > 0.0 and abs(period - round(period)) < 1e-9,
            "must be a whole number of s",
        ),
        ("ramp_rate", ramp_rate, ramp_rate > 0.0, "must be > 0 N·m/s"),
        ("ramp_peak", ramp_peak, ramp_peak > 0.0, "must be > 0 N·m"),
        ("high_share", high_share, 0.0 <= high_share < 1.0, "must be in [0, 1)"),
    )
    for name, value, ok, rule in checks:
        if not (ok and math.isfinite(float(value))):
            raise IdentificationError(f"excitation: {name}: {value!r} {rule}")
    low = np.asarray(LOW_BAND, dtype=np.float64)
    nyq = 0.5 * rate
    high = (
        np.arange(high_start, 0.9 * nyq + 1e-9, high_step) if not held and high_share > 0.0 else np.zeros(0)
    )
    total = (2 + periods) * period
    # low band alone, scaled to the velocity budget (frictionless J_min: the conservative bound)
    a_low = np.sqrt(low / low[0])
    ph_low = _schroeder(low.size)
    v_budget = speed_fraction * velocity_limit
    _, area = _peaks(low, a_low, ph_low, period, total)
    a_low *= v_budget * inertia_min / area
    lines = low
    amps = a_low
    phases = ph_low
    if high.size:
        a_high = np.ones_like(high)
        ph_high = _schroeder(high.size) + 0.5
        _peak_low, _ = _peaks(low, a_low, ph_low, period, total)
        peak_high, _ = _peaks(high, a_high, ph_high, period, total)
        a_high *= high_share * TORQUE_FRACTION * torque_limit / peak_high
        lines = np.concatenate([low, high])
        amps = np.concatenate([a_low, a_high])
        phases = np.concatenate([ph_low, ph_high])
    # both constraints on the whole sum
    peak, area = _peaks(lines, amps, phases, period, total)
    scale = min(1.0, TORQUE_FRACTION * torque_limit / peak, v_budget * inertia_min / area)
    amps = amps * scale
    design_speed = area * scale / inertia_min
    peak_r = min(ramp_peak, TORQUE_FRACTION * torque_limit)
    kick_tau = 0.5 * TORQUE_FRACTION * torque_limit
    kick_t = v_budget * inertia_min / kick_tau
    segs: list[Segment] = []
    t = 0.0

    def add(kind: str, dur: float, direction: int = 0) -> None:
        nonlocal t
        segs.append(Segment(kind, t, dur, direction))
        t += dur

    add("rest", 0.2)
    add("multisine", total)
    add("rest", rest)
    if not held:
        add("ramp", peak_r / ramp_rate, +1)
        add("rest", rest)
        add("ramp", peak_r / ramp_rate, -1)
        add("rest", rest)
        for j in range(kicks):
            add("kick", kick_coast, 1 if j % 2 == 0 else -1)
    return Excitation(
        held=held,
        period=period,
        periods=periods,
        lines=tuple(float(x) for x in lines),
        amplitudes=tuple(float(x) for x in amps),
        phases=tuple(float(x) for x in phases),
        ramp_rate=ramp_rate,
        ramp_peak=peak_r,
        kick_torque=kick_tau,
        kick_time=kick_t,
        torque_limit=torque_limit,
        velocity_limit=velocity_limit,
        inertia_min=inertia_min,
        design_speed=design_speed,
        n_low=int(low.size),
        segments=tuple(segs),
    )


class Guard:
    """The runtime guard the caller applies on every tick: τ_out = clip(g·τ, ±τ_lim).

    ``g`` is 1 until the speed estimate ω̂ = (θ_k − θ_{k−5})/(5·T) exceeds
    :data:`TRIP_FRACTION` × ω_lim; then it falls linearly to 0 over ``stop_ramp`` seconds and
    stays there (``tripped_at`` says when). In a ramp segment the output is 0 from the tick the
    encoder has moved ``release_counts`` counts from where the segment began. Floats and a
    fixed five-slot ring only: it could run in a real-time loop as it is.
    """

    def __init__(
        self,
        excitation: Excitation,
        *,
        counts_per_rev: float,
        period: float,
        stop_ramp: float = 0.1,
        release_counts: int = 3,
    ) -> None:
        self.x = excitation
        self.rad_per_count = 2.0 * math.pi / counts_per_rev
        self.T = period
        self.stop_ramp = max(stop_ramp, period)
        self.release_counts = release_counts
        self.trip_speed = TRIP_FRACTION * excitation.velocity_limit
        self.ring = [0, 0, 0, 0, 0]
        self.n = 0
        self.tripped_at = -1.0
        self.seg_start = -1.0
        self.seg_count = 0
        self.released_at = -1.0

    @property
    def tripped(self) -> bool:
        return self.tripped_at >= 0.0

    def apply(self, t: float, tau: float, count: int) -> float:
        """The torque (N·m) to command at time ``t`` (s) for the signal's ``tau``, given the
        encoder ``count`` just read."""
        old = self.ring[self.n % 5]
        self.ring[self.n % 5] = count
        self.n += 1
        if self.n > 5 and not self.tripped:
            speed = abs(count - old) * self.rad_per_count / (5.0 * self.T)
            if speed > self.trip_speed:
                self.tripped_at = t
        g = 1.0
        if self.tripped:
            g = max(0.0, 1.0 - (t - self.tripped_at) / self.stop_ramp)
        seg = self.x.segment_at(t)
        if seg.kind == "ramp":
            if seg.start != self.seg_start:
                self.seg_start = seg.start
                self.seg_count = count
                self.released_at = -1.0
            if self.released_at < 0.0 and abs(count - self.seg_count) >= self.release_counts:
                self.released_at = t
            if self.released_at >= 0.0:
                g = 0.0
        lim = self.x.torque_limit
        return min(max(g * tau, -lim), lim)
