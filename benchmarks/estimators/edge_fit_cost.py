"""edge_fit's update cost beyond the bench's median: mean and p99 over the regions trace.

.venv/bin/python benchmarks/estimators/edge_fit_cost.py
"""

from __future__ import annotations

import numpy as np
from hapticbox.host.bench.estimators import simulated_case
from hapticbox.target.estimation import registry
from hapticbox.target.estimation.replay import replay, spec_of

tr = simulated_case("regions", 20.0, 0).trace
est = registry.make("edge_fit", spec_of(tr))
runs = [replay(est, tr, timed=True).update_ns for _ in range(3)]
ns = np.concatenate([r for r in runs if r is not None])
print(
    f"edge_fit update: median {np.median(ns) / 1e3:.2f} µs, mean {np.mean(ns) / 1e3:.2f} µs, "
    f"p99 {np.percentile(ns, 99) / 1e3:.1f} µs over {len(ns)} updates"
)
