"""How the Z-width limits of the thesis configuration depend on the length of a cell's run.

Open-loop impedance, kf_ca_thesis (thesis Q, R), no passivity controller, operator
case `firm`, default rigid plant, seed 0; b_max, I_max, k_max (each swept alone,
host/zwidth/limits.py) for runs of 2 (the table's), 2.5, 3 and 4 s. Near the damping
limit the knob rings in a slowly decaying oscillation, and the criterion's 0.05 rad/s
floor on the last 0.5 s decides the verdict, so b_max moves with the run length.

    .venv/bin/python benchmarks/zwidth/run_length.py
"""

from __future__ import annotations

import time

from hapticbox.host.zwidth import limits, sweep, table

for seconds in (2.0, 2.5, 3.0, 4.0):
    est, settings = table.THESIS_ESTIMATOR
    cfg = sweep.Config(
        mode="impedance",
        estimator=est,
        settings=dict(settings),
        kp_force=None,
        passivity=False,
        passivity_port="motor",
        case="firm",
        seconds=seconds,
    )
    t0 = time.perf_counter()
    lim = limits.limits(cfg)
    print(
        f"{seconds:g} s runs: b_max {lim.b_max:g} N·m·s/rad, I_max {lim.I_max:g} N·m·s²/rad, "
        f"k_max {lim.k_max:g} N·m/rad ({time.perf_counter() - t0:.1f} s)",
        flush=True,
    )
