"""What ``hbox check`` plays: the excitation tables and the sets that carry them.

Every step is one deploy of the target's active set with ``controller.mode = "excitation"``
and a table (:class:`~hapticbox.target.control.excitation.Excitation`, code 3), so the device,
the estimator and every safety limit stay those of the active set. The torques are small
and short:

* pulse height τ_p = 0.1·``safety.torque_limit`` (≤ 10 % of the limit, issue 12);
* no pulse (time at non-zero torque) lasts more than 0.5 s;
* the mode's velocity guard ω_g = min(15 rad/s, ``safety.velocity_limit``/2): above it the
  output is zero until the next START, so a free knob cannot run away.

**direction** (hand off the knob): 0.3 s at zero torque (the transducer's offset), then two
doublets, +τ_p for T_p then −τ_p for T_p, and after a pause −τ_p then +τ_p
(T_p = :data:`PULSE`). A doublet gives the knob no net impulse: the free knob (inertia J,
Coulomb friction f) moves Δθ ≈ (τ_p − f)·T_p²/(2J) in the first half and is stopped by the
second; on the Haptic Box (J = 8.3e-4 kg·m², f = 40 mN·m, τ_p = 0.25 N·m) that is 0.05 rad,
115 counts, at a peak speed of 5 rad/s, a third of ω_g. The count's change over each first
half gives the direction.

**transducer** (hand on the knob: the simulated hand's ``hold`` script on the simulator):
0.3 s at zero, a ramp to +τ_p over 0.1 s, 0.3 s at +τ_p, a ramp down, a pause, the same to
−τ_p. A held knob does not accelerate, so the transducer reads the hand's reaction,
τ_meas ≈ −τ_cmd (up to the friction the hand does not have to hold, |f| ≤ f_s).

**drill** (hand off the knob; a device with a watchdog of its own): zero torque while the
target withholds its commands (the ``drill`` command) until the device's watchdog zeroes
its outputs.
"""

from __future__ import annotations

from dataclasses import dataclass

from hapticbox.common.params import ParameterSet
from hapticbox.host.excitation import table_set

#: pulse height as a fraction of ``safety.torque_limit``
TORQUE_FRACTION = 0.1
#: the longest time any pulse of a step keeps a non-zero torque, s
MAX_PULSE = 0.5
#: half a doublet of the direction step, s
PULSE = 0.02
#: an edge of a table (zero to τ_p), s
EDGE = 0.002
#: the velocity guard, rad/s (at most half the set's velocity limit)
GUARD = 15.0
#: the drill table's length, s (zero torque: the table ends, the torque stays zero)
DRILL_TABLE = 1.0


@dataclass(frozen=True, slots=True)
class Window:
    """A named span of table time [t0, t1), s, and the knob torque commanded over it, N·m."""

    name: str
    t0: float
    t1: float
    torque: float


@dataclass(frozen=True, slots=True)
class Play:
    """One step's table and the windows its analysis reads."""

    step: str
    hand: str  # "off" or "on": where the operator's hand must be
    t: tuple[float, ...]
    torque: tuple[float, ...]
    windows: tuple[Window, ...]
    velocity_guard: float

    @property
    def duration(self) -> float:
        """The table's length, s (its last row)."""
        return self.t[-1]

    def window(self, name: str) -> Window:
        return next(w for w in self.windows if w.name == name)

    def longest_pulse(self) -> float:
        """The longest run of table time at non-zero torque, s (issue 12: ≤ 0.5 s)."""
        longest = 0.0
        start: float | None = None
        for i in range(len(self.t) - 1):
            nonzero = self.torque[i] != 0.0 or self.torque[i + 1] != 0.0
            if nonzero and start is None:
                start = self.t[i]
            if not nonzero and start is not None:
                longest = max(longest, self.t[i] - start)
                start = None
        if start is not None:
            longest = max(longest, self.t[-1] - start)
        return longest


def pulse_torque(pset: ParameterSet) -> float:
    """τ_p = 0.1·``safety.torque_limit``, N·m."""
    return TORQUE_FRACTION * pset.safety.torque_limit


def guard(pset: ParameterSet) -> float:
    """ω_g = min(:data:`GUARD`, ``safety.velocity_limit``/2), rad/s."""
    return min(GUARD, 0.5 * pset.safety.velocity_limit)


def direction(pset: ParameterSet) -> Play:
    """The direction step's doublets (module docstring)."""
    tp = pulse_torque(pset)
    rows: list[tuple[float, float]] = [(0.0, 0.0)]
    windows = [Window("rest", 0.05, 0.3, 0.0)]
    t = 0.3
    for name, sign, pause in (("plus", 1.0, 0.5), ("minus", -1.0, 0.5)):
        rows += [(t, 0.0), (t + EDGE, sign * tp), (t + PULSE, sign * tp)]
        windows.append(Window(name, t, t + PULSE + EDGE, sign * tp))
        rows += [(t + PULSE + 2 * EDGE, -sign * tp), (t + 2 * PULSE + EDGE, -sign * tp)]
        rows.append((t + 2 * PULSE + 2 * EDGE, 0.0))
        windows.append(Window(f"after-{name}", t + 2 * PULSE + 0.2, t + 2 * PULSE + pause, 0.0))
        t += 2 * PULSE + pause
    rows.append((t, 0.0))
    return Play(
        "direction",
        "off",
        tuple(r[0] for r in rows),
        tuple(r[1] for r in rows),
        tuple(windows),
        guard(pset),
    )


def transducer(pset: ParameterSet) -> Play:
    """The held-knob step's plateaus (module docstring)."""
    tp = pulse_torque(pset)
    ramp, hold, pause = 0.1, 0.3, 0.2
    rows: list[tuple[float, float]] = [(0.0, 0.0)]
    windows = [Window("zero", 0.1, 0.3, 0.0)]
    t = 0.3
    for name, sign in (("plus", 1.0), ("minus", -1.0)):
        rows += [(t, 0.0), (t + ramp, sign * tp), (t + ramp + hold, sign * tp), (t + 2 * ramp + hold, 0.0)]
        windows.append(Window(name, t + ramp + hold / 2, t + ramp + hold, sign * tp))
        t += 2 * ramp + hold + pause
    rows.append((t, 0.0))
    return Play(
        "transducer",
        "on",
        tuple(r[0] for r in rows),
        tuple(r[1] for r in rows),
        tuple(windows),
        guard(pset),
    )


def drill(pset: ParameterSet) -> Play:
    """The device-watchdog drill's table (hand off the knob): zero torque throughout (the
    amplifier enabled at 0 V). While the target withholds its commands the device holds the
    last one it got, so the drill plays nothing that could move the knob meanwhile; what it
    measures is the device's own zeroing (reference to 0 V, enable off) on its clock."""
    return Play("drill", "off", (0.0, DRILL_TABLE), (0.0, 0.0), (), guard(pset))


def step_set(active: ParameterSet, play: Play) -> ParameterSet:
    """The active set playing ``play`` (:func:`hapticbox.host.excitation.table_set`: the
    passivity controller off, the host watchdog on, on the simulator the simulated hand where
    the step wants it: ``off`` the knob, or holding it)."""
    return table_set(active, play.t, play.torque, play.velocity_guard, hand=play.hand)
