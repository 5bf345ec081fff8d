"""What ``hbox check`` concludes from its recordings: one :class:`Result` per row of the table.

All of it reads telemetry only (``common.telemetry`` channels), on *table time*
t = (seq − seq₀)·T, seq₀ the first RUNNING sample of a step (the excitation mode's own
time base: it restarts at START), T = 1/``loop.rate``.

**Direction.** Over the first half of each doublet (+τ_p, then −τ_p) the count changes by
Δc; a positive knob torque must count up (README, sign conventions). |Δc| < :data:`MIN_COUNTS`
in both is "no motion". A wrong sign is either a swapped amplifier (the knob turns against
the command) or a swapped encoder (it counts down while turning +θ): the held-knob
transducer step tells them apart, since a held knob's transducer reads the reaction to the
motor's real torque, τ_meas ≈ −τ_motor, whatever the encoder does:

==================  ===========================  =========================
direction           held transducer gain g        diagnosis
==================  ===========================  =========================
wrong               g < 0 (normal)                encoder direction swapped
wrong               g > 0 (reversed)              amplifier sign swapped
right               g > 0                         transducer sign swapped
no motion           g < 0                         stuck encoder
no motion           g ≈ 0 (or no transducer)      no torque (or both dead)
==================  ===========================  =========================

**Transducer.** Offset τ₀ = mean τ_meas,raw with the hand off at zero torque; gain
g = (m₊ − m₋)/(τ₊ − τ₋) from the means of τ_meas,raw (m) and the written τ_out (τ) over the
settled half of each held plateau. Expected g = −1 (a held knob), within ±:data:`GAIN_TOL`
because friction takes up to f_s of the command before the hand feels it. |g| <
:data:`NO_RESPONSE` is no response: a disconnected transducer (reading a constant, or only
its noise).

**Counts per revolution.** Between the rest before the first doublet and the rest after it the
count moved Δc and the loop's position estimate moved Δθ̂ (rad, from the device's counts per
revolution c_dev, which the loop takes from the device: INFO on a serial board), so
c_loop = 2π·Δc/Δθ̂ is the figure the loop uses; it must agree with what the device says of
itself (c_dev, from the target's ``hbox/<id>/device`` queryable) within :data:`CPR_TOL`, and
where the set has a figure too (the simulator's ``encoder_counts × gear_ratio``, a serial set's
``device.settings.counts_per_rev``) the set's and the device's must agree within
:data:`CPR_TOL` (a mismatch names both); so must the set's ``device.settings.torque_per_volt``
and the device's N·m/V where both exist (J_app below scales with it). Plausibility against physics: a
parabola c(s) = c₀ + ω₀·s + ½·a·s² fitted to the counts of the first half-pulse gives the
knob's acceleration α = 2π·a/c_loop, so an apparent inertia J_app = τ_p/|α| (friction
neglected: J_app ≥ J). A wrong counts-per-revolution scales J_app by the same factor; J_app
outside :data:`INERTIA_RANGE` (a knob to a hand wheel, at the knob) says the figure is
implausible.

**Loop timing.** Every sample's wake-up lateness: a miss is lateness > T/2 (the loop's own
definition); the step fails above :data:`MAX_MISS_FRACTION` misses, or on an overrun fault.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from hapticbox.common.telemetry import Fault, SafetyState
from hapticbox.host.check.plan import Play, Window

PASS, FAIL, SKIP = "PASS", "FAIL", "SKIP"
#: fewer counts than this in a half-pulse is no motion
MIN_COUNTS = 3
#: |g + 1| within this passes the held-knob transducer gain
GAIN_TOL = 0.3
#: |g| below this is no response
NO_RESPONSE = 0.2
#: the offset may be this fraction of τ_p
OFFSET_FRACTION = 0.2
#: |c_loop / c_set − 1| within this passes
CPR_TOL = 0.02
#: plausible inertia at the knob, kg·m² [assumed]
INERTIA_RANGE = (1e-5, 0.1)
#: misses above this fraction of the ticks fail the timing step
MAX_MISS_FRACTION = 0.01


@dataclass(frozen=True, slots=True)
class Result:
    """One row of the report."""

    step: str
    result: str  # PASS, FAIL or SKIP
    measured: str
    expected: str

    def to_dict(self) -> dict[str, str]:
        return {
            "step": self.step,
            "result": self.result,
            "measured": self.measured,
            "expected": self.expected,
        }


@dataclass(frozen=True, slots=True)
class Take:
    """One step's telemetry: channel arrays, the table time ``tt`` (s) and the period T (s)."""

    play: Play
    channels: Mapping[str, np.ndarray]
    tt: np.ndarray
    period: float

    def mean(self, name: str, w: Window) -> float:
        sel = (self.tt >= w.t0) & (self.tt < w.t1)
        return float(np.mean(self.channels[name][sel])) if sel.any() else math.nan

    def at(self, name: str, t: float) -> float:
        """The channel at the first sample with table time ≥ t (NaN past the end)."""
        i = int(np.searchsorted(self.tt, t - 1e-9))
        return float(self.channels[name][i]) if i < len(self.tt) else math.nan

    def faults(self) -> list[str]:
        """The fault codes this take shows while RUNNING or after (names)."""
        state = self.channels["safety_state"]
        bad = (state == SafetyState.FAULT) | (state == SafetyState.ESTOP)
        codes = sorted({int(c) for c in self.channels["fault"][bad] if math.isfinite(c)})
        return [Fault(c).name.lower() for c in codes]


@dataclass(frozen=True, slots=True)
class Device:
    """What the check knows of the device: its backend and the settings a lab would change."""

    backend: str
    counts_per_rev: float | None  # the set's figure, None when the set does not say
    #: what the device says of itself (hbox/<id>/device), None when it was not available
    device_counts_per_rev: float | None = None
    torque_per_volt: float | None = None  # the device's N·m/V
    set_torque_per_volt: float | None = None  # the set's N·m/V, None when the set does not say
    timebase_hz: float | None = None  # the device's edge time stamp clock, Hz
    #: the device watchdog configured (ms), as the device backend reports it; None: not known
    watchdog_ms: float | None = None
    #: the last device watchdog trip's zeroing time on the device clock (ms) before the check
    last_watchdog_ms: float | None = None

    @property
    def amplifier_fix(self) -> str:
        if self.backend == "sim":
            return "flip sim.plant.amplifier_sign"
        return (
            "swap the motor leads (or the amplifier's reference inputs), or set "
            "device.settings.torque_per_volt to minus the board's figure"
        )

    @property
    def encoder_fix(self) -> str:
        if self.backend == "sim":
            return "flip sim.plant.encoder_sign"
        return "swap the encoder's A and B channels (or invert the board's counter direction)"


@dataclass(frozen=True, slots=True)
class Held:
    """The held-knob transducer finding: gain g, offset τ₀ (N·m), noise σ (N·m)."""

    gain: float
    offset: float
    noise: float

    @property
    def sign(self) -> str:
        """``normal`` (g < 0, as a held knob reads), ``reversed``, or ``none`` (no response)."""
        if not math.isfinite(self.gain) or abs(self.gain) < NO_RESPONSE:
            return "none"
        return "normal" if self.gain < 0 else "reversed"


def held(take: Take | None, rest: Take) -> Held | None:
    """The transducer's gain from the held plateaus, its offset and noise from the hand-off rest."""
    if take is None:
        return None
    plus, minus = take.play.window("plus"), take.play.window("minus")
    m = take.mean("tau_meas_raw", plus) - take.mean("tau_meas_raw", minus)
    tau = take.mean("tau_out", plus) - take.mean("tau_out", minus)
    w = rest.play.window("rest")
    sel = (rest.tt >= w.t0) & (rest.tt < w.t1)
    raw = rest.channels["tau_meas_raw"][sel]
    return Held(
        m / tau if tau != 0.0 else math.nan,
        float(np.mean(raw)) if raw.size else math.nan,
        float(np.std(raw)) if raw.size else math.nan,
    )


def _half_counts(take: Take, name: str) -> int:
    w = take.play.window(name)
    return round(take.at("count", w.t1) - take.at("count", w.t0))


def direction(take: Take, found: Held | None, device: Device) -> Result:
    """The direction row (module docstring's table)."""
    dp, dm = _half_counts(take, "plus"), _half_counts(take, "minus")
    tp = take.play.window("plus").torque
    measured = f"Δcount {dp:+d} for +{tp:.3g} N·m, {dm:+d} for −{tp:.3g} N·m"
    faults = take.faults()
    if faults:
        measured += f"; faults: {', '.join(faults)}"
    guard = take.play.velocity_guard
    fast = float(np.nanmax(np.abs(take.channels["velocity"]), initial=0.0))
    if fast > guard:
        measured += f"; the velocity guard ({guard:g} rad/s) stopped the step at {fast:.3g} rad/s"
    expected = "a positive knob torque counts up (+, −)"
    moved = abs(dp) >= MIN_COUNTS, abs(dm) >= MIN_COUNTS
    sign = found.sign if found is not None else "unknown"
    gain = found.gain if found is not None else math.nan
    if not any(moved):
        if sign == "normal":
            why = (
                f"stuck encoder: the held knob's transducer sees the torque (gain {gain:.2f}) "
                "but the encoder did not count; check its cable and supply"
            )
        elif sign == "reversed":
            why = "stuck encoder (and the transducer reads the torque reversed): check the encoder's cable"
        else:
            why = (
                "stuck encoder or no torque: no counts, and "
                + ("no transducer to tell which" if found is None else "the transducer sees no torque either")
                + "; check the amplifier's enable and motor leads, and the encoder's cable"
            )
        return Result("direction", FAIL, measured, f"{expected}; {why}")
    if not all(moved):
        why = (
            "the knob ran faster than the guard: a lighter knob than the check assumes, or a "
            "positive-feedback estimate"
            if fast > guard
            else f"it moved one way only: friction above {tp:.3g} N·m one way, or a bad encoder"
        )
        return Result("direction", FAIL, measured, f"{expected}; {why}")
    right = dp > 0, dm < 0
    if all(right):
        if faults:
            return Result("direction", FAIL, measured, f"{expected}; the step faulted: {', '.join(faults)}")
        return Result("direction", PASS, measured, expected)
    if any(right):
        return Result("direction", FAIL, measured, f"{expected}; inconsistent signs: a glitching encoder?")
    if sign == "reversed":
        why = (
            "amplifier sign is swapped (the held knob's transducer sees the motor push the other way "
            f"too): {device.amplifier_fix}"
        )
    elif sign == "normal":
        why = (
            "encoder direction is swapped (the held knob's transducer sees the motor push the right way): "
            f"{device.encoder_fix}"
        )
    else:
        why = (
            f"amplifier sign or encoder direction is swapped: {device.amplifier_fix}, or "
            f"{device.encoder_fix} (without a working transducer the check cannot tell which: flip one, "
            "check again)"
        )
    return Result("direction", FAIL, measured, f"{expected}; positive feedback if rendered: {why}")


def transducer(
    take: Take | None, found: Held | None, rest: Take, direction_ok: bool, skipped: str = ""
) -> Result:
    """The transducer row: offset, sign and gain against the commanded torque (held knob);
    ``skipped`` says why there is no held take."""
    if take is None or found is None:
        return Result("transducer", SKIP, "—", skipped or "skipped: the knob was not held")
    tp = rest.play.window("plus").torque
    measured = f"offset {found.offset:+.4f} N·m, noise σ {found.noise:.4f} N·m, gain {found.gain:+.3f}"
    expected = (
        f"held knob: τ_meas ≈ −τ_cmd, gain −1 ± {GAIN_TOL:g} (friction); "
        f"|offset| ≤ {OFFSET_FRACTION * tp:.3g} N·m"
    )
    if found.sign == "none":
        reading = (
            "reads a constant"
            if found.noise == 0.0
            else f"reads only noise (σ {found.noise:.3g} N·m) or a constant, no response to the torque"
        )
        return Result("transducer", FAIL, measured, f"{expected}; transducer disconnected: it {reading}")
    if found.sign == "reversed":
        why = (
            "sign reversed: explained by the swapped amplifier (see direction)"
            if not direction_ok
            else "transducer sign reversed: swap its signal leads"
        )
        return Result("transducer", FAIL, measured, f"{expected}; {why}")
    problems = []
    if abs(found.gain + 1.0) > GAIN_TOL:
        problems.append(f"gain {-found.gain:.2f}× the command: check device.settings.transducer_gain or K_t")
    if not abs(found.offset) <= OFFSET_FRACTION * tp:
        problems.append("offset too large: re-zero the transducer's amplifier")
    if problems:
        return Result("transducer", FAIL, measured, f"{expected}; {'; '.join(problems)}")
    return Result("transducer", PASS, measured, expected)


def counts_per_rev(take: Take, device: Device) -> Result:
    """The counts-per-revolution row (module docstring)."""
    play = take.play
    rest, after = play.window("rest"), play.window("after-plus")
    dc = take.mean("count", after) - take.mean("count", rest)
    dth = take.mean("position", after) - take.mean("position", rest)
    if not (abs(dc) >= 20 and math.isfinite(dth) and dth != 0.0):
        return Result(
            "counts/rev", SKIP, f"Δcount {dc:+.0f}", "not measurable: the knob did not move (see direction)"
        )
    c_loop = 2.0 * math.pi * dc / dth
    c_set, c_dev = device.counts_per_rev, device.device_counts_per_rev
    w = play.window("plus")
    sel = (take.tt >= w.t0 + 0.004) & (take.tt <= w.t1)
    s = take.tt[sel] - w.t0
    coef = np.polyfit(s, take.channels["count"][sel], 2) if s.size >= 5 else np.array([0.0, 0.0, 0.0])
    alpha = 2.0 * math.pi * 2.0 * float(coef[0]) / c_loop  # rad/s²
    j_app = abs(w.torque / alpha) if alpha != 0.0 else math.inf
    lo, hi = INERTIA_RANGE
    measured = f"{c_loop:.6g} counts/rev used by the loop; apparent inertia {j_app:.3g} kg·m²"
    ref = c_dev or c_set
    if c_dev:
        src = f"the device's {c_dev:.6g} (hbox/<id>/device)"
        src += f" and the set's {c_set:.6g}" if c_set else ""
    elif c_set:
        src = f"the set's {c_set:.6g} (the device's own figure was not available)"
    else:
        src = "nothing to compare with (neither the device nor the set gave a figure)"
    expected = f"{src} within {CPR_TOL:.0%}; J_app = τ_p/|α| in [{lo:g}, {hi:g}] kg·m²"
    problems = []
    if c_dev and c_set and abs(c_set / c_dev - 1.0) > CPR_TOL:
        problems.append(
            f"the set says {c_set:.6g} counts/rev, the device says {c_dev:.6g}: fix the set "
            "(device.settings.counts_per_rev) or the board"
        )
    if ref and abs(c_loop / ref - 1.0) > CPR_TOL:
        problems.append(f"the loop's counts/rev differ from the {'device' if c_dev else 'set'}'s")
    t_set, t_dev = device.set_torque_per_volt, device.torque_per_volt
    if t_set and t_dev and abs(t_set / t_dev - 1.0) > CPR_TOL:
        problems.append(
            f"the set says {t_set:.6g} N·m/V, the device says {t_dev:.6g}: fix the set "
            "(device.settings.torque_per_volt) or the board"
        )
    if not lo <= j_app <= hi:
        problems.append("implausible: counts/rev (or the torque per volt) is off by the same factor")
    if problems:
        return Result("counts/rev", FAIL, measured, f"{expected}; {'; '.join(problems)}")
    return Result("counts/rev", PASS, measured, expected)


def timing(
    lateness: np.ndarray, faults: list[str], period: float, max_fraction: float = MAX_MISS_FRACTION
) -> Result:
    """The loop-timing row: misses (lateness > T/2) and the lateness p99 over the check's samples;
    more than ``max_fraction`` of the ticks missed fails."""
    late = lateness[np.isfinite(lateness)]
    if late.size == 0:
        return Result("loop timing", SKIP, "no samples", "")
    misses = int(np.count_nonzero(late > 0.5 * period))
    p99 = float(np.percentile(late, 99))
    measured = (
        f"{misses} misses in {late.size} ticks ({late.size * period:.1f} s), lateness p99 {p99 * 1e3:.3f} ms"
    )
    expected = f"misses ≤ {100 * max_fraction:g} % of ticks (a miss: lateness > T/2 = {period * 5e2:.3g} ms)"
    if "overrun" in faults:
        return Result("loop timing", FAIL, measured, f"{expected}; an overrun storm faulted the loop")
    if misses > max_fraction * late.size:
        return Result("loop timing", FAIL, measured, f"{expected}; too many misses for this machine's load")
    return Result("loop timing", PASS, measured, expected)


_WATCHDOG_TEXT = re.compile(r"([0-9]+(?:\.[0-9]*)?) ms after the last (?:valid )?command \(device clock")


def watchdog_event(detail: str) -> float | None:
    """The device-clock time to zero torque, ms, from an event's text: the target's fault event
    ("device: the device watchdog tripped (...): outputs zeroed in the device X ms after the last
    valid command (device clock; ...)") or the serial backend's own words ("device watchdog
    tripped: outputs zeroed X ms after the last valid command (device clock; ...)"); None if the
    text says none."""
    if "watchdog" not in detail:
        return None
    m = _WATCHDOG_TEXT.search(detail)
    return float(m.group(1)) if m else None


#: the row's words for a backend without a device watchdog (the simulator)
NO_DEVICE_WATCHDOG = "not applicable (no device watchdog)"


@dataclass(frozen=True, slots=True)
class Drill:
    """What the check's device-watchdog drill did: ``refused`` says why it did not run ("" if it
    ran); ``periods``: the commands the target withheld; ``seen_ms``: the zeroing time t_z on
    the device clock from the trip's event (ms), None when no trip was seen within ``waited`` s."""

    refused: str = ""
    periods: int = 0
    seen_ms: float | None = None
    waited: float = 0.0


def watchdog(device: Device, seen_ms: float | None, period: float, drill: Drill | None = None) -> Result:
    """The device-watchdog row. A backend without a device watchdog (the simulator) has none to
    check. Elsewhere the check drills it (``drill``: the target withholds its commands on
    purpose, see ``hbox check``) and the trip's zeroing time on the device clock t_z (ms)
    passes when t_z ≤ t_wd + T (docs/device-protocol.md §3.4: the trip is found at the first
    device tick at or past t_wd); a drill without a trip fails (the device kept its outputs
    without commands). A drill that was refused is SKIP with its reason (an earlier trip's
    figure is shown, not judged: a PASS says the drill ran). Without a drill, a trip seen
    during the check (``seen_ms``), else the device's last one before it, is judged the same
    way; none at all is SKIP."""
    name = "device watchdog"
    if device.backend == "sim" or (drill is not None and drill.refused.startswith(NO_DEVICE_WATCHDOG)):
        return Result(name, SKIP, "—", NO_DEVICE_WATCHDOG)
    wd = device.watchdog_ms
    configured = f"{wd:g} ms" if wd else "3 periods (the firmware's default)"
    limit = (wd or 3e3 * period) + 1e3 * period
    expected = f"≤ the watchdog {configured} + one period ({limit:g} ms)"
    if drill is not None and not drill.refused:
        t_z, when = drill.seen_ms, f"drill: {drill.periods} commands withheld"
        if t_z is None:
            return Result(
                name,
                FAIL,
                f"no trip: {drill.periods} commands withheld, nothing zeroed within {drill.waited:g} s",
                f"{expected}; the device kept its outputs without commands: its watchdog does not work",
            )
    elif drill is not None:  # refused: say why, and what an earlier trip showed, unjudged
        earlier = seen_ms if seen_ms is not None else device.last_watchdog_ms
        shown = (
            f"configured: {configured}"
            if earlier is None
            else f"not drilled; an earlier trip zeroed the outputs {earlier:g} ms after the last "
            "valid command"
        )
        return Result(name, SKIP, shown, f"not drilled: {drill.refused}")
    elif seen_ms is not None:
        t_z, when = seen_ms, "during the check"
    elif device.last_watchdog_ms is not None:
        t_z, when = device.last_watchdog_ms, "last trip, before the check"
    else:
        return Result(name, SKIP, f"configured: {configured}", "not drilled, and no trip seen")
    measured = f"outputs zeroed {t_z:g} ms after the last valid command (device clock; {when})"
    if t_z > limit + 1e-6:
        return Result(name, FAIL, measured, f"{expected}; the device zeroes late")
    return Result(name, PASS, measured, expected)
