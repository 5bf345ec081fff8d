"""The blind-interval floor: what no encoder-only estimator can avoid at stick-slip starts.

After the knob sticks (|ω_true| ≤ 1e-3 rad/s) and starts again, nothing reaches the
encoder until its first edge. This "oracle" estimate equals the truth everywhere except
in those blind intervals, where it is 0; its RMS error and lag (the bench's metrics, on
the bench's regions) bound every causal estimator from the encoder alone.

    .venv/bin/python benchmarks/estimators/blind_floor.py
"""

from __future__ import annotations

import numpy as np
from hapticbox.common.params import ParameterSet
from hapticbox.host.bench.estimators import REST_OMEGA, best_lag, classify, simulated_case

for chain in (False, True):
    base = ParameterSet.default().with_values({"sim.plant.chain_compliance": chain})
    case = simulated_case("regions", 20.0, 0, base)
    tr = case.trace
    assert tr.omega_true is not None
    assert tr.alpha_true is not None
    assert tr.edge_time is not None
    w, a, et = tr.omega_true, tr.alpha_true, tr.edge_time
    reg = classify(tr.t, w, case.layout)
    still = np.abs(w) <= REST_OMEGA
    ow, oa = w.copy(), a.copy()
    k, n = 1, len(w)
    while k < n:
        if still[k - 1] and not still[k]:
            f = k
            while f < n and not (et[f] > tr.t[k - 1]):
                f += 1
            ow[k:f] = 0.0
            oa[k:f] = 0.0
            k = f
        k += 1
    for code, name in ((1, "low"), (2, "high")):
        m = reg == code
        print(
            f"{case.name} {name}: velocity RMS {np.sqrt(np.mean((ow - w)[m] ** 2)):.4g} rad/s, "
            f"lag {1e3 * best_lag(ow, w, m, tr.period):.2f} ms; acceleration RMS "
            f"{np.sqrt(np.mean((oa - a)[m] ** 2)):.3g} rad/s², "
            f"lag {1e3 * best_lag(oa, a, m, tr.period):.2f} ms"
        )
