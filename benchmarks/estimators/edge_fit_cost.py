"""edge_fit's update cost beyond the bench's median: mean, p99, max, and the start-fit ticks.

.venv/bin/python benchmarks/estimators/edge_fit_cost.py

The start fit (Gauss–Newton on the edges since a rest) runs only on the first edges
after each stop; its ticks are reported apart: those where ``start_fit`` is 1 and the
latest edge came within the tick.
"""

from __future__ import annotations

import time

import numpy as np
from hapticbox.host.bench.estimators import simulated_case
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.replay import readings, spec_of

tr = simulated_case("regions", 20.0, 0).trace
est = registry.make("edge_fit", spec_of(tr))
period = tr.period
ns: list[int] = []
start_fit: list[bool] = []
for _ in range(3):
    est.reset()
    for r in readings(tr):
        t0 = time.perf_counter_ns()
        est.update(r)
        ns.append(time.perf_counter_ns() - t0)
        i = est.internals()
        start_fit.append(i["start_fit"] == 1.0 and i["since_edge"] < period)
a = np.array(ns, dtype=np.float64) / 1e3
sf = np.array(start_fit)
print(
    f"edge_fit update: median {np.median(a):.2f} µs, mean {np.mean(a):.2f} µs, "
    f"p99 {np.percentile(a, 99):.1f} µs, max {np.max(a):.0f} µs over {len(a)} updates; "
    f"start-fit edge ticks: {int(sf.sum())}, median {np.median(a[sf]):.1f} µs, max {np.max(a[sf]):.0f} µs"
)
