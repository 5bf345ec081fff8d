"""A recorded experiment on the in-process Rig: render a disk, stiffen it live, record, plot.

Plant: the simulated Haptic Box (rigid plant, loop in its own process, real-time clock, 1 kHz);
operator: the ``demo`` script (grasp, turn to +0.6 rad, back to −0.4 rad, flick, let go,
in 5 s cycles), restarted at START; settings: the thesis disk set (open-loop impedance,
I = 0.001 N·m·s²/rad, b = 0.05 N·m·s/rad, k = 2 N·m/rad, estimator kf_ca, torque limit
2.5 N·m). Half-way through, a live set raises k to 5 N·m/rad; the figures mark it.

    python examples/recorded_experiment.py --seconds 4 -o experiment
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from hapticbox.common.params import ParameterSet
from hapticbox.host.plots import plot_recording
from hapticbox.host.rig import Rig

SET = Path(__file__).resolve().parents[1] / "deploy" / "params" / "thesis-disk-impedance.toml"

if __name__ == "__main__":  # the Rig's loop process is spawned: this guard is required
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="recording length, s (default 4)")
    ap.add_argument("-o", "--output", default="experiment", metavar="DIR")
    args = ap.parse_args()
    pset = ParameterSet.load(SET).with_values({"sim.operator.script": "demo"})
    with Rig(pset, device_id="experiment") as rig:
        rec = rig.run([(args.seconds / 2, {"environment.stiffness": 5.0})], seconds=args.seconds)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    path = rec.save(out / "experiment.h5")
    figures = plot_recording(path, out)
    (t_set, rev), running = rec.revisions()[-1], rec.safety_state == 1
    before, after = running & (rec.time < t_set), running & (rec.time >= t_set)
    for name, m in (("k = 2", before), ("k = 5", after)):
        rms = np.sqrt(np.mean(rec.tau_ref[m] ** 2))
        print(
            f"{name} N·m/rad: {int(m.sum())} ticks, |θ| max {np.abs(rec.position[m]).max():.3f} "
            f"{rec.units['position']}, rms τ_ref {rms:.3f} {rec.units['tau_ref']}"
        )
    print(f"revision {rev} in force from {t_set:.3f} s; {rec.n} samples, {rec.lost} lost; wrote {path}")
    print("figures: " + ", ".join(str(f) for f in figures))
