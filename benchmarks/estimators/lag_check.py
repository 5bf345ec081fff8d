"""Is the bench's low-velocity lag a property of the estimator or of its noise?

The lag is the shift that best aligns estimate and truth (least squares). At low
velocity the truth changes slowly, so for a noisy estimate the error curve over the
shifts is flat and noise can place its minimum anywhere. Smoothing estimate and truth
with the same centred moving average leaves a real delay in place and removes most
of the noise: a lag that moves under it is not to be trusted.

Rigid plant, `regions` operator, seed 0, 20 s (the bench's first case).

    .venv/bin/python benchmarks/estimators/lag_check.py
"""

from __future__ import annotations

import numpy as np
from hapticbox.host.bench.estimators import best_lag, classify, simulated_case
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.replay import replay, spec_of


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    return np.convolve(np.nan_to_num(x), np.ones(n) / n, mode="same")


case = simulated_case("regions", 20.0, 0)
tr = case.trace
assert tr.omega_true is not None
w = tr.omega_true
for region, code in (("low", 1), ("high", 2)):
    m = classify(tr.t, w, case.layout) == code
    for name in registry.names():
        est = registry.make(name, spec_of(tr))
        if est.needs_edges and not tr.has_edges:
            continue
        v = replay(est, tr).velocity
        lags = [best_lag(v, w, m, tr.period)] + [
            best_lag(smooth(v, n), smooth(w, n), m, tr.period) for n in (5, 11, 21)
        ]
        spread = 1e3 * (max(lags) - min(lags))
        print(
            f"{region:4s} {name:15s} velocity lag {1e3 * lags[0]:7.2f} ms; smoothed 5/11/21: "
            + " ".join(f"{1e3 * x:7.2f}" for x in lags[1:])
            + f"  (spread {spread:.2f} ms)"
        )
