"""The instability criterion of a Z-width cell: does the motion after an excitation decay?

A cell (one rendered k, b, I under one operator case) runs for ``seconds``
(default 2 s) from rest once per excitation of its case
(:func:`hapticbox.host.zwidth.cases.OperatorCase.excitations`: pushes of up to
≈ 1 N·m through the grasp, and a release from a deflection); it is stable only if
it is stable under **every** one. Per run, with ``T_e`` the end of that
excitation and the true knob velocity ω (simulator ground truth, evaluation
only):

* **oscillation envelope**: over each window j of :data:`WINDOW` (0.1 s, windows
  aligned at t = 0), e_j = max(0, min(max ω, −min ω)), the smaller of the knob's
  excursions forwards and backwards: the amplitude A − |d| of an oscillation of
  amplitude A about a drift d (A for a ring about rest), and 0 for motion that
  does not reverse. A held knob dragged by the hand's spring through a heavy
  virtual damper creeps for seconds (time constant b/K_g: 3 s at b = 1.5
  N·m·s/rad, K_g = 0.5 N·m/rad), its velocity jittering with the encoder's
  quantisation but never reversing: that is not an oscillation (the criterion
  before issue 15 called it one, which is what made b_max grow with the run's
  length);
* **decay rate** λ (1/s): the least-squares slope of ln max(e_j, :data:`LOG_FLOOR`)
  against the windows' mid-times, over the later half of the windows that start
  at or after ``T_e`` + :data:`SETTLE` (at least :data:`MIN_WINDOWS` of them, or all
  after ``T_e`` if fewer): an exponential e_j ∝ exp(λt) has the same λ whatever the
  run length, so the verdict does not move with it;
* **at rest** (not oscillating): the last window's e is at most max(:data:`REST_PEAK`,
  :data:`REST_FRACTION` × the run's peak |ω|) (friction holds the knob, it creeps
  without oscillating, or it barely dithers);
* ``tail_rms`` (RMS of ω over the last :data:`TAIL` s) and ``saturated`` (time
  |τ_cmd| ≥ the limit within it), ``excitation_rms`` (RMS of ω over [0.10, 0.40) s)
  are reported beside.

The run is **unstable** if any of:

1. the safety layer tripped (velocity estimate above ``safety.velocity_limit``, 30 rad/s
   by default, a non-finite torque, or its limit-cycle fault: ``safety.limit_cycle_reversals``
   = 10 reversals of the written torque between ±95 % of the limit, each within 50 ms of the
   last, :class:`~hapticbox.target.safety.limits.LimitCycle`);
2. the torque was saturated for ≥ :data:`SATURATION_TIME` (50 ms) within the last
   :data:`TAIL` s;
3. the motion does not decay: not at rest and λ > −:data:`DECAY_MARGIN` (0.5 1/s:
   an envelope that does not at least halve in 1.4 s is a sustained oscillation);
4. it limit-cycled at the torque limit after the excitation: from ``T_e`` on, the
   commanded torque reversed between ±95 % of the limit at ≥ 10 Hz for ≥
   :data:`~hapticbox.host.zwidth.chatter.CHATTER_UNSTABLE` (0.1 s) in total
   (the chatter detector of :mod:`hapticbox.host.zwidth.chatter`, anywhere after
   ``T_e``, not only in the tail).

Otherwise it is stable: decaying (λ ≤ −0.5 1/s) or at rest. A cell's reported
metrics are those of its worst excitation (:func:`worst`): the first unstable one,
else the one with the slowest decay.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from hapticbox.host.zwidth import chatter as chattermod
from hapticbox.host.zwidth.cases import EXCITATION_END

Array = npt.NDArray[np.float64]

EXCITATION_WINDOW = (0.10, 0.40)
TAIL = 0.5
SATURATION_TIME = 0.050
#: the envelope's window, s (one period of a 10 Hz oscillation)
WINDOW = 0.1
#: windows starting less than this after the excitation's end are not fitted, s
SETTLE = 0.1
#: fewest windows the decay rate is fitted over
MIN_WINDOWS = 3
#: stable needs λ ≤ −DECAY_MARGIN, 1/s
DECAY_MARGIN = 0.5
#: at rest: the last window's envelope ≤ max(REST_PEAK, REST_FRACTION × peak |ω|), rad/s. REST_PEAK is
#: one encoder count of position amplitude at 10 Hz, 2π·10 Hz·(2π/14 222) = 0.028 rad/s: an oscillation
#: the encoder can hardly see, like the dither a creeping knob's quantisation leaves as it arrives
REST_PEAK = 0.028
REST_FRACTION = 0.002
#: envelopes below this are taken as this in the log (exact standstill), rad/s
LOG_FLOOR = 1e-4

CRITERION_TEXT = (
    "every excitation of the operator case is run; a cell is stable only if stable for every one. "
    "Unstable = safety trip (velocity limit / non-finite torque / limit cycle: 10 reversals of the "
    "written torque between ±95 % of the limit, each within 50 ms), or torque saturated ≥ 50 ms in the "
    "last 0.5 s, or the oscillation does not decay: its envelope (per 0.1 s window, the smaller of the "
    "knob velocity's forward and backward excursions, 0 if it does not reverse) fitted as exp(λt) over "
    "the later half of the windows after the excitation has λ > −0.5 1/s and the last window still "
    "oscillates (> max(0.028 rad/s, 0.2 % of the run's peak |velocity|)), or chatter at the torque "
    "limit (τ reversing between ±95 % of the limit at ≥ 10 Hz) for ≥ 0.1 s after the excitation's end"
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
    """Per-run metrics (arrays of shape (G,)) and the verdict."""

    excitation_rms: Array  # rad/s
    tail_rms: Array  # rad/s
    peak_velocity: Array  # rad/s, |ω| max over the run
    saturated: Array  # s, within the tail window
    tripped: Array  # bool
    chatter: Array  # s, chatter at the torque limit after the excitation's end
    decay_rate: Array  # λ, 1/s, of the envelope over the later tail
    tail_peak: Array  # rad/s, the last window's oscillation envelope e
    excitation: npt.NDArray[np.int64]  # index of the run's excitation in its case's list

    @property
    def at_rest(self) -> npt.NDArray[np.bool_]:
        return self.tail_peak <= np.maximum(REST_PEAK, REST_FRACTION * self.peak_velocity)

    @property
    def decaying(self) -> npt.NDArray[np.bool_]:
        return self.decay_rate <= -DECAY_MARGIN

    @property
    def stable(self) -> npt.NDArray[np.bool_]:
        sustained = ~(self.at_rest | self.decaying)
        chattered = self.chatter >= chattermod.CHATTER_UNSTABLE - 1e-9
        return ~(
            self.tripped.astype(bool) | (self.saturated >= SATURATION_TIME - 1e-9) | sustained | chattered
        )

    def take(self, index: npt.NDArray[np.intp]) -> Metrics:
        """The runs ``index`` (every field indexed alike)."""
        return Metrics(**{f.name: getattr(self, f.name)[index] for f in dataclasses.fields(self)})


def concat(parts: list[Metrics]) -> Metrics:
    """The runs of ``parts`` one after the other."""
    names = [f.name for f in dataclasses.fields(Metrics)]
    return Metrics(**{n: np.concatenate([getattr(p, n) for p in parts]) for n in names})


def worst(runs: Metrics, n: int) -> Metrics:
    """Per cell, the metrics of its worst run: ``runs`` holds E runs of ``n`` cells, excitation e of
    cell c at e·n + c. Worst = the first unstable excitation, else the one with the largest λ."""
    e_count = runs.stable.size // n
    stable = runs.stable.reshape(e_count, n)
    rate = np.where(runs.at_rest, -math.inf, runs.decay_rate).reshape(e_count, n)
    first_bad = np.argmax(~stable, axis=0)
    slowest = np.argmax(rate, axis=0)
    pick = np.where(~stable.all(axis=0), first_bad, slowest)
    return runs.take(pick * n + np.arange(n))


def decay_rate(envelope: Array, mids: Array, first: npt.NDArray[np.intp]) -> Array:
    """λ per run (1/s): the slope of ln max(e, LOG_FLOOR) on the later half of the windows
    ``first[p]`` … end (at least MIN_WINDOWS, or all from ``first[p]`` when fewer).

    ``envelope`` has shape (W, G), ``mids`` (W,) the windows' mid-times."""
    W = envelope.shape[0]
    avail = W - first
    use = np.maximum(np.where(avail >= 2 * MIN_WINDOWS, avail // 2, np.minimum(avail, MIN_WINDOWS)), 2)
    start = np.maximum(W - use, 0)
    j = np.arange(W)[:, None]
    w = (j >= start[None, :]).astype(float)
    y = np.log(np.maximum(envelope, LOG_FLOOR))
    x = mids[:, None]
    sw = w.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        xm = (w * x).sum(axis=0) / sw
        ym = (w * y).sum(axis=0) / sw
        sxx = (w * (x - xm) ** 2).sum(axis=0)
        sxy = (w * (x - xm) * (y - ym)).sum(axis=0)
        lam: Array = np.where((sw >= 2) & (sxx > 0), sxy / sxx, 0.0)
    return lam


class Accumulator:
    """Collects the metrics tick by tick: ``observe(t, ω, τ_cmd, tripped)`` with arrays of shape (G,).

    ``ends`` is each run's excitation end T_e, s (scalar or (G,)); ``excitation`` each run's
    excitation index (reported). Chatter counts from the earliest T_e of the batch."""

    def __init__(
        self,
        n: int,
        seconds: float,
        period: float,
        limit: float,
        ends: float | Array = EXCITATION_END,
        excitation: npt.NDArray[np.int64] | None = None,
    ) -> None:
        self.period = period
        self.limit = limit
        self.n = n
        self.exc = EXCITATION_WINDOW
        self.tail = tail_window(seconds)
        self.ends = np.broadcast_to(np.asarray(ends, dtype=float), (n,)).copy()
        self.excitation = np.zeros(n, dtype=np.int64) if excitation is None else excitation.astype(np.int64)
        self.exc_sum = np.zeros(n)
        self.exc_n = 0
        self.tail_sum = np.zeros(n)
        self.tail_n = 0
        self.sat = np.zeros(n)
        self.peak = np.zeros(n)
        self.tripped = np.zeros(n, dtype=bool)
        self.ticks = 0
        self.per_window = max(1, round(WINDOW / period))
        self.n_windows = max(1, math.ceil(round(seconds / period) / self.per_window))
        self.envelope = np.zeros((self.n_windows, n))
        self._win = 0
        self._hi = np.full(n, -math.inf)  # max ω over the window
        self._lo = np.full(n, math.inf)  # min ω over the window
        self._tau = 0
        self.chatter = chattermod.Streaming(
            n, limit, period, count_from=round(float(self.ends.min()) / period)
        )

    def observe(self, t: float, omega: Array, tau_cmd: Array, tripped: npt.NDArray[np.bool_]) -> None:
        eps = 1e-9
        a = np.abs(omega)
        np.maximum(self.peak, a, out=self.peak)
        np.maximum(self._hi, omega, out=self._hi)
        np.minimum(self._lo, omega, out=self._lo)
        self._tau += 1
        if self.exc[0] - eps <= t < self.exc[1] - eps:
            self.exc_sum += omega * omega
            self.exc_n += 1
        if self.tail[0] - eps <= t < self.tail[1] + eps:
            self.tail_sum += omega * omega
            self.tail_n += 1
            self.sat += np.abs(tau_cmd) >= self.limit
        self.tripped |= tripped
        self.ticks += 1
        if self._tau == self.per_window:
            self._close()
        # the torque written: τ_cmd (the same as the saturated τ_out at 95 % of the limit), 0 once tripped
        self.chatter.observe(self.ticks, np.where(self.tripped, 0.0, tau_cmd))

    def _close(self) -> None:
        """End of a window: e = max(0, min(max ω, −min ω)) over it (module doc)."""
        if self._tau > 0 and self._win < self.n_windows:
            np.maximum(np.minimum(self._hi, -self._lo), 0.0, out=self.envelope[self._win])
            self._win += 1
        self._hi.fill(-math.inf)
        self._lo.fill(math.inf)
        self._tau = 0

    def metrics(self) -> Metrics:
        if self._tau > 1:  # a last, partial window
            self._close()
        used = max(1, min(self._win, self.n_windows))
        env = self.envelope[:used]
        span = self.per_window * self.period
        starts = np.arange(used) * span
        mids: Array = (starts + 0.5 * span).astype(np.float64)
        after = self.ends + SETTLE - 1e-9
        first = np.searchsorted(starts, after, side="left").astype(np.intp)
        return Metrics(
            excitation_rms=np.sqrt(self.exc_sum / max(self.exc_n, 1)),
            tail_rms=np.sqrt(self.tail_sum / max(self.tail_n, 1)),
            peak_velocity=self.peak.copy(),
            saturated=self.sat * self.period,
            tripped=self.tripped.copy(),
            chatter=(self.chatter.chatter_ticks * self.period).astype(np.float64),
            decay_rate=decay_rate(env, mids, np.minimum(first, used - 1)),
            tail_peak=env[-1].copy(),
            excitation=self.excitation.copy(),
        )
