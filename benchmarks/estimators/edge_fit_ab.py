"""edge_fit's update cost, this tree against an older revision, alternating in one run.

    .venv/bin/python benchmarks/estimators/edge_fit_ab.py REV

REV's ``target/estimation/edge_fit.py`` (``git show``) is loaded beside the current one;
both replay the bench's first case (rigid plant, ``regions``, seed 0, 20 s) five times,
alternating, each update timed with ``perf_counter_ns``. Same machine, same load, so
the difference is the code's (a difference below the spread of repeated runs is noise).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from hapticbox.host.bench.estimators import simulated_case
from hapticbox.target.estimation import edge_fit as current
from hapticbox.target.estimation.replay import readings, spec_of

rev = sys.argv[1]
src = subprocess.run(
    ["git", "show", f"{rev}:target/estimation/edge_fit.py"], check=True, capture_output=True, text=True
).stdout
with tempfile.TemporaryDirectory() as tmp:
    path = Path(tmp) / "edge_fit_old.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("edge_fit_old", path)
    assert spec is not None
    assert spec.loader is not None
    old = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = old
    spec.loader.exec_module(old)

tr = simulated_case("regions", 20.0, 0).trace
us: dict[str, list[float]] = {rev: [], "current": []}
for _ in range(5):
    for label, mod in ((rev, old), ("current", current)):
        est = mod.EdgeFit(spec_of(tr))
        est.reset()
        for r in readings(tr):
            t0 = time.perf_counter_ns()
            est.update(r)
            us[label].append((time.perf_counter_ns() - t0) / 1e3)
for label, v in us.items():
    a = np.array(v)
    print(
        f"{label}: median {np.median(a):.3f} µs, mean {np.mean(a):.3f} µs, "
        f"p99 {np.percentile(a, 99):.2f} µs over {len(a)} updates"
    )
