"""Why the thesis-style admittance fails on a released knob: one plant property at a time.

Admittance (PD K_p = 20 N·m/rad, K_d = 0.2 N·m·s/rad unless the variant says otherwise),
the estimator given (default kf_ca_thesis), no passivity controller, default rigid plant,
seed 0, 1 kHz, 2 s per cell, the Z-width criterion and excitations of the tree
(host/zwidth/criterion.py, cases.py), operator case given (default released). Each variant
changes one thing (``--set`` overrides of the set); b_max, I_max and k_max are swept alone
(host/zwidth/limits.py).

    .venv/bin/python benchmarks/zwidth/admittance_released.py [--case CASE] [--estimator NAME] [VARIANT ...]
"""

from __future__ import annotations

import sys
import time

from hapticbox.host.zwidth import limits, sweep

#: variant → the overrides it applies
VARIANTS: dict[str, dict[str, float | int | bool | str]] = {
    "as built": {},
    "no transducer noise": {"sim.plant.transducer_noise": 0.0},
    "knob front inertia ~0 (moved behind the transducer)": {
        "sim.plant.knob_inertia": 1e-7,
        "sim.plant.sprocket_inertia": 1.5e-4 - 1e-7,
    },
    "no current lag": {"sim.plant.current_lag": 0.0},
    "no Coulomb friction": {"sim.plant.motor_friction": 0.0, "sim.plant.chain_friction": 0.0},
    "PD K_d 0.5": {"controller.position_kd": 0.5},
    "PD K_d 0.05": {"controller.position_kd": 0.05},
    "PD K_p 5": {"controller.position_kp": 5.0},
    "PD K_p 60": {"controller.position_kp": 60.0},
    "dead band 0.01 N·m": {"controller.admittance_deadband": 0.01},
    "dead band 0.02 N·m": {"controller.admittance_deadband": 0.02},
    "dead band 0.05 N·m": {"controller.admittance_deadband": 0.05},
}


def main(argv: list[str]) -> int:
    case, est = "released", "kf_ca_thesis"
    names: list[str] = []
    it = iter(argv)
    for a in it:
        if a == "--case":
            case = next(it)
        elif a == "--estimator":
            est = next(it)
        else:
            names.append(a)
    print(f"admittance, {est}, case {case}: variant | b_max | I_max | k_max")
    for name in names or list(VARIANTS):
        over = {**VARIANTS[name], "safety.watchdog": False}
        cfg = sweep.Config(mode="admittance", estimator=est, case=case, overrides=over)
        t0 = time.perf_counter()
        L = limits.limits(cfg)
        print(
            f"{name} | {L.b_max:g} | {L.I_max:g} | {L.k_max:g} ({time.perf_counter() - t0:.1f} s)", flush=True
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
