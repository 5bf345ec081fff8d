"""The operator cases of a Z-width sweep: who holds the knob, and how it is excited.

Each case is a hand (inertia J_h, grasp damping B_g, grasp stiffness K_g, see
:mod:`hapticbox.target.device.operator`) and a piecewise-linear script of the
intended angle θ_i (:class:`~hapticbox.target.batch.script.PiecewiseScript`):

=========  ===================================================================
firm       the calibrated hand (:data:`HAND_INERTIA`, :data:`GRASP_DAMPING`,
           :data:`GRASP_STIFFNESS`: 4e-4 kg·m², 0.04 N·m·s/rad, 0.5 N·m/rad,
           see :mod:`hapticbox.host.zwidth.calibration`), holding the knob;
           at 0.10 s the intended angle moves 0.2 rad in 50 ms
           (a flick at 4 rad/s, enough to break the 40 mN·m of friction in
           every case) and is held there. This is the case that
           represents the thesis' experiments (an experimenter holding the
           knob and nudging it), and the one the hand is calibrated on.
light      a light grasp: J_h/2, B_g/2, K_g/2, the same flick and hold.
released   the calibrated hand makes the same flick and lets go at its end
           (0.15 s, the knob moving at about 4 rad/s): the knob is then free,
           the worst case for stability.
=========  ===================================================================

The excitation ends at :data:`EXCITATION_END` (0.15 s) in every case.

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


@dataclass(frozen=True)
class OperatorCase:
    name: str
    description: str
    hand_inertia: float  # kg·m²
    grasp_damping: float  # N·m·s/rad
    grasp_stiffness: float  # N·m/rad
    release: bool

    def script(self) -> PiecewiseScript:
        hold = not self.release
        return PiecewiseScript(
            [
                (0.0, 0.0, True),
                (FLICK_START, 0.0, True),
                (EXCITATION_END, FLICK_ANGLE, hold),
                (SCRIPT_END, FLICK_ANGLE, hold),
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
    flick = (
        f"flick of {FLICK_ANGLE:g} rad in {1e3 * (EXCITATION_END - FLICK_START):g} ms at {FLICK_START:g} s"
    )
    return {
        "firm": OperatorCase(
            "firm",
            f"calibrated hand (J_h={J:g}, B_g={B:g}, K_g={K:g}) holding; {flick}, held",
            J,
            B,
            K,
            False,
        ),
        "light": OperatorCase(
            "light",
            f"light grasp (J_h={J / 2:g}, B_g={B / 2:g}, K_g={K / 2:g}); {flick}, held",
            J / 2,
            B / 2,
            K / 2,
            False,
        ),
        "released": OperatorCase(
            "released", f"calibrated hand makes the {flick} and lets go at its end: knob free", J, B, K, True
        ),
    }


def get(name: str) -> OperatorCase:
    all_ = cases()
    if name not in all_:
        raise ParameterError([("--operator", f"{name!r} is not a case: must be one of {', '.join(all_)}")])
    return all_[name]
