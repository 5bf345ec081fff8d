"""A small Z-width map: which (stiffness k, damping b) disks the impedance loop renders stably.

Plant: the simulated Haptic Box (rigid plant, batch loop, 1 kHz); operator: the ``firm`` hand
(J_h = 4e-4 kg·m², B_g = 0.04 N·m·s/rad, K_g = 0.5 N·m/rad) flicking the knob, then holding;
settings: open-loop impedance, estimator kf_ca_thesis, no passivity controller, torque limit
2.5 N·m, 2 s per cell, seed 0. A cell is stable when the criterion of hbox zwidth says so.

    python examples/zwidth_map.py --k 0:200:5 --b 0:2:5 -o zwidth-map
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
from hapticbox.host.zwidth import grid, sweep

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", default="0:200:5", help="stiffness START:STOP:COUNT, N·m/rad (default 0:200:5)")
    ap.add_argument("--b", default="0:2:5", help="damping START:STOP:COUNT, N·m·s/rad (default 0:2:5)")
    ap.add_argument("--seconds", type=float, default=2.0, help="run per cell, s (default 2)")
    ap.add_argument("-o", "--output", default="zwidth-map", metavar="DIR")
    args = ap.parse_args()
    g = grid.parse(f"k={args.k},b={args.b},I=0")
    cfg = sweep.Config(mode="impedance", estimator="kf_ca_thesis", case="firm", seconds=args.seconds)
    res = sweep.run(cfg, g.cells(), workers=1)
    k, b, stable = res.cells["k"], res.cells["b"], res.stable
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "zwidth.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["k_N_m_per_rad", "b_N_m_s_per_rad", "stable", "peak_velocity_rad_s"])
        for row in zip(k, b, stable, res.metrics.peak_velocity, strict=True):
            w.writerow([f"{row[0]:g}", f"{row[1]:g}", int(row[2]), f"{row[3]:.4g}"])
    ks = np.unique(k)
    print(f"{cfg.describe()}; # stable, . unstable\n  b \\ k " + " ".join(f"{x:5g}" for x in ks))
    for bv in np.unique(b):
        marks = " ".join(f"{'#' if stable[(b == bv) & (k == kv)][0] else '.':>5}" for kv in ks)
        print(f"{bv:7g} {marks}")
    print(f"{int(stable.sum())} of {stable.size} cells stable; wrote {out / 'zwidth.csv'}")
