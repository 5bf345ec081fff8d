"""The simulated operator: a hand gripping the knob (simulation only).

The hand is modelled as in ``shared/haptic-box.md``: while it grasps, its
inertia J_h moves with the knob, and a grasp spring K_g and damper B_g tie
the knob to the intended angle θ_i(t) the script follows::

    τ_hand = K_g·(θ_i − θ_knob) + B_g·(ω_i − ω_knob)        [N·m]

Released, the hand is gone: no inertia, no torque (the worst case for
stability). A script gives ``(θ_i [rad], ω_i [rad/s], grasped)`` at time t.

Scripts (angles multiplied by ``scale``):

=============  =================================================================
hold           grasped at θ_i = 0
release        never grasped: the knob is free
slow-sweep     θ_i = A(1 − cos 2πft), A = 0.15 rad, f = 0.2 Hz (peak 0.19 rad/s)
fast-sweep     θ_i = A(1 − cos 2πft), A = 1.0 rad, f = 1.5 Hz (peak 9.4 rad/s)
low-velocity   sine of peak velocity 0.3 rad/s at 0.1 Hz, eased in over 0.5 s
high-velocity  sine of peak velocity 8 rad/s at 1 Hz, eased in over 0.5 s
flick-release  hold 0.5 s, ease to −0.3 rad by 1.0 s, flick towards +0.5 rad in
               0.12 s and let go at its middle (≈ 10 rad/s); the knob coasts
demo           5 s cycles for ``hbox demo``: grasp at rest, turn to +0.6 rad, turn
               back to −0.4 rad, flick towards +0.6 rad and let go at the flick's
               middle (≈ 7.9 rad/s), leave the knob free for 2.6 s, grasp again
regions        the estimator bench's profile, in 10 s cycles: 1 s standstill,
               4 s out and back at low velocity (peak 0.2 rad/s, 0.25 rad),
               1 s standstill, 3 s at high
               velocity (peak 8 rad/s), 1 s standstill
csv            a user table, ``sim.operator.rows``: t (s), theta (rad) and optionally
               grasped, interpolated linearly; held at its last row
=============  =================================================================

The scripts are one name-keyed table, :data:`SCRIPTS` (name, one line, how it is
built); ``sim.operator.script`` is validated against its names
(:data:`hapticbox.common.params.OPERATOR_SCRIPTS` is a view of them, read lazily:
``common`` does not import ``hapticbox.target`` at import), and ``hbox trace
--profile`` and ``hbox bench --profile`` offer them.

A third-party package adds a script without touching hapticbox, through the
entry-point group ``hapticbox.operators``: the entry point's name is the
script's name and its object a :class:`Script` whose ``build(rows)`` returns
θ_i(t) as a function ``t [s] -> (θ_i [rad], ω_i [rad/s], grasped)`` (``rows``:
the set's ``sim.operator.rows``, for scripts that read a table)::

    [project.entry-points."hapticbox.operators"]
    wobble = "mypackage.operators:WOBBLE"

An entry point that cannot be imported, is no Script, or whose name is taken is
listed by :func:`broken` with why and never used (the loading is
:class:`hapticbox.common.plugins.Plugins`, shared by every extensible table).

The ``csv`` script opens no file: the table is in the set
(:class:`~hapticbox.common.params.OperatorRows`, at most
:data:`~hapticbox.common.params.MAX_OPERATOR_ROWS` rows). A CSV file the user
names (``sim.operator.csv``) is read into those rows when the set is loaded,
on the user's machine or from inside the target's ``--data-dir``
(:mod:`hapticbox.common.params`); the loop process, which builds this
script, never sees a path.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

from hapticbox.common.errors import ParameterError
from hapticbox.common.params import MAX_OPERATOR_ROWS, OperatorRows
from hapticbox.common.plugins import Broken, Plugins, instances
from hapticbox.common.settings import Rule

TWO_PI = 2.0 * math.pi

Intent = tuple[float, float, bool]


def _sweep(A: float, f: float) -> Callable[[float], Intent]:
    w = TWO_PI * f

    def at(t: float) -> Intent:
        return A * (1.0 - math.cos(w * t)), A * w * math.sin(w * t), True

    return at


def _eased_sine(v_peak: float, f: float, ease: float = 0.5) -> Callable[[float], Intent]:
    w = TWO_PI * f
    A = v_peak / w

    def at(t: float) -> Intent:
        if t < ease:  # smoothstep envelope e(s) = 3s² − 2s³
            s = t / ease
            e, de = s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s) / ease
        else:
            e, de = 1.0, 0.0
        return A * e * math.sin(w * t), A * (de * math.sin(w * t) + e * w * math.cos(w * t)), True

    return at


def _windowed(A: float, f: float, D: float, tau: float) -> tuple[float, float]:
    """θ = A·sin²(πτ/D)·sin(2πfτ) on [0, D]: starts and ends at rest."""
    e = math.sin(math.pi * tau / D) ** 2
    de = math.pi / D * math.sin(TWO_PI * tau / D)
    w = TWO_PI * f
    return A * e * math.sin(w * tau), A * (de * math.sin(w * tau) + e * w * math.cos(w * tau))


def _regions(t: float) -> Intent:
    tau = t % 10.0
    if 1.0 <= tau < 5.0:  # out and back, θ = (A/2)(1 − cos 2πτ/D): peak A·π/D = 0.2 rad/s
        w = TWO_PI / 4.0
        A = 0.2 * 4.0 / math.pi
        return 0.5 * A * (1.0 - math.cos(w * (tau - 1.0))), 0.5 * A * w * math.sin(w * (tau - 1.0)), True
    if 6.0 <= tau < 9.0:
        th, om = _windowed(8.0 / (TWO_PI * 1.0), 1.0, 3.0, tau - 6.0)
        return th, om, True
    return 0.0, 0.0, True


def _cos_move(t: float, t0: float, t1: float, a: float, b: float) -> tuple[float, float]:
    s = (t - t0) / (t1 - t0)
    return a + (b - a) * 0.5 * (1.0 - math.cos(math.pi * s)), (b - a) * 0.5 * math.pi / (t1 - t0) * math.sin(
        math.pi * s
    )


def _flick(t: float) -> Intent:
    if t < 0.5:
        return 0.0, 0.0, True
    if t < 1.0:
        th, om = _cos_move(t, 0.5, 1.0, 0.0, -0.3)
        return th, om, True
    if t < 1.06:
        th, om = _cos_move(t, 1.0, 1.12, -0.3, 0.5)
        return th, om, True
    return 0.5, 0.0, False


def _demo(t: float) -> Intent:
    tau = t % 5.0
    if tau < 0.5:
        return 0.0, 0.0, True
    if tau < 1.5:
        th, om = _cos_move(tau, 0.5, 1.5, 0.0, 0.6)
        return th, om, True
    if tau < 2.3:
        th, om = _cos_move(tau, 1.5, 2.3, 0.6, -0.4)
        return th, om, True
    if tau < 2.4:
        th, om = _cos_move(tau, 2.3, 2.5, -0.4, 0.6)
        return th, om, True
    return 0.0, 0.0, False


class _TableScript:
    """``sim.operator.rows``, interpolated (checked again here: a script can be built by hand)."""

    def __init__(self, rows: OperatorRows | None) -> None:
        field = "sim.operator.rows"
        if rows is None or not rows.t:
            raise ParameterError([(field, "script = 'csv' needs rows: t = [...], theta = [...]")])
        n = len(rows.t)
        if n > MAX_OPERATOR_ROWS:
            raise ParameterError([(field, f"{n} rows: at most {MAX_OPERATOR_ROWS}")])
        if len(rows.theta) != n or (rows.grasped and len(rows.grasped) != n):
            raise ParameterError([(field, "t, theta and grasped (when given) need one value per row")])
        self.t = [float(x) for x in rows.t]
        self.theta = [float(x) for x in rows.theta]
        self.grasped = [bool(g) for g in rows.grasped] if rows.grasped else [True] * n
        if any(b <= a for a, b in zip(self.t, self.t[1:], strict=False)) or not all(
            math.isfinite(x) for x in self.t + self.theta
        ):
            raise ParameterError([(field, "t must increase, values finite")])

    def __call__(self, t: float) -> Intent:
        i = bisect.bisect_right(self.t, t) - 1
        if i < 0:
            return self.theta[0], 0.0, self.grasped[0]
        if i >= len(self.t) - 1:
            return self.theta[-1], 0.0, self.grasped[-1]
        slope = (self.theta[i + 1] - self.theta[i]) / (self.t[i + 1] - self.t[i])
        return self.theta[i] + slope * (t - self.t[i]), slope, self.grasped[i]


@dataclass(frozen=True)
class Script:
    """One operator script, as :data:`SCRIPTS` lists it: ``build(rows)`` gives θ_i(t)."""

    name: str
    description: str
    build: Callable[[OperatorRows | None], Callable[[float], Intent]]


def _fixed(fn: Callable[[float], Intent]) -> Callable[[OperatorRows | None], Callable[[float], Intent]]:
    return lambda _rows: fn


#: the entry-point group third-party scripts register under
ENTRY_POINT_GROUP: Final = "hapticbox.operators"


#: every script by name: the one table (order: as listed by ``hbox trace --help``; the
#: built-ins, then the entry points of :data:`ENTRY_POINT_GROUP`)
SCRIPTS: Final = Plugins[Script](ENTRY_POINT_GROUP, instances(Script, "operator Script"))
for _s in (
    Script("hold", "grasped at θ_i = 0", _fixed(lambda t: (0.0, 0.0, True))),
    Script("slow-sweep", "θ_i = A(1 − cos 2πft), A = 0.15 rad, f = 0.2 Hz", _fixed(_sweep(0.15, 0.2))),
    Script("fast-sweep", "θ_i = A(1 − cos 2πft), A = 1.0 rad, f = 1.5 Hz", _fixed(_sweep(1.0, 1.5))),
    Script("flick-release", "hold, ease back, flick and let go at ≈ 10 rad/s", _fixed(_flick)),
    Script("release", "never grasped: the knob is free", _fixed(lambda t: (0.0, 0.0, False))),
    Script("low-velocity", "sine of peak 0.3 rad/s at 0.1 Hz, eased in", _fixed(_eased_sine(0.3, 0.1))),
    Script("high-velocity", "sine of peak 8 rad/s at 1 Hz, eased in", _fixed(_eased_sine(8.0, 1.0))),
    Script("regions", "the estimator bench's profile: standstill, low and high velocity", _fixed(_regions)),
    Script("demo", "hbox demo's 5 s cycles: turn, flick, let go, grasp again", _fixed(_demo)),
    Script("csv", "a user table, sim.operator.rows (t, theta, grasped)", _TableScript),
):
    SCRIPTS.add(_s.name, _s)


def script_names() -> tuple[str, ...]:
    """The scripts' names, in table order (the built-ins, then the plug-ins)."""
    return SCRIPTS.names()


def broken() -> list[Broken]:
    """Entry points of :data:`ENTRY_POINT_GROUP` that are not used, with why."""
    return SCRIPTS.broken()


class OperatorScript:
    """θ_i(t), ω_i(t) and grasp state of a named script, scaled by ``scale``."""

    def __init__(self, name: str, scale: float = 1.0, rows: OperatorRows | None = None) -> None:
        script = SCRIPTS.find(name)
        if script is None:
            rule = Rule("str", choices=script_names())
            why = rule.message(name, "is not allowed") + SCRIPTS.unknown_suffix(name)
            raise ParameterError([("sim.operator.script", why)])
        self._fn: Callable[[float], Intent] = script.build(rows)
        self.name = name
        self.scale = scale

    def __call__(self, t: float) -> Intent:
        th, om, g = self._fn(t)
        s = self.scale
        return th * s, om * s, g
