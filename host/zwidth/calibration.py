"""The one-time calibration of the simulated operator's hand against the thesis (sec. 6.4.1).

The operator model has no measured data. Its hand (J_h, B_g, K_g, the
``firm`` case of :mod:`hapticbox.host.zwidth.cases`) was set **once** so
that the thesis configuration lands near the thesis' observed limits,
b ≈ 1.5 N·m·s/rad and I ≈ 0.0045 N·m·s²/rad, and is never tuned
afterwards to make other configurations look better. The plant is not tuned.

* configuration: open-loop impedance, ``kf_ca_thesis`` (thesis Q, R, n = 20),
  no passivity controller, the default rigid plant, the ``firm`` case's
  excitation (flick of 0.2 rad in 50 ms at 0.10 s, then hold), 2 s per cell,
  seed 0, criterion of :mod:`hapticbox.host.zwidth.criterion`;
* varied: the hand, on the grid J_h ∈ {5e-5, 1e-4, 2e-4, 4e-4, 8e-4} kg·m²,
  B_g ∈ {0.005, 0.01, 0.02, 0.04, 0.08} N·m·s/rad, K_g ∈ {0.5, 1.5, 5} N·m/rad
  (75 hands); per hand b_max on b ∈ 0:0.05:4 (I = k = 0) and I_max on
  I ∈ 0:0.00025:0.012 (b = k = 0), as :mod:`hapticbox.host.zwidth.limits`;
* chosen: the hand with the smallest max(|b_max/1.5 − 1|, |I_max/0.0045 − 1|).

Result (run ``python -m hapticbox.host.zwidth.calibration``; printed in full
in BENCHMARKS.md, "Stability (Z-width)"): J_h = 4e-4 kg·m², B_g = 0.04
N·m·s/rad, K_g = 0.5 N·m/rad gives b_max = 1.45, I_max = 0.00475
(the assumed default hand of ``common/constants.py``, 2e-4 / 0.02 / 1.5,
gives 1.15 and 0.00375). These are :data:`~hapticbox.host.zwidth.cases.HAND_INERTIA`,
:data:`~hapticbox.host.zwidth.cases.GRASP_DAMPING` and
:data:`~hapticbox.host.zwidth.cases.GRASP_STIFFNESS`; the simulator's default
operator is unchanged (other tests rely on its 1.5 N·m/rad grasp).
"""

from __future__ import annotations

import itertools
import sys

import numpy as np
from hapticbox.host.zwidth import limits, sweep

THESIS_B = 1.5
THESIS_I = 0.0045
HAND_INERTIAS = (5e-5, 1e-4, 2e-4, 4e-4, 8e-4)
GRASP_DAMPINGS = (0.005, 0.01, 0.02, 0.04, 0.08)
GRASP_STIFFNESSES = (0.5, 1.5, 5.0)


def score(b_max: float, I_max: float) -> float:
    return max(abs(b_max / THESIS_B - 1.0), abs(I_max / THESIS_I - 1.0))


def main() -> int:
    best: tuple[float, tuple[float, float, float], float, float] | None = None
    b_vals = limits.B_VALUES[limits.B_VALUES <= 4.0 + 1e-9]
    I_vals = limits.I_VALUES[limits.I_VALUES <= 0.012 + 1e-12]
    print("J_h [kg·m²]  B_g [N·m·s/rad]  K_g [N·m/rad]  b_max  I_max  score")
    for hand in itertools.product(HAND_INERTIAS, GRASP_DAMPINGS, GRASP_STIFFNESSES):
        cfg = sweep.Config(mode="impedance", estimator="kf_ca_thesis", case="firm", hand=hand)
        L = limits.limits(cfg, b_vals, I_vals, np.array([0.0]))
        s = score(L.b_max, L.I_max)
        print(f"{hand[0]:g}  {hand[1]:g}  {hand[2]:g}  {L.b_max:.2f}  {L.I_max:.5f}  {s:.3f}", flush=True)
        if best is None or s < best[0]:
            best = (s, hand, L.b_max, L.I_max)
    assert best is not None
    s, hand, b, I = best
    print(
        f"chosen: J_h={hand[0]:g} B_g={hand[1]:g} K_g={hand[2]:g}: b_max={b:.2f} I_max={I:.5f} score={s:.3f}"
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
