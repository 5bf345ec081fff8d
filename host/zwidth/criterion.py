"""The instability criterion of a Z-width cell.

A cell (one rendered k, b, I under one operator case) runs for ``seconds``
(default 2 s) from rest. With ``T_e`` = the end of the operator's excitation
(0.15 s, :data:`~hapticbox.host.zwidth.cases.EXCITATION_END`) and the true knob
velocity ω (simulator ground truth, evaluation only):

* **excitation RMS** ``ω_e``: RMS of ω over [0.10 s, 0.40 s) (the flick and its response);
* **tail window**: the last 0.5 s of the run, or the second half of
  [T_e, end) if the run is shorter than T_e + 1 s; **tail RMS** ``ω_t`` is the
  RMS of ω over it, ``saturated`` the time the commanded torque |τ_cmd|
  is at or above the safety limit within it.

The cell is **unstable** if any of:

1. the safety layer tripped (velocity estimate above ``safety.velocity_limit``, 30 rad/s by
   default, a non-finite torque, or its limit-cycle fault: ``safety.limit_cycle_reversals``
   = 10 reversals of the written torque between ±95 % of the limit, each within 50 ms of the
   last, :class:`~hapticbox.target.safety.limits.LimitCycle`);
2. the torque was saturated for ≥ :data:`SATURATION_TIME` (50 ms) within the tail window;
3. sustained oscillation: ``ω_t ≥ OSCILLATION_FLOOR`` (0.05 rad/s) and
   ``ω_t ≥ DECAY_RATIO·ω_e`` (0.25): after the excitation the motion did not die out;
4. it limit-cycled at the torque limit after the excitation: from ``T_e`` on, the
   commanded torque reversed between ±95 % of the limit at ≥ 10 Hz for ≥
   :data:`~hapticbox.host.zwidth.chatter.CHATTER_UNSTABLE` (0.1 s) in total
   (the chatter detector of :mod:`hapticbox.host.zwidth.chatter`, anywhere
   after ``T_e``, not only in the tail: a limit cycle at the limit that friction
   or the hand stops later was still one).

Otherwise it is stable. Stable cells of the sweeps end at exact standstill
(ω_t = 0: friction holds the knob), unstable ones in a saturated limit cycle
of several rad/s, so the thresholds are far from both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from hapticbox.host.zwidth import chatter as chattermod
from hapticbox.host.zwidth.cases import EXCITATION_END

Array = npt.NDArray[np.float64]

EXCITATION_WINDOW = (0.10, 0.40)
TAIL = 0.5
SATURATION_TIME = 0.050
OSCILLATION_FLOOR = 0.05
DECAY_RATIO = 0.25

CRITERION_TEXT = (
    "unstable = safety trip (velocity limit / non-finite torque / limit cycle: 10 reversals of the "
    "written torque between ±95 % of the limit, each within 50 ms), or torque saturated ≥ 50 ms in the "
    "tail window (last 0.5 s), or tail RMS of the knob velocity ≥ 0.05 rad/s and ≥ 0.25 × its RMS over "
    "the excitation window [0.10, 0.40) s, or chatter at the torque limit (τ reversing between ±95 % of "
    "the limit at ≥ 10 Hz) for ≥ 0.1 s after the excitation's end (0.15 s)"
)


def tail_window(seconds: float) -> tuple[float, float]:
    """The tail window [start, end) for a run of ``seconds``."""
    if seconds >= EXCITATION_END + 2 * TAIL:
        return seconds - TAIL, seconds
    return EXCITATION_END + 0.5 * (seconds - EXCITATION_END), seconds


def min_seconds() -> float:
    return EXCITATION_WINDOW[1] + 0.1


@dataclass
class Metrics:
    """Per-cell metrics (arrays of shape (G,)) and the verdict."""

    excitation_rms: Array  # rad/s
    tail_rms: Array  # rad/s
    peak_velocity: Array  # rad/s, |ω| max over the run
    saturated: Array  # s, within the tail window
    tripped: Array  # bool
    chatter: Array  # s, chatter at the torque limit after the excitation's end

    @property
    def stable(self) -> npt.NDArray[np.bool_]:
        oscillating = (self.tail_rms >= OSCILLATION_FLOOR) & (
            self.tail_rms >= DECAY_RATIO * self.excitation_rms
        )
        chattered = self.chatter >= chattermod.CHATTER_UNSTABLE - 1e-9
        return ~(
            self.tripped.astype(bool) | (self.saturated >= SATURATION_TIME - 1e-9) | oscillating | chattered
        )


class Accumulator:
    """Collects the metrics tick by tick: ``observe(t, ω, τ_cmd, tripped)`` with arrays of shape (G,)."""

    def __init__(self, n: int, seconds: float, period: float, limit: float) -> None:
        self.period = period
        self.limit = limit
        self.exc = EXCITATION_WINDOW
        self.tail = tail_window(seconds)
        self.exc_sum = np.zeros(n)
        self.exc_n = 0
        self.tail_sum = np.zeros(n)
        self.tail_n = 0
        self.sat = np.zeros(n)
        self.peak = np.zeros(n)
        self.tripped = np.zeros(n, dtype=bool)
        self.ticks = 0
        self.chatter = chattermod.Streaming(n, limit, period, count_from=round(EXCITATION_END / period))

    def observe(self, t: float, omega: Array, tau_cmd: Array, tripped: npt.NDArray[np.bool_]) -> None:
        eps = 1e-9
        w2 = omega * omega
        np.maximum(self.peak, np.abs(omega), out=self.peak)
        if self.exc[0] - eps <= t < self.exc[1] - eps:
            self.exc_sum += w2
            self.exc_n += 1
        if self.tail[0] - eps <= t < self.tail[1] + eps:
            self.tail_sum += w2
            self.tail_n += 1
            self.sat += np.abs(tau_cmd) >= self.limit
        self.tripped |= tripped
        self.ticks += 1
        # the torque written: τ_cmd (the same as the saturated τ_out at 95 % of the limit), 0 once tripped
        self.chatter.observe(self.ticks, np.where(self.tripped, 0.0, tau_cmd))

    def metrics(self) -> Metrics:
        return Metrics(
            excitation_rms=np.sqrt(self.exc_sum / max(self.exc_n, 1)),
            tail_rms=np.sqrt(self.tail_sum / max(self.tail_n, 1)),
            peak_velocity=self.peak.copy(),
            saturated=self.sat * self.period,
            tripped=self.tripped.copy(),
            chatter=(self.chatter.chatter_ticks * self.period).astype(np.float64),
        )
