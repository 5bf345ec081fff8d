"""Torque-step tracking with force feedback (thesis sec. 6.3, fig. 6.11: ≈ 20 ms delay).

Experiment: impedance with force feedback (K_p as given), the knob held
firmly (J_h = 4e-4 kg·m², B_g = 0.5 N·m·s/rad, K_g = 20 N·m/rad, intended
angle held at 0), environment a spring k = 4 N·m/rad whose rest angle steps
from 0 to −0.25 rad at t = 0.5 s: τ_ref steps by about +1 N·m. The delay is
the time from the step until the torque the knob puts into the shaft (the
true transducer torque, what the hand feels) first reaches 50 % of its change
(mean over [0.9 s, 1.0 s) minus mean over [0.4 s, 0.5 s)). The transducer
filter's Q is the thesis' 0.0005 (R = 0.1) unless ``q`` is given, and
``open_loop`` runs open-loop impedance (no transducer in the loop) for
comparison. Default rigid plant, seed 0, batch loop (one point).

Run ``python -m hapticbox.host.zwidth.torque_step``.
"""

from __future__ import annotations

import sys

import numpy as np
from hapticbox.common import constants as C
from hapticbox.host.zwidth.sweep import Config
from hapticbox.target.batch.estimators import BatchTransducerFilter
from hapticbox.target.batch.loop import BatchLoop
from hapticbox.target.batch.script import PiecewiseScript

STEP_AT = 0.5
REST = -0.25
K = 4.0


def step_delay(
    kp: float = -0.2, q: float = C.TRANSDUCER_KF_Q, estimator: str = "kf_ca_thesis", open_loop: bool = False
) -> float:
    """The 50 % delay of the shaft torque after a τ_ref step, s."""
    cfg = Config(
        mode="impedance" if open_loop else "impedance-ff", estimator=estimator, kp_force=kp, seconds=1.0
    )
    pset = cfg.pset().with_values({"environment.stiffness": K})
    loop = BatchLoop(
        pset,
        1,
        hand_inertia=4e-4,
        grasp_damping=0.5,
        grasp_stiffness=20.0,
        script=PiecewiseScript([(0.0, 0.0, True), (1000.0, 0.0, True)]),
        record=("t", "tau_transducer", "tau_ref"),
    )
    loop.tfilter = BatchTransducerFilter(1, q=q)

    def on_tick(lp: BatchLoop) -> None:
        if abs(lp.plant.t - STEP_AT) < 1e-9:
            lp.rest = REST

    loop.run(1000, on_tick)
    tr = loop.traces()
    t, tau = tr["t"][:, 0], tr["tau_transducer"][:, 0]
    before = tau[(t >= 0.4) & (t < STEP_AT)].mean()
    after = tau[(t >= 0.9) & (t < 1.0)].mean()
    half = before + 0.5 * (after - before)
    idx = np.flatnonzero((t > STEP_AT + 1e-9) & ((tau - half) * np.sign(after - before) >= 0))
    return float(t[idx[0]] - STEP_AT) if idx.size else float("inf")


def main() -> int:
    print("configuration: 50 % delay of the shaft torque after a ~1 N·m tau_ref step")
    for label, kw in (
        ("impedance-ff K_p=-0.2, transducer KF Q=0.0005 (thesis)", {}),
        ("impedance-ff K_p=-0.2, transducer KF Q=0.05", {"q": 0.05}),
        ("impedance-ff K_p=-0.2, transducer KF Q=1 (almost unfiltered)", {"q": 1.0}),
        ("impedance-ff K_p=+0.5, transducer KF Q=0.0005", {"kp": 0.5}),
        ("open-loop impedance (transducer unused)", {"open_loop": True}),
    ):
        print(f"{label}: {1e3 * step_delay(**kw):.1f} ms", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
