"""Compare motion estimators on one simulated trace: velocity error per region, against KF-CA.

Plant: the simulated Haptic Box (rigid plant, the default set's figures); operator: the
``regions`` profile (1 s still, 4 s low velocity ≤ 0.2 rad/s, 1 s still, 3 s high velocity
≤ 8 rad/s, in 10 s cycles), seed 1, 1 kHz; each estimator with its registry defaults, on
the trace with its edge time stamps. The reference is ``kf_ca_thesis`` (always run).

    python examples/estimator_comparison.py --seconds 8 -o estimator-comparison
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from hapticbox.host.bench import estimators as be

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="trace length, s (default 8)")
    ap.add_argument("--estimators", default="lpp,adaptive,edge_fit,kf_cv_thesis", help="comma-separated")
    ap.add_argument("-o", "--output", default="estimator-comparison", metavar="DIR")
    args = ap.parse_args()
    case = be.simulated_case("regions", args.seconds, seed=1)
    bench = be.run_bench([case], args.estimators.split(","), repeats=1)
    ref = bench.get(case.name, be.REFERENCE, "edges")  # run_bench always runs the reference
    if ref is None or not ref.metrics:
        raise SystemExit(f"no metrics for the reference {be.REFERENCE}: {ref.status if ref else 'not run'}")
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    print(f"{case.settings}\n{'estimator':14} {'low rad/s':>10} {'×ref':>6} {'high rad/s':>10} {'×ref':>6}")
    for r in bench.results:
        if r.input != "edges" or not r.metrics:
            continue
        low, high = r.metrics["low.vel_rms"], r.metrics["high.vel_rms"]
        x_low, x_high = low / ref.metrics["low.vel_rms"], high / ref.metrics["high.vel_rms"]
        rows.append([r.estimator, low, x_low, high, x_high, r.metrics["low.vel_lag_ms"]])
        print(f"{r.estimator:14} {low:10.4f} {x_low:6.2f} {high:10.4f} {x_high:6.2f}")
    with open(out / "velocity-rms.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(
            ["estimator", "low_vel_rms_rad_s", "low_x_ref", "high_vel_rms_rad_s", "high_x_ref", "low_lag_ms"]
        )
        w.writerows(rows)
    print(f"wrote {out / 'velocity-rms.csv'}")
