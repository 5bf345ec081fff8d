"""The operator cases of a Z-width sweep: who holds the knob, and how it is excited.

Each case is a hand (inertia J_h, grasp damping B_g, grasp stiffness K_g, see
:mod:`hapticbox.target.device.operator`) and a set of **excitations**, each a
piecewise-linear script of the intended angle θ_i
(:class:`~hapticbox.target.batch.script.PiecewiseScript`). A cell is stable only
if it is stable under every excitation of its case (the Z-width criterion takes
the worst, :mod:`hapticbox.host.zwidth.criterion`).

=========  ===================================================================
firm       the calibrated hand (:data:`HAND_INERTIA`, :data:`GRASP_DAMPING`,
           :data:`GRASP_STIFFNESS`: 4e-4 kg·m², 0.04 N·m·s/rad, 0.5 N·m/rad,
           see :mod:`hapticbox.host.zwidth.calibration`), holding the knob.
light      a light grasp: J_h/2, B_g/2, K_g/2, the same excitations.
released   the calibrated hand excites the knob and lets go: the knob is
           then free, the worst case for stability.
=========  ===================================================================

Excitations (:func:`excitations`; the hand's torque on a knob held still by a
stiff environment is τ_h ≈ K_g·Δθ_i + B_g·ω_i, so with the firm hand):

* held cases (firm, light), the hand keeps holding after it:

  - ``flick``: θ_i moves 0.2 rad in 50 ms at 0.10 s (4 rad/s; τ_h ≈ 0.26 N·m firm),
    the one excitation of the sweeps before issue 15 (:meth:`OperatorCase.script`);
  - ``push``: 0.5 rad in 100 ms at 0.10 s (τ_h ≈ 0.45 N·m firm);
  - ``hard-push``: 1.1 rad in 100 ms at 0.10 s (τ_h ≈ 0.99 N·m firm: a realistic
    hand push through the grasp);

* released:

  - ``flick``: the 0.2 rad flick in 50 ms at 0.10 s, let go at its end (0.15 s);
  - ``hard-flick``: 1.1 rad in 100 ms from 0.05 s, let go at its end (0.15 s;
    τ_h ≈ 1 N·m, the knob leaves at up to ≈ 11 rad/s);
  - ``deflect``: the hand turns the knob 2 rad over 0.3 s from 0.10 s (against a
    stiff spring a τ_h ≈ K_g·2 rad = 1 N·m push), holds it still until 0.50 s and
    lets go there: the release from a deflection, the spring's stored energy let out.

Each excitation is over at its :attr:`Excitation.end` (the script's last
change); the criterion judges what follows.

The calibrated hand is not (yet) the simulator's default operator
(``common/constants.py`` still has the assumed 2e-4 kg·m², 0.02 N·m·s/rad,
1.5 N·m/rad, which other tests rely on): the cases pass it explicitly.
"""

from __future__ import annotations

from dataclasses import dataclass

from hapticbox.common.errors import ParameterError
from hapticbox.target.batch.script import PiecewiseScript

#: the flick: start, end (s) and size (rad)
FLICK_START = 0.10
EXCITATION_END = 0.15
FLICK_ANGLE = 0.2
#: the hand calibrated once against the thesis (host/zwidth/calibration.py)
HAND_INERTIA = 4e-4  # kg·m²
GRASP_DAMPING = 0.04  # N·m·s/rad
GRASP_STIFFNESS = 0.5  # N·m/rad
#: the script's last breakpoint (held after it)
SCRIPT_END = 1000.0
#: the pushes: size (rad) and duration (s) from FLICK_START, the hand holding on
PUSH_ANGLE, PUSH_TIME = 0.5, 0.10
HARD_PUSH_ANGLE = 1.1
#: released: the hard flick starts here (s) and ends, as the flick, at EXCITATION_END
HARD_FLICK_START = 0.05
#: released: the deflection (rad), its ramp [FLICK_START, DEFLECT_END) and the release (s)
DEFLECT_ANGLE, DEFLECT_END, DEFLECT_RELEASE = 2.0, 0.40, 0.50


@dataclass(frozen=True)
class Excitation:
    """One excitation: a script of the intended angle and the time it is over, s."""

    name: str
    description: str
    rows: tuple[tuple[float, float, bool], ...]
    end: float

    def script(self) -> PiecewiseScript:
        return PiecewiseScript(list(self.rows))

    def release(self) -> float | None:
        """When the hand lets go (s), or None if it never does: excitations with the same release
        share one batch (the batch plant runs one grasp schedule)."""
        for t, _, g in self.rows:
            if not g:
                return t
        return None


def _ramp(name: str, what: str, start: float, end: float, angle: float, hold: bool) -> Excitation:
    return Excitation(
        name,
        what,
        ((0.0, 0.0, True), (start, 0.0, True), (end, angle, hold), (SCRIPT_END, angle, hold)),
        end,
    )


@dataclass(frozen=True)
class OperatorCase:
    name: str
    description: str
    hand_inertia: float  # kg·m²
    grasp_damping: float  # N·m·s/rad
    grasp_stiffness: float  # N·m/rad
    release: bool

    def script(self) -> PiecewiseScript:
        """The ``flick`` excitation's script (the one excitation before issue 15; the safety, control
        and batch tests run it)."""
        hold = not self.release
        return PiecewiseScript(
            [
                (0.0, 0.0, True),
                (FLICK_START, 0.0, True),
                (EXCITATION_END, FLICK_ANGLE, hold),
                (SCRIPT_END, FLICK_ANGLE, hold),
            ]
        )

    def excitations(self) -> tuple[Excitation, ...]:
        """The case's excitations (module doc); the limit is the worst over them."""
        if self.release:
            return (
                _ramp("flick", "0.2 rad in 50 ms at 0.10 s, let go at 0.15 s", FLICK_START,
                      EXCITATION_END, FLICK_ANGLE, False),
                _ramp("hard-flick", "1.1 rad in 100 ms at 0.05 s, let go at 0.15 s", HARD_FLICK_START,
                      EXCITATION_END, HARD_PUSH_ANGLE, False),
                Excitation(
                    "deflect",
                    "2 rad over 0.3 s at 0.10 s, held still, let go at 0.50 s",
                    (
                        (0.0, 0.0, True),
                        (FLICK_START, 0.0, True),
                        (DEFLECT_END, DEFLECT_ANGLE, True),
                        (DEFLECT_RELEASE, DEFLECT_ANGLE, False),
                        (SCRIPT_END, DEFLECT_ANGLE, False),
                    ),
                    DEFLECT_RELEASE,
                ),
            )  # fmt: skip
        end = FLICK_START + PUSH_TIME
        return (
            _ramp(
                "flick", "0.2 rad in 50 ms at 0.10 s, held", FLICK_START, EXCITATION_END, FLICK_ANGLE, True
            ),
            _ramp("push", "0.5 rad in 100 ms at 0.10 s, held", FLICK_START, end, PUSH_ANGLE, True),
            _ramp("hard-push", "1.1 rad in 100 ms at 0.10 s, held", FLICK_START, end, HARD_PUSH_ANGLE, True),
        )

    def excitation(self, name: str) -> Excitation:
        """One excitation by name; ParameterError naming ``--excitation`` for another."""
        for e in self.excitations():
            if e.name == name:
                return e
        names = ", ".join(e.name for e in self.excitations())
        raise ParameterError(
            [
                (
                    "--excitation",
                    f"{name!r} is not an excitation of case {self.name!r}: must be all or one of {names}",
                )
            ]
        )

    def settings(self) -> dict[str, float]:
        """The hand as ``sim.operator.*`` parameter overrides."""
        return {
            "sim.operator.hand_inertia": self.hand_inertia,
            "sim.operator.grasp_damping": self.grasp_damping,
            "sim.operator.grasp_stiffness": self.grasp_stiffness,
        }


def cases() -> dict[str, OperatorCase]:
    J, B, K = HAND_INERTIA, GRASP_DAMPING, GRASP_STIFFNESS
    held = (
        "excited by a flick (0.2 rad in 50 ms), a push (0.5 rad in 100 ms) and a hard push "
        "(1.1 rad in 100 ms), held"
    )
    return {
        "firm": OperatorCase(
            "firm",
            f"calibrated hand (J_h={J:g}, B_g={B:g}, K_g={K:g}) holding; {held}",
            J,
            B,
            K,
            False,
        ),
        "light": OperatorCase(
            "light",
            f"light grasp (J_h={J / 2:g}, B_g={B / 2:g}, K_g={K / 2:g}); {held}",
            J / 2,
            B / 2,
            K / 2,
            False,
        ),
        "released": OperatorCase(
            "released",
            "calibrated hand lets go after a flick (0.2 rad in 50 ms), a hard flick (1.1 rad in 100 ms) "
            "or a 2 rad deflection held still: knob free",
            J,
            B,
            K,
            True,
        ),
    }


def get(name: str) -> OperatorCase:
    all_ = cases()
    if name not in all_:
        raise ParameterError([("--operator", f"{name!r} is not a case: must be one of {', '.join(all_)}")])
    return all_[name]
