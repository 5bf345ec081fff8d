"""The blind-interval floor: what no encoder-only estimator can avoid at stick-slip starts.

After the knob sticks (|ω_true| ≤ 1e-3 rad/s) and starts again, nothing reaches the
encoder until its first edge. This "oracle" estimate equals the truth everywhere except
in those blind intervals, where it is 0; its RMS error and lag (the bench's metrics, on
the bench's regions) bound every causal estimator from the encoder alone.

Then edge_fit's squared error is split by what the estimator knew at each tick
(``stage`` in its internals): at rest (this holds the blind intervals), one edge since
the rest, two edges, and the fits; in % of the thesis KF-CA's mean squared error on the
same region (the targets are 0.1² = 1 % for velocity, 0.5² = 25 % for acceleration at
low velocity). Last, edge_fit with the truth pasted in from the first edge after each
rest to the second: what a perfect guess of each start's motion from one edge would give.

    .venv/bin/python benchmarks/estimators/blind_floor.py
"""

from __future__ import annotations

import numpy as np
from hapticbox.common.params import ParameterSet
from hapticbox.host.bench.estimators import REST_OMEGA, best_lag, classify, simulated_case
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.replay import readings, replay, spec_of

STAGES = ("rest", "1 edge", "2 edges", "3+ edges")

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
    kf = replay(registry.make("kf_ca_thesis", spec_of(tr)), tr)
    est = registry.make("edge_fit", spec_of(tr))
    ev, ea, stage = np.empty(n), np.empty(n), np.empty(n, dtype=np.int64)
    for i, r in enumerate(readings(tr)):
        e = est.update(r)
        ev[i], ea[i] = e.velocity, e.acceleration
        stage[i] = min(int(est.internals()["stage"]), 3)
    # the truth pasted in while exactly one edge has come since the rest
    pv, pa = ev.copy(), ea.copy()
    pv[stage == 1] = w[stage == 1]
    pa[stage == 1] = a[stage == 1]

    def ratio(err: np.ndarray, m: np.ndarray, ref2: float) -> float:
        return float(np.sqrt(np.mean(err[m] ** 2) / ref2))

    def lag_ms(est: np.ndarray, truth: np.ndarray, m: np.ndarray, period: float = tr.period) -> float:
        return 1e3 * best_lag(est, truth, m, period)

    for code, name in ((1, "low"), (2, "high")):
        m = reg == code
        kv2 = np.mean((kf.velocity - w)[m] ** 2)
        ka2 = np.mean((kf.acceleration - a)[m] ** 2)
        print(
            f"{case.name} {name}: floor velocity RMS {np.sqrt(np.mean((ow - w)[m] ** 2)):.4g} rad/s "
            f"= {ratio(ow - w, m, kv2):.3f}× KF-CA, lag {lag_ms(ow, w, m):.2f} ms; acceleration RMS "
            f"{np.sqrt(np.mean((oa - a)[m] ** 2)):.3g} rad/s² = {ratio(oa - a, m, ka2):.3f}×, "
            f"lag {lag_ms(oa, a, m):.2f} ms"
        )
        for label, err, ref in (("velocity", ev - w, kv2), ("acceleration", ea - a, ka2)):
            parts = ", ".join(
                f"{s} {100 * np.sum(err[m & (stage == j)] ** 2) / np.count_nonzero(m) / ref:.2f} %"
                for j, s in enumerate(STAGES)
            )
            total = 100 * np.mean(err[m] ** 2) / ref
            print(f"  edge_fit {label} MSE in % of KF-CA's: {total:.2f} % = {parts}")
        print(
            f"  edge_fit with the truth between the 1st and 2nd edge: velocity "
            f"{ratio(pv - w, m, kv2):.3f}× (lag {lag_ms(pv, w, m):.2f} ms), "
            f"acceleration {ratio(pa - a, m, ka2):.3f}× (lag {lag_ms(pa, a, m):.2f} ms)"
        )
