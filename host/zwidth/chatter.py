"""Chatter and limit-cycle detection on the torque written to the knob.

A haptic rendering that goes unstable on this device does not diverge: the
amplifier's reference saturates and the knob settles into a limit cycle of
tens of hertz, the written torque τ_out swinging between the two torque
limits (``hbox demo --mode admittance`` after the hand lets go: ≈ 60 Hz,
±2.5 N·m, 10 rad/s at the knob). The safety layer's velocity limit (30 rad/s)
never trips on it, so "no fault" says nothing about stability. This module
says it, from τ_out alone (no ground truth needed: it works on a recording of
the real box as on the simulator), with the same definitions for a whole
recording (:func:`analyse`, vectorised) and tick by tick over a grid of cells
(:class:`Streaming`, used by the Z-width criterion).

Definitions (thresholds are the module constants):

* **at the limit**: |τ_out| ≥ :data:`SATURATION_LEVEL` (95 %) of the torque
  limit. *Time at the limit* is the number of such samples × the period.
* **reversal at level L**: a Schmitt trigger with thresholds ±L: a sample
  with τ_out ≥ +L after the last one beyond ±L was ≤ −L, or the mirror
  image. Noise below L never counts; every reversal is a swing of ≥ 2L.
* **chatter at the torque limit**: reversals at L = 95 % of the limit that
  follow each other within :data:`MAX_HALF_PERIOD` (50 ms: a limit cycle of
  ≥ 10 Hz, above the bandwidth of voluntary hand motion, ~5–10 Hz, so a
  user's push one way and then the other is never chatter). *Chatter time*
  is the sum of those intervals (a 2.3 s episode of 60 Hz chatter gives
  ≈ 2.3 s; the time actually spent at the limit within it is less, ≈ 45 %).
* **oscillation**: the same at L = :data:`OSCILLATION_LEVEL` (10 % of the
  limit, 0.25 N·m at 2.5 N·m, far above the transducer noise): a swing of
  ≥ 0.5 N·m at ≥ 10 Hz; an *episode* is a chain of such intervals, and the
  *longest episode* is reported.

A phase of a run (the whole run, or "grasped" / "released" from the
operator script) is **unstable** if

1. it chattered at the torque limit for ≥ :data:`CHATTER_UNSTABLE` (0.1 s,
   about six cycles at 60 Hz) in total, or
2. it oscillated in one episode for ≥ :data:`OSCILLATION_UNSTABLE` (0.5 s):
   a ringing that has not died out after half a second is sustained.

Otherwise it is stable (a decaying ring after a flick, or a push that holds the
torque at the limit in one direction, is not a limit cycle). The Z-width
criterion (:mod:`hapticbox.host.zwidth.criterion`) adds rule 1 after the
excitation's end to its own.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]
Mask = npt.NDArray[np.bool_]

SATURATION_LEVEL = 0.95  # × torque limit
OSCILLATION_LEVEL = 0.10  # × torque limit
MAX_HALF_PERIOD = 0.050  # s: reversals closer than this are one limit cycle (≥ 10 Hz)
CHATTER_UNSTABLE = 0.10  # s of chatter at the torque limit in a phase
OSCILLATION_UNSTABLE = 0.50  # s, one oscillation episode

CRITERIA_TEXT = (
    f"chatter = τ_out reversing between ±{SATURATION_LEVEL:.0%} of the torque limit with half-periods "
    f"≤ {1e3 * MAX_HALF_PERIOD:g} ms (≥ 10 Hz); unstable if chatter ≥ {CHATTER_UNSTABLE:g} s, or an "
    f"oscillation through ±{OSCILLATION_LEVEL:.0%} of the limit at ≥ 10 Hz lasting ≥ "
    f"{OSCILLATION_UNSTABLE:g} s"
)


def reversals(tau: Array, level: float) -> Mask:
    """Per sample: a reversal of the Schmitt trigger at ±``level`` (module doc)."""
    tau = np.nan_to_num(np.asarray(tau, dtype=float))
    s = np.where(tau >= level, 1, np.where(tau <= -level, -1, 0))
    idx = np.flatnonzero(s)
    out = np.zeros(tau.shape, dtype=bool)
    if idx.size > 1:
        sv = s[idx]
        out[idx[1:][sv[1:] != sv[:-1]]] = True
    return out


def _chains(times: Array, max_gap: float) -> list[tuple[float, float]]:
    """Episodes [start, end] of reversal times whose gaps are all ≤ ``max_gap``."""
    if times.size < 2:
        return []
    gaps = np.diff(times)
    close = gaps <= max_gap + 1e-9
    out: list[tuple[float, float]] = []
    start: int | None = None
    for j, c in enumerate(close):
        if c and start is None:
            start = j
        elif not c and start is not None:
            out.append((float(times[start]), float(times[j])))
            start = None
    if start is not None:
        out.append((float(times[start]), float(times[-1])))
    return out


@dataclass(frozen=True)
class PhaseReport:
    """What the torque did in one phase of a run (times in s)."""

    name: str
    duration: float
    at_limit: float
    chatter: float
    chatter_episodes: tuple[tuple[float, float], ...]
    oscillation: float
    longest_oscillation: float
    reversal_rate: float  # reversals at the limit per second of chatter (2 × the cycle's frequency)

    @property
    def chattered(self) -> bool:
        return self.chatter >= CHATTER_UNSTABLE - 1e-9

    @property
    def oscillated(self) -> bool:
        return self.longest_oscillation >= OSCILLATION_UNSTABLE - 1e-9

    @property
    def stable(self) -> bool:
        return not (self.chattered or self.oscillated)

    def verdict(self) -> str:
        of = f"of {self.duration:.2f} s"
        if self.chattered:
            hz = f", ≈ {self.reversal_rate / 2:.0f} Hz" if self.reversal_rate > 0 else ""
            return f"unstable: chattered at the torque limit for {self.chatter:.2f} s {of}{hz}"
        if self.oscillated:
            return (
                f"unstable: oscillated (≥ 10 Hz, ≥ {OSCILLATION_LEVEL:.0%} of the limit) for "
                f"{self.oscillation:.2f} s {of}, longest {self.longest_oscillation:.2f} s"
            )
        extra = f", at the limit {self.at_limit:.2f} s" if self.at_limit >= 0.005 else ""
        ring = f", rang {self.oscillation:.2f} s" if self.oscillation >= 0.005 else ""
        return f"stable ({self.duration:.2f} s{extra}{ring})"


def analyse(
    t: Array, tau: Array, limit: float, phases: Mapping[str, Mask] | None = None
) -> list[PhaseReport]:
    """One :class:`PhaseReport` per phase (``phases``: name → sample mask; default the whole run).

    An interval between two reversals counts in a phase when its later sample is in it.
    """
    t = np.asarray(t, dtype=float)
    tau = np.asarray(tau, dtype=float)
    n = t.size
    period = float(np.median(np.diff(t))) if n > 1 else 0.0
    ph = dict(phases) if phases is not None else {"run": np.ones(n, dtype=bool)}
    sat = np.abs(np.nan_to_num(tau)) >= SATURATION_LEVEL * limit
    out = []
    r_lim = np.flatnonzero(reversals(tau, SATURATION_LEVEL * limit))
    r_osc = np.flatnonzero(reversals(tau, OSCILLATION_LEVEL * limit))

    def intervals(r: npt.NDArray[np.intp], mask: Mask) -> tuple[Array, npt.NDArray[np.intp]]:
        if r.size < 2:
            return np.zeros(0), np.zeros(0, dtype=np.intp)
        gaps = t[r[1:]] - t[r[:-1]]
        keep = (gaps <= MAX_HALF_PERIOD + 1e-9) & mask[r[1:]]
        return gaps[keep], r[1:][keep]

    for name, mask in ph.items():
        mask = np.asarray(mask, dtype=bool)
        g_lim, end_lim = intervals(r_lim, mask)
        g_osc, _ = intervals(r_osc, mask)
        osc_times = t[r_osc[mask[r_osc]]] if r_osc.size else np.zeros(0)
        episodes_osc = _chains(osc_times, MAX_HALF_PERIOD)
        lim_times = t[r_lim[mask[r_lim]]] if r_lim.size else np.zeros(0)
        chatter = float(g_lim.sum())
        out.append(
            PhaseReport(
                name=name,
                duration=float(mask.sum()) * period,
                at_limit=float((sat & mask).sum()) * period,
                chatter=chatter,
                chatter_episodes=tuple(_chains(lim_times, MAX_HALF_PERIOD)),
                oscillation=float(g_osc.sum()),
                longest_oscillation=max((b - a for a, b in episodes_osc), default=0.0),
                reversal_rate=(end_lim.size / chatter) if chatter > 0 else 0.0,
            )
        )
    return out


class Streaming:
    """Chatter at the torque limit over G cells, one tick at a time (for the Z-width sweeps).

    ``observe(tick, tau)`` with τ (the torque written, or the command: the same at
    95 % of the limit) of shape (G,); :attr:`chatter_ticks` counts, per cell, the
    ticks between reversals at 95 % of ``limit`` that follow each other within
    :data:`MAX_HALF_PERIOD`, from the tick ``count_from`` on (the interval's later
    tick decides) — :func:`analyse`'s chatter time divided by the period.
    """

    def __init__(self, n: int, limit: float, period: float, count_from: int = 0) -> None:
        self.level = SATURATION_LEVEL * limit
        self.max_gap = round(MAX_HALF_PERIOD / period)
        self.count_from = count_from
        self.sign = np.zeros(n, dtype=np.int8)  # last sign beyond ±level (0: none yet)
        self.last = np.full(n, -(10**9), dtype=np.int64)  # tick of the last reversal
        self.chatter_ticks = np.zeros(n, dtype=np.int64)

    def observe(self, tick: int, tau: Array) -> None:
        tau = np.nan_to_num(tau)
        s = np.where(tau >= self.level, 1, np.where(tau <= -self.level, -1, 0)).astype(np.int8)
        rev = (s != 0) & (self.sign != 0) & (s != self.sign)
        if rev.any():
            gap = tick - self.last
            if tick >= self.count_from:
                self.chatter_ticks += np.where(rev & (gap <= self.max_gap), gap, 0)
            self.last = np.where(rev, tick, self.last)
        np.copyto(self.sign, s, where=s != 0)
